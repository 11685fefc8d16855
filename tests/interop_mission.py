"""The plan shared by the interop and export tests (not a test module)."""

from __future__ import annotations

from planner.mission import mission_from_dict

#: A gentle fixed-time plan with a yaw turn and an obstacle (shared with the tool tests).
MISSION = {
    "name": "interop",
    "vehicle": {"quad_mass": 0.5, "load_mass": 0.087, "cable_length": 1.0,
                "inertia": [0.00232, 0.00232, 0.004]},
    "limits": {"thrust_min": 0.5, "thrust_max": 12.0, "tension_min": 0.0},
    "objective": {"mode": "fixed_time", "duration": 4.0},
    "waypoints": [{"position": [0.0, 0.0, 0.0], "yaw": 0.0},
                  {"position": [1.0, 0.6, 0.3]},
                  {"position": [2.0, 0.0, 0.5], "yaw": 0.6}],
    "obstacles": [{"center": [1.0, -0.8, 0.0], "radius": 0.3}],
}


def plan_mission(**changes):
    from planner.api import plan

    d = {**MISSION, **changes}
    return plan(mission_from_dict(d))
