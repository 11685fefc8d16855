"""Missions from and to plain dicts shaped like the TOML file (``shared/spec/interfaces.md``).

``mission_from_dict(mission_to_dict(m)) == m``; every failure is a one-line
:class:`~dynamics.errors.MissionError` naming the TOML path of the field.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from dynamics.errors import InvalidInputError, MissionError
from dynamics.params import VEHICLE_KEYS, VehicleParams

from .model import (
    LIMIT_KEYS,
    OBJECTIVE_KEYS,
    OBSTACLE_KEYS,
    TOP_KEYS,
    WAYPOINT_KEYS,
    Limits,
    Mission,
    Objective,
    Obstacle,
    Waypoint,
)
from .validation import _at, _check_keys, _is_number, _number, _positive, _require, _short, _table

__all__ = ["mission_from_dict", "mission_to_dict"]


# ---------------------------------------------------------------------------
# parsing
# ---------------------------------------------------------------------------

def _vehicle_from(data: Any) -> VehicleParams:
    table = _table(data, "vehicle")
    _check_keys(table, VEHICLE_KEYS, "vehicle")
    _require(table, ("quad_mass", "load_mass", "cable_length", "inertia"), "vehicle")
    for key in ("quad_mass", "load_mass", "cable_length", "gravity"):
        if key in table:
            _positive(table[key], f"vehicle.{key}")
    inertia = table["inertia"]
    if not isinstance(inertia, (list, tuple, np.ndarray)):
        raise MissionError(f"vehicle.inertia must be 3 numbers (diagonal) or a 3x3 nested "
                           f"list, got {_short(inertia)}")
    flat = np.asarray(inertia, dtype=object).ravel().tolist() if _is_rectangular(inertia) else None
    if flat is None or not all(_is_number(v) for v in flat):
        raise MissionError(f"vehicle.inertia must be 3 numbers (diagonal) or a 3x3 nested "
                           f"list, got {_short(inertia)}")
    for v in flat:
        _number(v, "vehicle.inertia")  # finite (and not too large for a float)
    try:
        return VehicleParams.from_mapping(table)
    except InvalidInputError as exc:  # re-raise with the mission's type (path already named)
        raise MissionError(" ".join(str(exc).split())) from None


def _is_rectangular(value: Any) -> bool:
    """A list of numbers or a list of equal-length lists of numbers (no deeper nesting)."""
    if isinstance(value, np.ndarray):
        return value.ndim in (1, 2)
    if not isinstance(value, (list, tuple)):
        return False
    if all(isinstance(v, (list, tuple)) for v in value) and value:
        n = len(value[0])
        return all(len(v) == n and not any(isinstance(x, (list, tuple, dict)) for x in v)
                   for v in value)
    return not any(isinstance(v, (list, tuple, dict)) for v in value)


def _limits_from(data: Any) -> Limits:
    table = _table(data, "limits")
    _check_keys(table, LIMIT_KEYS, "limits")
    _require(table, ("thrust_min", "thrust_max"), "limits")
    with _at("limits"):
        return Limits(**dict(table))


def _objective_from(data: Any) -> Objective:
    table = _table(data, "objective")
    _check_keys(table, OBJECTIVE_KEYS, "objective")
    _require(table, ("mode",), "objective")
    with _at("objective"):
        return Objective(**dict(table))


def _list_of_tables(data: Any, name: str) -> list:
    if not isinstance(data, (list, tuple)):
        raise MissionError(f"{name} must be an array of tables ([[{name}]]), got {_short(data)}")
    for i, item in enumerate(data):
        if not isinstance(item, Mapping):
            raise MissionError(f"{name}[{i}] must be a table, got {_short(item)}")
    return list(data)


def _waypoints_from(data: Any) -> tuple[Waypoint, ...]:
    out = []
    for i, item in enumerate(_list_of_tables(data, "waypoints")):
        path = f"waypoints[{i}]"
        _check_keys(item, WAYPOINT_KEYS, path)
        _require(item, ("position",), path)
        with _at(path):
            out.append(Waypoint(**dict(item)))
    return tuple(out)


def _obstacles_from(data: Any) -> tuple[Obstacle, ...]:
    out = []
    for j, item in enumerate(_list_of_tables(data, "obstacles")):
        path = f"obstacles[{j}]"
        _check_keys(item, OBSTACLE_KEYS, path)
        _require(item, OBSTACLE_KEYS, path)
        with _at(path):
            out.append(Obstacle(**dict(item)))
    return tuple(out)


def mission_from_dict(d: Mapping[str, Any], *, name: str | None = None) -> Mission:
    """Build and validate a :class:`Mission` from a dict shaped like the TOML file.

    Parameters
    ----------
    d : mapping
        Top-level keys ``vehicle``, ``limits``, ``waypoints`` (required),
        ``objective`` (default ``mode = "min_time"``), ``obstacles``, ``planner``
        and ``name`` (optional); see ``shared/spec/interfaces.md``.
    name : str, optional
        Mission name when ``d`` has no ``name`` key (default ``"mission"``).

    Returns
    -------
    Mission

    Raises
    ------
    MissionError
        One line naming the field by its TOML path and the bad value.
    """
    table = _table(d, "mission") if not isinstance(d, Mapping) else d
    _check_keys(table, TOP_KEYS, "")
    _require(table, ("vehicle", "limits", "waypoints"), "")
    vehicle = _vehicle_from(table["vehicle"])
    limits = _limits_from(table["limits"])
    objective = _objective_from(table["objective"]) if "objective" in table else Objective()
    waypoints = _waypoints_from(table["waypoints"])
    obstacles = _obstacles_from(table["obstacles"]) if "obstacles" in table else ()
    planner_options = dict(_table(table["planner"], "planner")) if "planner" in table else {}
    mission_name = table.get("name", name if name is not None else "mission")
    if not isinstance(mission_name, str) or not mission_name.strip():
        raise MissionError(f"name must be a non-empty string, got {_short(mission_name)}")
    return Mission(vehicle=vehicle, limits=limits, objective=objective, waypoints=waypoints,
                   obstacles=obstacles, name=mission_name, planner_options=planner_options)


# ---------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------

def mission_to_dict(m: Mission) -> dict:
    """The inverse of :func:`mission_from_dict`: ``mission_from_dict(mission_to_dict(m)) == m``.

    Only plain Python types (floats, lists, str, dict); ``inertia`` is written 3x3,
    optional values that are ``None`` are omitted.
    """
    v = m.vehicle
    out: dict[str, Any] = {
        "name": m.name,
        "vehicle": {"quad_mass": v.quad_mass, "load_mass": v.load_mass,
                    "cable_length": v.cable_length,
                    "inertia": [[float(x) for x in row] for row in v.inertia],
                    "gravity": v.gravity,
                    **(v.rotors.to_dict() if v.rotors is not None else {})},
        "limits": m.limits.to_dict(),
        "objective": {"mode": m.objective.mode,
                      "smoothness_order": m.objective.smoothness_order},
    }
    if m.objective.duration is not None:
        out["objective"]["duration"] = m.objective.duration
    wps = []
    for w in m.waypoints:
        d: dict[str, Any] = {"position": [float(x) for x in w.position]}
        if w.time is not None:
            d["time"] = w.time
        if w.velocity is not None:
            d["velocity"] = [float(x) for x in w.velocity]
        if w.yaw is not None:
            d["yaw"] = w.yaw
        wps.append(d)
    out["waypoints"] = wps
    if m.obstacles:
        out["obstacles"] = [{"center": [float(x) for x in o.center], "radius": o.radius}
                            for o in m.obstacles]
    if m.planner_options:
        out["planner"] = dict(m.planner_options)
    return out

