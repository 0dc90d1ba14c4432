"""The JSON report that every ``bench/`` script writes with ``--json PATH``: one function, so that
each writes it the same way, parents made, and atomically (a temporary file beside it, then
``os.replace``), so that a run killed while writing leaves the previous report whole, never half
of one."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def write_json(path: str | os.PathLike | None, obj, *, indent: int = 1, default=None, say: bool = True) -> Path | None:
    """Write ``obj`` as JSON to ``path`` (nothing when ``path`` is None or empty); print ``wrote PATH``
    when ``say``. Returns the path written."""
    if not path:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(obj, indent=indent, default=default)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if say:
        print(f"wrote {path}", flush=True)
    return path
