"""Mission description: vehicle, limits, objective, waypoints, obstacles.

The TOML format is fixed in ``shared/spec/interfaces.md`` (section "Mission file").
This module holds the validated, frozen dataclasses the planner consumes
(:mod:`planner.mission.dicts` converts them from and to plain dicts; the TOML file
itself is read and written by the application layer, ``slung.io.mission_toml``).

Physical feasibility (hover thrust inside the planned thrust bounds, ...) is
checked by the planner before it solves (``planner.solve``), not here.

Every validation failure raises a one-line :class:`~dynamics.errors.MissionError`
that names the offending field by its TOML path (``limits.thrust_max``,
``waypoints[1].position``; array indices are 0-based, in file order) and the bad
value. The dataclasses validate themselves in ``__post_init__``, so a mission
built in Python is checked exactly like one read from a file.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from typing import Mapping, Optional

import numpy as np

from dynamics.errors import MissionError
from dynamics.params import VehicleParams
from planner.options import PlanOptions

from .validation import (  # noqa: F401 - re-used by the parsers
    _angle_deg,
    _at,
    _check_keys,
    _fmt_vec,
    _is_number,
    _number,
    _optional_positive,
    _positive,
    _prefix,
    _require,
    _segment_point_distance,
    _short,
    _table,
    _vec3,
)

OBJECTIVE_MODES = ("min_time", "fixed_time")

#: Keys accepted at each level of a mission file.
TOP_KEYS = ("name", "vehicle", "limits", "objective", "waypoints", "obstacles", "planner")
LIMIT_KEYS = ("thrust_min", "thrust_max", "tension_min", "control_reserve", "max_body_rate",
              "max_tilt_deg", "max_cable_angle_deg", "max_load_speed", "rotor_thrust_min",
              "rotor_thrust_max")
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
        angle limit outside (0, 180) degrees; non-numbers, NaN and inf;
        ``rotor_thrust_min`` without ``rotor_thrust_max``, ``rotor_thrust_min < 0`` or
        ``>= rotor_thrust_max``.

    ``rotor_thrust_min``/``rotor_thrust_max`` (N per rotor, spec "Rotor model") are enforced
    when ``rotor_thrust_max`` is given (the vehicle must then have a rotor model); the
    control reserve narrows the rotor range the same way as the collective range.
    """

    thrust_min: float
    thrust_max: float
    tension_min: float = 0.0
    control_reserve: float = 0.1
    max_body_rate: Optional[float] = None       # rad/s, |Omega|
    max_tilt_deg: Optional[float] = None        # angle(R e3, e3)
    max_cable_angle_deg: Optional[float] = None  # angle(-q, e3)
    max_load_speed: Optional[float] = None      # m/s, |v_L|
    rotor_thrust_min: Optional[float] = None    # N per rotor (default 0 with rotor_thrust_max)
    rotor_thrust_max: Optional[float] = None    # N per rotor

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
        values.update(self._rotor_values(p))
        for k, v in values.items():
            object.__setattr__(self, k, v)

    def _rotor_values(self, p: str) -> dict:
        rmax = _optional_positive(self.rotor_thrust_max, f"{p}.rotor_thrust_max")
        if self.rotor_thrust_min is None:
            return {"rotor_thrust_min": 0.0 if rmax is not None else None,
                    "rotor_thrust_max": rmax}
        rmin = _number(self.rotor_thrust_min, f"{p}.rotor_thrust_min")
        if rmax is None:
            raise MissionError(f"{p}.rotor_thrust_min needs {p}.rotor_thrust_max")
        if rmin < 0.0:
            raise MissionError(f"{p}.rotor_thrust_min must be >= 0, got {rmin!r}")
        if rmin >= rmax:
            raise MissionError(f"{p}.rotor_thrust_max must be > rotor_thrust_min ({rmin!r}), "
                               f"got {rmax!r}")
        return {"rotor_thrust_min": rmin, "rotor_thrust_max": rmax}

    @property
    def has_rotor_limits(self) -> bool:
        """True when the rotor thrusts are limited (``rotor_thrust_max`` given)."""
        return self.rotor_thrust_max is not None

    @property
    def rotor_lower(self) -> float:
        """Planned lower rotor-thrust bound after the control reserve, in N."""
        span = self.rotor_thrust_max - self.rotor_thrust_min
        return self.rotor_thrust_min + self.control_reserve * span

    @property
    def rotor_upper(self) -> float:
        """Planned upper rotor-thrust bound after the control reserve, in N."""
        span = self.rotor_thrust_max - self.rotor_thrust_min
        return self.rotor_thrust_max - self.control_reserve * span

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
        for k in ("max_body_rate", "max_tilt_deg", "max_cable_angle_deg", "max_load_speed",
                  "rotor_thrust_min", "rotor_thrust_max"):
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
        self._check_rotors()

    def _check_rotors(self) -> None:
        lim, veh = self.limits, self.vehicle
        if not lim.has_rotor_limits:
            return
        if veh.rotors is None:
            raise MissionError("limits.rotor_thrust_max needs the rotor model: set "
                               "vehicle.arm_length (and rotor_layout, torque_coefficient)")
        if 4.0 * lim.rotor_upper <= veh.hover_thrust:
            raise MissionError(
                f"limits.rotor_thrust_max: four rotors give at most {4 * lim.rotor_upper:.4g} N "
                f"after control_reserve, the vehicle needs {veh.hover_thrust:.4g} N to hover")
        if 4.0 * lim.rotor_lower >= veh.hover_thrust:
            raise MissionError(
                f"limits.rotor_thrust_min: four rotors give at least {4 * lim.rotor_lower:.4g} N "
                f"after control_reserve, above the hover thrust {veh.hover_thrust:.4g} N")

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

