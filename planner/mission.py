"""Mission description: vehicle, limits, objective, waypoints, obstacles.

The TOML format is fixed in ``shared/spec/interfaces.md`` (section "Mission file").
This module holds the validated, frozen dataclasses the planner consumes and the
functions that read and write them:

- :func:`load_mission` / :func:`mission_from_toml_string` -- TOML file / text,
- :func:`mission_from_dict` / :func:`mission_to_dict` -- plain dicts (round trip),
- :func:`mission_to_toml_string` -- TOML text that :func:`mission_from_toml_string`
  reads back to an equal :class:`Mission`.

Physical feasibility (hover thrust inside the planned thrust bounds, ...) is
checked by the planner before it solves (``planner.solve``), not here.

Every validation failure raises a one-line :class:`~dynamics.errors.MissionError`
that names the offending field by its TOML path (``limits.thrust_max``,
``waypoints[1].position``; array indices are 0-based, in file order) and the bad
value. The dataclasses validate themselves in ``__post_init__``, so a mission
built in Python is checked exactly like one read from a file.
"""

from __future__ import annotations

import contextlib
import contextvars
import difflib
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Iterator, Mapping, Optional

import numpy as np

from dynamics.errors import InvalidInputError, MissionError
from dynamics.params import VEHICLE_KEYS, VehicleParams
from planner.options import PlanOptions

try:  # Python >= 3.11
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - Python 3.10 (tomli is a dependency there)
    import tomli as _toml

OBJECTIVE_MODES = ("min_time", "fixed_time")

#: Keys accepted at each level of a mission file.
TOP_KEYS = ("name", "vehicle", "limits", "objective", "waypoints", "obstacles", "planner")
LIMIT_KEYS = ("thrust_min", "thrust_max", "tension_min", "control_reserve", "max_body_rate",
              "max_tilt_deg", "max_cable_angle_deg", "max_load_speed")
OBJECTIVE_KEYS = ("mode", "duration", "smoothness_order")
WAYPOINT_KEYS = ("position", "time", "velocity", "yaw")
OBSTACLE_KEYS = ("center", "radius")

#: Allowed ``objective.smoothness_order``: the derivative of x_L whose squared
#: integral is minimised (2 = acceleration ... 6 = the highest derivative the
#: flatness map uses, paper Section III).
SMOOTHNESS_ORDERS = (2, 3, 4, 5, 6)

#: Default clearance (m) between an obstacle sphere and the load at every waypoint,
#: and between a sphere and the vertical cable segment from the load x_L to the
#: hovering quadrotor x_L + l e3 at the start and goal (both at rest unless a
#: velocity is given): the planner's default ``PlanOptions.obstacle_margin`` (the
#: clearance its obstacle constraint enforces), so that a mission passing this check
#: is not infeasible at a waypoint by construction.  A ``[planner] obstacle_margin``
#: in the mission overrides it.
HOVER_CLEARANCE = float(PlanOptions.obstacle_margin)

#: Two consecutive waypoints closer than this (m) are duplicates.
DUPLICATE_TOLERANCE = 1e-9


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


# ---------------------------------------------------------------------------
# dataclasses
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Limits:
    """Actuator and safety limits (SI units; angles in degrees as in the TOML).

    ``thrust_min``/``thrust_max`` in N, ``tension_min`` in N (>= 0),
    ``control_reserve`` a fraction in [0, 0.5) of ``thrust_max - thrust_min`` kept
    free at each end; optional limits are ``None`` when not set.

    Raises
    ------
    MissionError
        ``thrust_min < 0``, ``thrust_min >= thrust_max``, ``tension_min < 0``,
        ``control_reserve`` outside [0, 0.5), a non-positive optional limit or an
        angle limit outside (0, 180) degrees; non-numbers, NaN and inf.
    """

    thrust_min: float
    thrust_max: float
    tension_min: float = 0.0
    control_reserve: float = 0.1
    max_body_rate: Optional[float] = None       # rad/s, |Omega|
    max_tilt_deg: Optional[float] = None        # angle(R e3, e3)
    max_cable_angle_deg: Optional[float] = None  # angle(-q, e3)
    max_load_speed: Optional[float] = None      # m/s, |v_L|

    def __post_init__(self) -> None:
        p = _prefix("limits")
        tmin = _number(self.thrust_min, f"{p}.thrust_min")
        tmax = _number(self.thrust_max, f"{p}.thrust_max")
        if tmin < 0.0:
            raise MissionError(f"{p}.thrust_min must be >= 0, got {tmin!r}")
        if tmax <= tmin:
            raise MissionError(
                f"{p}.thrust_max must be > thrust_min ({tmin!r}), got {tmax!r}")
        ten = _number(self.tension_min, f"{p}.tension_min")
        if ten < 0.0:
            raise MissionError(f"{p}.tension_min must be >= 0, got {ten!r}")
        res = _number(self.control_reserve, f"{p}.control_reserve")
        if not 0.0 <= res < 0.5:
            raise MissionError(f"{p}.control_reserve must be in [0, 0.5), got {res!r}")
        values = {
            "thrust_min": tmin, "thrust_max": tmax, "tension_min": ten, "control_reserve": res,
            "max_body_rate": _optional_positive(self.max_body_rate, f"{p}.max_body_rate"),
            "max_tilt_deg": _angle_deg(self.max_tilt_deg, f"{p}.max_tilt_deg"),
            "max_cable_angle_deg": _angle_deg(self.max_cable_angle_deg,
                                              f"{p}.max_cable_angle_deg"),
            "max_load_speed": _optional_positive(self.max_load_speed, f"{p}.max_load_speed"),
        }
        for k, v in values.items():
            object.__setattr__(self, k, v)

    @property
    def thrust_lower(self) -> float:
        """Planned lower thrust bound after the control reserve, in N."""
        return self.thrust_min + self.control_reserve * (self.thrust_max - self.thrust_min)

    @property
    def thrust_upper(self) -> float:
        """Planned upper thrust bound after the control reserve, in N."""
        return self.thrust_max - self.control_reserve * (self.thrust_max - self.thrust_min)

    def to_dict(self) -> dict:
        """Every limit the mission set (``None`` ones omitted), for the sidecar JSON."""
        out = {"thrust_min": self.thrust_min, "thrust_max": self.thrust_max,
               "tension_min": self.tension_min, "control_reserve": self.control_reserve}
        for k in ("max_body_rate", "max_tilt_deg", "max_cable_angle_deg", "max_load_speed"):
            v = getattr(self, k)
            if v is not None:
                out[k] = v
        return out


@dataclass(frozen=True)
class Objective:
    """``mode`` is ``"min_time"`` or ``"fixed_time"``; ``duration`` (s) required for the latter.

    ``smoothness_order`` is the derivative of x_L whose squared integral is minimised
    in ``fixed_time`` (4 = snap, default) and used as the small regulariser in
    ``min_time``; one of :data:`SMOOTHNESS_ORDERS`.

    Raises
    ------
    MissionError
        Unknown mode (the allowed ones are listed), ``fixed_time`` without a
        duration, a non-positive duration, a bad smoothness order.
    """

    mode: str = "min_time"
    duration: Optional[float] = None
    smoothness_order: int = 4

    def __post_init__(self) -> None:
        p = _prefix("objective")
        if not isinstance(self.mode, str) or self.mode not in OBJECTIVE_MODES:
            close = (difflib.get_close_matches(self.mode, OBJECTIVE_MODES, n=1)
                     if isinstance(self.mode, str) else [])
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise MissionError(f"{p}.mode must be one of {', '.join(map(repr, OBJECTIVE_MODES))}"
                               f", got {_short(self.mode)}{hint}")
        if self.duration is not None:
            object.__setattr__(self, "duration", _positive(self.duration, f"{p}.duration"))
        elif self.mode == "fixed_time":
            raise MissionError(f"{p}.duration is required when {p}.mode = 'fixed_time'")
        order = self.smoothness_order
        if (isinstance(order, (bool, np.bool_)) or not isinstance(order, (int, np.integer))
                or int(order) not in SMOOTHNESS_ORDERS):
            raise MissionError(f"{p}.smoothness_order must be one of "
                               f"{', '.join(map(str, SMOOTHNESS_ORDERS))}, got {_short(order)}")
        object.__setattr__(self, "smoothness_order", int(order))


@dataclass(frozen=True, eq=False)
class Waypoint:
    """A load position (m) the trajectory passes through.

    ``time`` (s, absolute from the start) optionally fixes when; ``velocity`` (m/s)
    optionally fixes the load velocity there (start and goal default to rest);
    ``yaw`` (rad) optionally fixes psi there.
    """

    position: np.ndarray
    time: Optional[float] = None
    velocity: Optional[np.ndarray] = None
    yaw: Optional[float] = None

    def __post_init__(self) -> None:
        p = _prefix("waypoint")
        object.__setattr__(self, "position", _vec3(self.position, f"{p}.position"))
        if self.time is not None:
            t = _number(self.time, f"{p}.time")
            if t < 0.0:
                raise MissionError(f"{p}.time must be >= 0, got {t!r}")
            object.__setattr__(self, "time", t)
        if self.velocity is not None:
            object.__setattr__(self, "velocity", _vec3(self.velocity, f"{p}.velocity"))
        if self.yaw is not None:
            object.__setattr__(self, "yaw", _number(self.yaw, f"{p}.yaw"))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Waypoint):
            return NotImplemented
        return (np.array_equal(self.position, other.position) and self.time == other.time
                and self.yaw == other.yaw
                and ((self.velocity is None and other.velocity is None)
                     or (self.velocity is not None and other.velocity is not None
                         and np.array_equal(self.velocity, other.velocity))))

    def __hash__(self) -> int:
        vel = None if self.velocity is None else tuple(self.velocity)
        return hash((tuple(self.position), self.time, vel, self.yaw))


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A sphere (center in m, radius in m, > 0) kept clear by load, cable and quadrotor."""

    center: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        p = _prefix("obstacle")
        object.__setattr__(self, "center", _vec3(self.center, f"{p}.center"))
        object.__setattr__(self, "radius", _positive(self.radius, f"{p}.radius"))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Obstacle):
            return NotImplemented
        return np.array_equal(self.center, other.center) and self.radius == other.radius

    def __hash__(self) -> int:
        return hash((tuple(self.center), self.radius))


@dataclass(frozen=True)
class Mission:
    """A whole planning problem, as read from a mission TOML.

    Parameters
    ----------
    vehicle, limits, objective
        Validated parts (see :class:`~dynamics.params.VehicleParams`,
        :class:`Limits`, :class:`Objective`).
    waypoints : tuple of Waypoint
        At least two load positions; the first is the start, the last the goal.
    obstacles : tuple of Obstacle
        Spheres the load, cable and quadrotor keep clear of.
    name : str
        Label used in outputs (the file stem for :func:`load_mission`).
    planner_options : dict
        The optional ``[planner]`` table, passed through unvalidated (string keys)
        to the planner's options (``PlanOptions`` validates the values).

    Raises
    ------
    MissionError
        Fewer than two waypoints, duplicate consecutive waypoints, waypoint times
        not increasing or the first one not 0, waypoint times inconsistent with a
        ``fixed_time`` duration, a waypoint speed above ``limits.max_load_speed``,
        a waypoint inside (or within :data:`HOVER_CLEARANCE` of) an obstacle, or
        an obstacle touching the cable of the hovering vehicle at start or goal.
    """

    vehicle: VehicleParams
    limits: Limits
    objective: Objective
    waypoints: tuple[Waypoint, ...]
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)
    name: str = "mission"
    planner_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for attr, cls in (("vehicle", VehicleParams), ("limits", Limits),
                          ("objective", Objective)):
            if not isinstance(getattr(self, attr), cls):
                raise MissionError(f"{attr} must be a {cls.__name__}, "
                                   f"got {type(getattr(self, attr)).__name__}")
        if not isinstance(self.name, str) or not self.name:
            raise MissionError(f"name must be a non-empty string, got {_short(self.name)}")
        if not isinstance(self.planner_options, Mapping):
            raise MissionError(f"[planner] must be a table, got {_short(self.planner_options)}")
        for key in self.planner_options:
            if not isinstance(key, str):
                raise MissionError(f"planner: keys must be strings, got {_short(key)}")
        object.__setattr__(self, "planner_options", dict(self.planner_options))
        wps = tuple(self.waypoints) if isinstance(self.waypoints, (list, tuple)) else None
        if wps is None:
            raise MissionError(f"waypoints must be a list, got {_short(self.waypoints)}")
        obs = tuple(self.obstacles) if isinstance(self.obstacles, (list, tuple)) else None
        if obs is None:
            raise MissionError(f"obstacles must be a list, got {_short(self.obstacles)}")
        for i, w in enumerate(wps):
            if not isinstance(w, Waypoint):
                raise MissionError(f"waypoints[{i}] must be a Waypoint, got {_short(w)}")
        for j, o in enumerate(obs):
            if not isinstance(o, Obstacle):
                raise MissionError(f"obstacles[{j}] must be an Obstacle, got {_short(o)}")
        object.__setattr__(self, "waypoints", wps)
        object.__setattr__(self, "obstacles", obs)
        self._check_waypoints()
        self._check_obstacles()

    def _check_waypoints(self) -> None:
        wps = self.waypoints
        if len(wps) < 2:
            raise MissionError(
                f"waypoints needs at least 2 entries (start and goal), got {len(wps)}")
        for i in range(1, len(wps)):
            if np.linalg.norm(wps[i].position - wps[i - 1].position) <= DUPLICATE_TOLERANCE:
                raise MissionError(
                    f"waypoints[{i}].position {_fmt_vec(wps[i].position)} duplicates "
                    f"waypoints[{i - 1}]")
        if wps[0].time is not None and wps[0].time != 0.0:
            raise MissionError(f"waypoints[0].time must be 0 (the start), got {wps[0].time!r}")
        last_t, last_i = None, None
        for i, w in enumerate(wps):
            if w.time is None:
                continue
            if last_t is not None and w.time <= last_t:
                raise MissionError(
                    f"waypoints[{i}].time must be > waypoints[{last_i}].time ({last_t!r}), "
                    f"got {w.time!r}")
            last_t, last_i = w.time, i
        duration = self.objective.duration
        if self.objective.mode == "fixed_time" and duration is not None:
            for i, w in enumerate(wps):
                if w.time is None:
                    continue
                if i == len(wps) - 1 and not math.isclose(w.time, duration, rel_tol=1e-12):
                    raise MissionError(
                        f"waypoints[{i}].time (the goal) must equal objective.duration "
                        f"({duration!r}), got {w.time!r}")
                if i < len(wps) - 1 and w.time >= duration:
                    raise MissionError(
                        f"waypoints[{i}].time must be < objective.duration ({duration!r}), "
                        f"got {w.time!r}")
        vmax = self.limits.max_load_speed
        if vmax is not None:
            for i, w in enumerate(wps):
                if w.velocity is not None and float(np.linalg.norm(w.velocity)) > vmax:
                    raise MissionError(
                        f"waypoints[{i}].velocity {_fmt_vec(w.velocity)} has speed "
                        f"{float(np.linalg.norm(w.velocity)):.6g} m/s above "
                        f"limits.max_load_speed ({vmax!r})")

    def clearance(self) -> float:
        """Obstacle clearance (m) used by the checks: ``[planner] obstacle_margin`` when the
        mission sets a valid one, else :data:`HOVER_CLEARANCE`."""
        margin = self.planner_options.get("obstacle_margin", HOVER_CLEARANCE)
        if (not _is_number(margin) or not math.isfinite(float(margin))
                or float(margin) < 0.0):
            return HOVER_CLEARANCE  # PlanOptions reports the bad value
        return float(margin)

    def _check_obstacles(self) -> None:
        l = self.vehicle.cable_length
        up = np.array([0.0, 0.0, l])
        last = len(self.waypoints) - 1
        margin = self.clearance()
        for j, o in enumerate(self.obstacles):
            where = f"obstacles[{j}] (center {_fmt_vec(o.center)}, radius {o.radius:.6g})"
            for i, w in enumerate(self.waypoints):
                d = float(np.linalg.norm(w.position - o.center))
                if d < o.radius:
                    raise MissionError(
                        f"waypoints[{i}].position {_fmt_vec(w.position)} is inside {where}: "
                        f"distance {d:.6g} m")
                if d < o.radius + margin:
                    raise MissionError(
                        f"waypoints[{i}].position {_fmt_vec(w.position)} is {d - o.radius:.3g} m "
                        f"from the surface of {where}, closer than the clearance {margin:g} m")
                at_rest = w.velocity is None or not np.any(w.velocity)
                if i in (0, last) and at_rest:
                    # hovering at rest: the quadrotor sits at x_L + l e3 (q = -e3)
                    ds = _segment_point_distance(w.position, w.position + up, o.center)
                    if ds < o.radius + margin:
                        which = "start" if i == 0 else "goal"
                        raise MissionError(
                            f"{where} overlaps the {which} hover volume of waypoints[{i}]: the "
                            f"cable from the load to the quadrotor {l:.6g} m above passes "
                            f"{ds - o.radius:.3g} m from it (need >= {margin:g} m)")

    @property
    def start(self) -> Waypoint:
        """The first waypoint."""
        return self.waypoints[0]

    @property
    def goal(self) -> Waypoint:
        """The last waypoint."""
        return self.waypoints[-1]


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
    p = os.fspath(path)
    try:
        with open(p, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise MissionError(f"{p}: mission file not found") from None
    except IsADirectoryError:
        raise MissionError(f"{p}: is a directory, not a mission file") from None
    except OSError as exc:
        raise MissionError(f"{p}: cannot read mission file: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionError(f"{p}: mission file is not UTF-8 text (byte {exc.start})") from None
    if text.startswith("\ufeff"):
        text = text[1:]
    stem = os.path.splitext(os.path.basename(p))[0] or "mission"
    return mission_from_toml_string(text, source=p, name=stem)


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
                    "gravity": v.gravity},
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
