"""Parameter files and validation.

Parameter files are ROS 2 parameter files (``/**: ros__parameters: {...}``) so that the same
file serves ``--ros-args --params-file`` and the in-process engine. Nested mappings are
allowed (ROS flattens them to dotted names). Every check raises :class:`ParameterError`
naming the parameter, the value it got, and what is allowed, so that a bad file fails at
load time instead of producing NaN later.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import yaml

PACKAGE_ROOT = Path(__file__).resolve().parents[2]


class ParameterError(ValueError):
    """A parameter (file, name or value) is missing, malformed or out of its allowed range."""


def params_dir() -> Path:
    """Directory holding the shipped parameter files.

    In a source checkout (and an editable install) it is ``<repo>/params``; in a colcon
    install it is ``share/usv_formation/params``.
    """
    candidates = [PACKAGE_ROOT / "params"]
    try:  # a colcon / ament install puts data files under share/
        import sys

        candidates.append(Path(sys.prefix) / "share" / "usv_formation" / "params")
    except Exception:  # pragma: no cover - defensive only
        pass
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidates.append(parent / "share" / "usv_formation" / "params")
    for cand in candidates:
        if (cand / "scenarios").is_dir():
            return cand
    raise ParameterError(
        "cannot find the usv_formation params/ directory; looked in: "
        + ", ".join(str(c) for c in candidates[:3])
    )


#: parsed YAML documents by (resolved path, mtime_ns, size); see load_ros_params
_PARSED: dict[tuple[str, int, int], Any] = {}


def load_ros_params(path: str | Path) -> dict[str, Any]:
    """Read a ROS 2 parameter file and return its ``ros__parameters`` mapping.

    Accepts the ``/**:`` wildcard node or any single node name. A plain mapping without
    ``ros__parameters`` is refused, so that a file written for another tool is not read
    half-right.
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"parameter file {str(path)!r} does not exist")
    # parsed once per file version: a sim builds a new World (vessel, scenario, formation files)
    # every episode, and YAML parsing was a third of sim_node's own per-step CPU over a run.
    # The key holds the modification time and size, so an edited file is read again
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    doc = _PARSED.get(key)
    if doc is None:
        try:
            with open(path, "r", encoding="utf-8") as fh:
                doc = yaml.safe_load(fh)
        except yaml.YAMLError as exc:
            raise ParameterError(f"parameter file {str(path)!r} is not valid YAML: {exc}") from exc
        _PARSED[key] = doc
    doc = copy.deepcopy(doc)  # callers may change what they get; the cached parse stays the file's
    if not isinstance(doc, Mapping) or not doc:
        raise ParameterError(
            f"parameter file {str(path)!r} must be a mapping of node name to "
            "{ros__parameters: {...}}, got " + type(doc).__name__
        )
    nodes = [v for v in doc.values() if isinstance(v, Mapping) and "ros__parameters" in v]
    if len(nodes) != 1:
        raise ParameterError(
            f"parameter file {str(path)!r} must hold exactly one node entry with "
            f"'ros__parameters' (e.g. '/**:'), found {len(nodes)}"
        )
    params = nodes[0]["ros__parameters"]
    if not isinstance(params, Mapping):
        raise ParameterError(f"parameter file {str(path)!r}: 'ros__parameters' must be a mapping")
    return dict(params)


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings to dotted names, as ROS 2 does for parameter files."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def get_section(params: Mapping[str, Any], name: str, where: str = "") -> Mapping[str, Any]:
    """Return the nested mapping ``params[name]`` or raise naming it."""
    if name not in params:
        raise ParameterError(f"missing parameter section {where}{name!r}")
    sec = params[name]
    if not isinstance(sec, Mapping):
        raise ParameterError(f"parameter {where}{name!r} must be a mapping, got {type(sec).__name__}")
    return sec


def get_float(
    params: Mapping[str, Any],
    name: str,
    *,
    where: str = "",
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
    default: float | None = None,
) -> float:
    """Read a finite float parameter within [low, high] (bounds optional)."""
    full = f"{where}{name}"
    if name not in params:
        if default is not None:
            return float(default)
        raise ParameterError(f"missing parameter {full!r}")
    value = params[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"parameter {full!r} must be a number, got {value!r} ({type(value).__name__})")
    value = float(value)
    check_range(full, value, low, high, low_inclusive, high_inclusive)
    return value


def get_int(
    params: Mapping[str, Any],
    name: str,
    *,
    where: str = "",
    low: int | None = None,
    high: int | None = None,
    default: int | None = None,
) -> int:
    full = f"{where}{name}"
    if name not in params:
        if default is not None:
            return int(default)
        raise ParameterError(f"missing parameter {full!r}")
    value = params[name]
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(f"parameter {full!r} must be an integer, got {value!r} ({type(value).__name__})")
    check_range(full, value, low, high, True, True)
    return int(value)


def get_str(params: Mapping[str, Any], name: str, *, where: str = "", choices: Iterable[str] | None = None,
            default: str | None = None) -> str:
    full = f"{where}{name}"
    if name not in params:
        if default is not None:
            return default
        raise ParameterError(f"missing parameter {full!r}")
    value = params[name]
    if not isinstance(value, str):
        raise ParameterError(f"parameter {full!r} must be a string, got {value!r}")
    if choices is not None:
        choices = list(choices)
        if value not in choices:
            raise ParameterError(f"parameter {full!r} = {value!r} is not one of {choices}")
    return value


def get_array(params: Mapping[str, Any], name: str, *, where: str = "", shape: tuple[int | None, ...] | None = None,
              default: Any = None) -> np.ndarray:
    """Read a finite numeric array; ``None`` in ``shape`` means any length on that axis."""
    full = f"{where}{name}"
    if name not in params:
        if default is not None:
            return np.asarray(default, dtype=float)
        raise ParameterError(f"missing parameter {full!r}")
    try:
        arr = np.asarray(params[name], dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"parameter {full!r} must be a numeric array, got {params[name]!r}") from exc
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, arr.shape))
        if not ok:
            want = "x".join("N" if s is None else str(s) for s in shape)
            raise ParameterError(f"parameter {full!r} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"parameter {full!r} must hold finite numbers only, got {params[name]!r}")
    return arr


def check_range(name: str, value: float, low: float | None, high: float | None,
                low_inclusive: bool = True, high_inclusive: bool = True) -> None:
    """Raise ParameterError unless ``value`` is finite and within the given bounds."""
    if not math.isfinite(value):
        raise ParameterError(f"parameter {name!r} must be finite, got {value!r}")
    lo_ok = low is None or (value >= low if low_inclusive else value > low)
    hi_ok = high is None or (value <= high if high_inclusive else value < high)
    if not (lo_ok and hi_ok):
        lb = "-inf" if low is None else repr(low)
        hb = "inf" if high is None else repr(high)
        interval = ("[" if low_inclusive else "(") + f"{lb}, {hb}" + ("]" if high_inclusive else ")")
        raise ParameterError(f"parameter {name!r} = {value!r} is outside the allowed range {interval}")


def check_finite_array(name: str, arr: np.ndarray) -> None:
    """Raise ValueError naming ``name`` if ``arr`` holds NaN or infinity (inputs at run time)."""
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        first = tuple(int(i) for i in bad[0])
        raise ValueError(
            f"{name} must be finite; got {arr[first]!r} at index {first} ({len(bad)} non-finite entries)"
        )


def check_new_directory(name: str, value: str, error=None):
    """A recording's directory, parameter ``name`` = ``value``: it must not exist yet (a recording
    never overwrites) and its parent must. Raises ``error`` (default :class:`ParameterError`)
    naming the parameter; returns the expanded path."""
    error = error or ParameterError
    p = Path(value).expanduser()
    if p.exists():
        raise error(f"parameter {name!r} = {value!r}: the directory exists already; a recording never "
                    "overwrites, give a new directory")
    if not p.parent.is_dir():
        raise error(f"parameter {name!r} = {value!r}: parent directory {str(p.parent)!r} does not exist")
    return p

