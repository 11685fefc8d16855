"""Benchmark missions: the bundled examples and a waypoint scaling series.

Every case is a :class:`planner.mission.Mission` that both planners solve under the same
constraints (``planner.constraints.resolve_limits`` with the default ``PlanOptions``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dynamics.errors import InvalidInputError

__all__ = ["Case", "STANDARD_CASES", "SCALING_SIZES", "standard_cases", "scaling_mission",
           "scaling_cases"]

#: name -> (bundled example, description) of the method-comparison cases.
STANDARD_CASES = {
    "rest_to_rest": ("rest_to_rest", "rest-to-rest 3 m, min_time"),
    "waypoints_3d": ("waypoints_3d", "start + 4 waypoints in 3D, min_time, |Omega| <= 12 rad/s"),
    "fixed_time": ("fixed_time", "the same 4-waypoint path, fixed_time 8 s"),
    "obstacle": ("obstacle", "rest-to-rest 4 m past one sphere obstacle, min_time"),
}

#: Numbers of waypoints (start and goal included) of the scaling series.
SCALING_SIZES = (2, 4, 8, 16, 32)


@dataclass(frozen=True)
class Case:
    """One benchmark mission.

    Attributes
    ----------
    name : str
        Identifier used in the tables and the JSON.
    description : str
    mission : planner.mission.Mission
    group : str
        ``"standard"`` (method comparison) or ``"scaling"``.
    n_waypoints : int
        Number of waypoints, start and goal included.
    """

    name: str
    description: str
    mission: object
    group: str
    n_waypoints: int


def standard_cases(names=None) -> list[Case]:
    """The method-comparison cases (all of :data:`STANDARD_CASES`, or those named)."""
    from slung.io.examples import load_example

    names = list(STANDARD_CASES) if names is None else list(names)
    out = []
    for n in names:
        if n not in STANDARD_CASES:
            raise InvalidInputError(
                f"unknown benchmark case {n!r}; allowed: {', '.join(STANDARD_CASES)}")
        example, desc = STANDARD_CASES[n]
        m = load_example(example)
        out.append(Case(n, desc, m, "standard", len(m.waypoints)))
    return out


def scaling_mission(n_waypoints: int):
    """A min-time mission through ``n_waypoints`` (>= 2) load positions, start and goal at rest.

    The path zig-zags forward in x (1.5 m steps) with alternating +-0.8 m in y and a
    0 / 0.4 / 0.8 m cycle in z: every segment is a similar 3D move, so the problem size grows
    linearly with the number of waypoints while the per-segment difficulty stays the same.
    Vehicle and limits as the bundled ``waypoints_3d`` example (|Omega| <= 12 rad/s).
    """
    from slung.io.mission_toml import mission_from_dict

    if isinstance(n_waypoints, bool) or not isinstance(n_waypoints, int) or n_waypoints < 2:
        raise InvalidInputError(f"n_waypoints must be an integer >= 2, got {n_waypoints!r}")
    pts = []
    for i in range(n_waypoints):
        y = 0.0 if i in (0, n_waypoints - 1) else 0.8 * (1 if i % 2 else -1)
        pts.append([1.5 * i, y, 0.4 * (i % 3)])
    d = {"vehicle": {"quad_mass": 0.5, "load_mass": 0.087, "cable_length": 1.0,
                     "inertia": [0.00232, 0.00232, 0.004]},
         "limits": {"thrust_min": 0.5, "thrust_max": 12.0, "tension_min": 0.0,
                    "control_reserve": 0.1, "max_body_rate": 12.0},
         "objective": {"mode": "min_time"},
         "waypoints": [{"position": p} for p in pts]}
    return mission_from_dict(d, name=f"scaling_{n_waypoints}")


def scaling_cases(sizes=SCALING_SIZES) -> list[Case]:
    """:func:`scaling_mission` for each size."""
    out = []
    for n in sizes:
        m = scaling_mission(n)
        length = sum(math.dist(a.position, b.position)
                     for a, b in zip(m.waypoints[:-1], m.waypoints[1:], strict=True))
        out.append(Case(f"scaling_{n}", f"{n} waypoints zig-zag, {length:.1f} m, min_time",
                        m, "scaling", n))
    return out
