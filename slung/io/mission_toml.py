"""Mission TOML files: read (validated) and written (``shared/spec/interfaces.md``).

- :func:`load_mission` / :func:`mission_from_toml_string` -- TOML file / text,
- :func:`mission_to_toml_string` -- TOML text that :func:`mission_from_toml_string`
  reads back to an equal :class:`~planner.mission.Mission`.

Every failure is a one-line :class:`~dynamics.errors.MissionError` starting with the
source (file path) and naming the field by its TOML path.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Mapping

import numpy as np

from dynamics.errors import MissionError
from planner.mission import (  # noqa: F401 - re-exported for callers of this module
    HOVER_CLEARANCE,
    Limits,
    Mission,
    Objective,
    Obstacle,
    Waypoint,
    mission_from_dict,
    mission_to_dict,
)
from planner.mission.validation import _short

try:  # Python >= 3.11
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - Python 3.10 (tomli is a dependency there)
    import tomli as _toml

__all__ = ["load_mission", "mission_from_toml_string", "mission_to_toml_string"]


def mission_from_toml_string(text: str, *, source: str = "<string>",
                             name: str | None = None) -> Mission:
    """Parse and validate mission TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    source : str
        Where the text came from; prefixes every error message.
    name : str, optional
        Mission name when the document has no top-level ``name`` key.

    Raises
    ------
    MissionError
        ``"<source>: invalid TOML: ... (at line L, column C)"`` for malformed TOML,
        otherwise ``"<source>: <field path> ..."`` (see :func:`mission_from_dict`).
    """
    if not isinstance(text, str):
        raise MissionError(f"{source}: mission text must be a str, got {type(text).__name__}")
    try:
        data = _toml.loads(text)
    except _toml.TOMLDecodeError as exc:
        raise MissionError(f"{source}: invalid TOML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise MissionError(f"{source}: invalid TOML: nested too deeply") from None
    try:
        return mission_from_dict(data, name=name)
    except MissionError as exc:
        raise MissionError(f"{source}: {exc}") from None


def load_mission(path: str | os.PathLike) -> Mission:
    """Read and validate a mission TOML file (UTF-8).

    The mission's ``name`` defaults to the file stem.

    Raises
    ------
    MissionError
        Missing or unreadable file, not UTF-8, malformed TOML, or any validation
        failure; one line starting with the file path.
    """
    from .text import read_utf8

    p = os.fspath(path)
    text = read_utf8(p, "mission file", MissionError)
    stem = os.path.splitext(os.path.basename(p))[0] or "mission"
    return mission_from_toml_string(text, source=p, name=stem)



def _toml_value(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # shortest round-trip repr is valid TOML (1.0, 1e-05, -0.0)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=True)  # JSON escapes are valid TOML basic strings
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}"
                               for k, x in value.items()) + "}"
    raise MissionError(f"cannot write {_short(value)} to TOML")


def _toml_key(key: str) -> str:
    if key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key):
        return key
    return json.dumps(key, ensure_ascii=True)


def mission_to_toml_string(m: Mission) -> str:
    """TOML text for ``m`` that :func:`mission_from_toml_string` reads back equal to ``m``."""
    d = mission_to_dict(m)
    lines = [f"name = {_toml_value(d['name'])}", ""]
    for section in ("vehicle", "limits", "objective", "planner"):
        if section in d:
            lines.append(f"[{section}]")
            lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in d[section].items()]
            lines.append("")
    for section in ("waypoints", "obstacles"):
        for item in d.get(section, []):
            lines.append(f"[[{section}]]")
            lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in item.items()]
            lines.append("")
    return "\n".join(lines)
