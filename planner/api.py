"""Public planning API: ``plan(mission, options=None, *, progress=None) -> PlanResult``.

``plan`` solves the spline NLP of :mod:`planner.nlp` over the flat outputs
(load position, yaw; paper Section III) with Ipopt, checks the result densely through the
flatness map, and returns a frozen :class:`PlanResult`; failures raise
:class:`dynamics.errors.InfeasibleError` or :class:`dynamics.errors.SolverError` carrying
Ipopt's status and the worst violated constraint.
"""

from __future__ import annotations

import dataclasses

from .options import PlanOptions
from .result import PlanResult
from .solve import plan as plan_load_path
from .trajectory import FlatTrajectory

__all__ = ["plan", "PlanOptions", "PlanResult", "FlatTrajectory"]


def plan(mission, options: PlanOptions | None = None, *, progress=None) -> PlanResult:
    """Plan ``mission``: the load path (:func:`planner.solve.plan`), then the yaw stage.

    With ``options.yaw == "min_torque"`` the yaw is re-planned for the least yaw torque on the
    planned load path (:func:`planner.yaw.plan_yaw`); if that solve or its dense check fails,
    the profile yaw is kept. ``stats["yaw"]`` reports what happened.
    """
    res = plan_load_path(mission, options, progress=progress)
    opts = res.options
    if opts.yaw == "profile":
        return res
    from .yaw import plan_yaw

    traj, report = plan_yaw(res, opts)
    stats = dict(res.stats, yaw=report)
    if traj is None:
        return dataclasses.replace(res, stats=stats)
    if "dense_check_margins" in report:
        stats["dense_check_margins"] = report["dense_check_margins"]
    return dataclasses.replace(res, trajectory=traj, stats=stats)
