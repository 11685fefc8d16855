"""Public planning API: ``plan(mission, options=None, *, progress=None) -> PlanResult``.

``plan`` solves the spline NLP of :mod:`planner.nlp` over the flat outputs
(load position, yaw; paper Section III) with Ipopt, checks the result densely through the
flatness map, and returns a frozen :class:`PlanResult`; failures raise
:class:`dynamics.errors.InfeasibleError` or :class:`dynamics.errors.SolverError` carrying
Ipopt's status and the worst violated constraint.
"""

from __future__ import annotations

from .options import PlanOptions
from .result import PlanResult
from .solve import plan
from .trajectory import FlatTrajectory

__all__ = ["plan", "PlanOptions", "PlanResult", "FlatTrajectory"]
