"""Mission description: vehicle, limits, objective, waypoints, obstacles.

The TOML format is fixed in ``shared/spec/interfaces.md`` (section "Mission file").
This module holds the validated, frozen dataclasses the planner consumes.
Parsing and validation of TOML files live in :func:`load_mission` /
:func:`mission_from_dict` (see below).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from dynamics.params import VehicleParams

OBJECTIVE_MODES = ("min_time", "fixed_time")


@dataclass(frozen=True)
class Limits:
    """Actuator and safety limits (SI units; angles in degrees as in the TOML).

    ``thrust_min``/``thrust_max`` in N, ``tension_min`` in N (>= 0),
    ``control_reserve`` a fraction in [0, 0.5) of ``thrust_max - thrust_min`` kept
    free at each end; optional limits are ``None`` when not set.
    """

    thrust_min: float
    thrust_max: float
    tension_min: float = 0.0
    control_reserve: float = 0.1
    max_body_rate: Optional[float] = None       # rad/s, |Omega|
    max_tilt_deg: Optional[float] = None        # angle(R e3, e3)
    max_cable_angle_deg: Optional[float] = None  # angle(-q, e3)
    max_load_speed: Optional[float] = None      # m/s, |v_L|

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
    ``min_time``.
    """

    mode: str = "min_time"
    duration: Optional[float] = None
    smoothness_order: int = 4


@dataclass(frozen=True)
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


@dataclass(frozen=True)
class Obstacle:
    """A sphere (center in m, radius in m) kept clear by load, cable and quadrotor."""

    center: np.ndarray
    radius: float


@dataclass(frozen=True)
class Mission:
    """A whole planning problem, as read from a mission TOML."""

    vehicle: VehicleParams
    limits: Limits
    objective: Objective
    waypoints: tuple[Waypoint, ...]
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)
    name: str = "mission"
