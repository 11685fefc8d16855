"""Validation helpers shared by the mission dataclasses and their parsers.

Each raises a one-line :class:`~dynamics.errors.MissionError` naming the field by its
TOML path (``limits.thrust_max``, ``waypoints[1].position``; 0-based indices).
"""

from __future__ import annotations

import contextlib
import contextvars
import difflib
import math
from typing import Any, Iterator, Mapping, Optional

import numpy as np

from dynamics.errors import MissionError

# ---------------------------------------------------------------------------
# validation helpers (one-line MissionError naming the TOML path)
# ---------------------------------------------------------------------------

# Path prefix of the element being built (e.g. "waypoints[2]"), set by the parser
# so that Waypoint/Obstacle.__post_init__ can name the field by its TOML path.
_PATH: contextvars.ContextVar[str | None] = contextvars.ContextVar("_mission_path", default=None)


@contextlib.contextmanager
def _at(path: str) -> Iterator[None]:
    token = _PATH.set(path)
    try:
        yield
    finally:
        _PATH.reset(token)


def _prefix(default: str) -> str:
    return _PATH.get() or default


def _short(value: Any, limit: int = 80) -> str:
    """repr of a bad value, on one line and bounded in length."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    try:
        text = repr(value)
    except Exception:  # pragma: no cover - exotic objects
        text = f"<{type(value).__name__}>"
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_number(value: Any) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(
        value, (int, float, np.integer, np.floating))


def _number(value: Any, path: str) -> float:
    """A finite real number (bool is not a number)."""
    if not _is_number(value):
        raise MissionError(f"{path} must be a number, got {_short(value)}")
    try:
        v = float(value)
    except OverflowError:
        raise MissionError(f"{path} must be finite, got {_short(value)}") from None
    if not math.isfinite(v):
        raise MissionError(f"{path} must be finite, got {v!r}")
    return v


def _positive(value: Any, path: str) -> float:
    v = _number(value, path)
    if v <= 0.0:
        raise MissionError(f"{path} must be > 0, got {v!r}")
    return v


def _optional_positive(value: Any, path: str) -> Optional[float]:
    return None if value is None else _positive(value, path)


def _angle_deg(value: Any, path: str) -> Optional[float]:
    if value is None:
        return None
    v = _number(value, path)
    if not 0.0 < v < 180.0:
        raise MissionError(f"{path} must be in (0, 180) degrees, got {v!r}")
    return v


def _vec3(value: Any, path: str) -> np.ndarray:
    """Three finite numbers as a read-only float array."""
    if isinstance(value, np.ndarray):
        items = value.tolist() if value.ndim == 1 else None
    elif isinstance(value, (list, tuple)):
        items = list(value)
    else:
        items = None
    if items is None or len(items) != 3 or not all(_is_number(v) for v in items):
        raise MissionError(f"{path} must be 3 numbers [x, y, z], got {_short(value)}")
    try:
        arr = np.array([float(v) for v in items], dtype=float)
    except OverflowError:
        arr = np.array([math.inf])
    if not np.all(np.isfinite(arr)):
        raise MissionError(f"{path} must be finite, got {_short(value)}")
    arr.setflags(write=False)
    return arr


def _table(value: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise MissionError(f"[{path}] must be a table, got {_short(value)}")
    return value


def _check_keys(table: Mapping[str, Any], allowed: tuple[str, ...], path: str) -> None:
    """Reject unknown keys: name the key, suggest the closest, list the allowed ones."""
    for key in table:
        if not isinstance(key, str):
            raise MissionError(f"{path}: keys must be strings, got {_short(key)}")
        if key not in allowed:
            where = f"{path}.{key}" if path else key
            close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise MissionError(
                f"unknown key {where}{hint}; allowed keys{' in [' + path + ']' if path else ''}: "
                f"{', '.join(allowed)}")


def _require(table: Mapping[str, Any], keys: tuple[str, ...], path: str) -> None:
    for key in keys:
        if key not in table:
            raise MissionError(f"missing required key {path}.{key}" if path
                               else f"missing required key {key}")


def _fmt_vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"


def _segment_point_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Euclidean distance (m) from point ``c`` to the segment ``a``-``b``."""
    with np.errstate(all="ignore"):  # absurd coordinates (1e300) give inf, not warnings
        ab = b - a
        denom = float(ab @ ab)
        s = 0.0 if denom == 0.0 else min(1.0, max(0.0, float((c - a) @ ab) / denom))
        return float(np.linalg.norm(a + s * ab - c))

