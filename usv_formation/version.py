"""Which code produced a result: the package version and the checkout's ``git describe``.

Its own module (no package imports) so that the CLI, the benchmark and the trainers can all
record it without importing one another."""

from __future__ import annotations

import subprocess
from pathlib import Path

from . import __version__  # noqa: F401  (re-exported)


def code_version() -> str | None:
    """``git describe`` of the package's checkout (with -dirty), or None outside a git checkout."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None
