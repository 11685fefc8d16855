"""A solution made a plan and checked: its projection onto the boundary and waypoint rows,
its trajectory, and the dense check of every limit (:func:`_checked`; used by
:mod:`planner.refine` and :mod:`planner.segsolve`)."""

from __future__ import annotations

import math

import numpy as np

from dynamics.errors import InvalidInputError

from .constraints import dense_check
from .nlp import PLAN_EQUALITY_TOL

__all__ = ["margins_ok"]


def margins_ok(m: dict, tol: float) -> bool:
    """Whether every dense-check margin ``(margin, time)`` is at least ``-tol``."""
    return all(v[0] >= -tol for v in m.values())


def _dense_check(prob, traj):
    # issue 14: chunked (bounded memory at any duration), planner.constraints.dense_check
    return dense_check(prob.fmap, traj, prob.lim, prob.opts.dense_dt)


def _checked(pr, P, T, tau_wp, cy):
    """``(trajectory, dense-check margins)`` of a solution (``None`` when it is not finite).

    The boundary and waypoint rows hold to :data:`planner.nlp.PLAN_EQUALITY_TOL` in every
    plan, whatever Ipopt's status: a solve that ends "Solved_To_Acceptable_Level" meets them
    only to Ipopt's ``acceptable_constr_viol_tol`` (1e-2), a handed-on iterate
    (``planner.refine._best_iterate``) to ``planner.refine.RESTART_FEASIBLE``. With the load
    spline alone such a solution is projected onto those rows first
    (:meth:`planner.solve._Problem.project`), then checked; with a joint yaw spline (not
    projected) an unmet row fails the check as the margin ``"equality_rows"`` (``1 - residual
    / PLAN_EQUALITY_TOL``)."""
    try:
        rows = pr.equality_rows(tau_wp, T)                  # built once per check
        r = pr.equality_residual(P, tau_wp, T, rows)
        if r > PLAN_EQUALITY_TOL and cy is None:
            P = pr.project(P, tau_wp, T, rows)
            r = pr.equality_residual(P, tau_wp, T, rows)
        traj = pr.trajectory(P, T, tau_wp, cy)
        margins = _dense_check(pr, traj)
    except (ValueError, InvalidInputError, np.linalg.LinAlgError):
        return None, {"nonfinite": (-math.inf, 0.0)}
    if not r <= PLAN_EQUALITY_TOL:                           # (also NaN)
        margins["equality_rows"] = (1.0 - r / PLAN_EQUALITY_TOL, 0.0)
    return traj, margins
