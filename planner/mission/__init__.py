"""The mission: vehicle, limits, objective, waypoints, obstacles (the planner's problem).

Validated, frozen dataclasses (:mod:`planner.mission.model`) and their plain-dict form
(:mod:`planner.mission.dicts`). The TOML file is read by ``slung.io.mission_toml``.
"""

from .dicts import mission_from_dict, mission_to_dict
from .model import (
    DUPLICATE_TOLERANCE,
    HOVER_CLEARANCE,
    LIMIT_KEYS,
    OBJECTIVE_KEYS,
    OBJECTIVE_MODES,
    OBSTACLE_KEYS,
    SMOOTHNESS_ORDERS,
    TOP_KEYS,
    WAYPOINT_KEYS,
    Limits,
    Mission,
    Objective,
    Obstacle,
    Waypoint,
)

__all__ = ["Mission", "Limits", "Objective", "Waypoint", "Obstacle", "mission_from_dict",
           "mission_to_dict", "OBJECTIVE_MODES", "TOP_KEYS", "LIMIT_KEYS", "OBJECTIVE_KEYS",
           "WAYPOINT_KEYS", "OBSTACLE_KEYS", "SMOOTHNESS_ORDERS", "HOVER_CLEARANCE",
           "DUPLICATE_TOLERANCE"]
