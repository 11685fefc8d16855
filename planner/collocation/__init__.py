"""Full-state direct collocation planner (see :mod:`planner.collocation.solve`)."""

from .solve import (
    NV,
    NX,
    CollocationOptions,
    CollocationResult,
    collocation_dynamics,
    plan_collocation,
    quat_to_rot_ca,
)

__all__ = ["CollocationOptions", "CollocationResult", "plan_collocation",
           "collocation_dynamics", "quat_to_rot_ca", "NX", "NV"]
