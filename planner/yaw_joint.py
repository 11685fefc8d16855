r"""The joint yaw (``PlanOptions(yaw="joint")``): :math:`\psi(t)` planned in the load-path NLP.

The yaw is a flat output (paper Section III): it enters the map only through
:math:`b_{1d} = (\cos\psi, \sin\psi, 0)`, which turns the body about :math:`b_3` and so sets
:math:`\Omega_3`, :math:`M_3` (eqs. 9-10) and, through :math:`A^{-1}(f, M)`, the rotor
thrusts. In the joint mode the yaw B-spline's control points :math:`y` (same knots and
degree as the load spline, :math:`\psi^{(k)}(t) = (s/T_0)^k B^{(k)}(t/T) y`) are decision
variables of :mod:`planner.nlp` beside the load's, so the optimiser may turn the body to keep
the yaw moment and the rotor thrusts inside their limits instead of slowing the load down.
Conditions (:func:`yaw_bounds`): :math:`\psi(0)` = the profile's start value (the first given
yaw, else 0), :math:`\dot\psi = 0` at both ends
(:data:`planner.boundary.YAW_ROW_ORDERS`: the yaw state; :math:`\ddot\psi`, the yaw moment's,
is free), :math:`\psi` = the given yaw at
every waypoint that gives one (the goal included); elsewhere the yaw is free. A small
yaw-acceleration regulariser (:data:`planner.nlp.YAW_SMOOTH_WEIGHT`) keeps it smooth where
no limit binds.

Fixed-duration solves (``fixed_time``, a goal time, and the bisection of ``min_time`` with
interior waypoint times) use the exact Hessian (:class:`planner.sample_hessian.SampleHessian`)
with the joint yaw: the objective's curvature in the yaw is only the small regulariser, and
without the constraints' curvature Ipopt hit max_iter (measured, the L-shaped move of
``tests/test_yaw_joint.py`` at a fixed 2.8 s: "objective" and L-BFGS 500 iterations,
"exact" 133).

Not combined with ``free_durations = 1`` (the per-segment NLP, :mod:`planner.segnlp`, has no
yaw variables): :class:`planner.options.PlanOptions` refuses the pair.
"""

from __future__ import annotations

import math

import numpy as np

from .boundary import YAW_END_ORDERS
from .spline import basis_matrix, yaw_profile

__all__ = ["joint_yaw", "yaw_bounds", "yaw_guess"]


def joint_yaw(mission, opts, lim) -> bool:
    """Whether the yaw spline is a decision variable of the load-path NLP.

    ``yaw="joint"``: always; ``yaw="auto"``: for ``min_time`` missions with rotor limits
    (``lim.has_rotors``: the rotor rows bound the yaw moment) where no waypoint gives a yaw or
    a time (with interior times ``min_time`` bisects over fixed-time solves; measured on the
    L-shaped move with an interior time: the same 2.727 s at 1.9x the CPU time, 248 s against
    132 s, and 3.63 s before the exact Hessian was used there), unless ``free_durations = 1``
    (the per-segment NLP has no yaw variables); otherwise the smoothstep profile.
    """
    if opts.yaw == "joint":
        return True
    return (opts.yaw == "auto" and mission.objective.mode == "min_time" and lim.has_rotors
            and not opts.free_durations
            and all(w.yaw is None and w.time is None for w in mission.waypoints))


def yaw_bounds(prob, sv, tau_wp) -> tuple[np.ndarray, np.ndarray]:
    """``(lb, ub)`` of the NLP's yaw rows ``yaw_start``, ``yaw_goal``, ``wp_yaw`` (in the
    order and normalisation of :func:`planner.nlp._build`); rad in normalised time."""
    wps = prob.mission.waypoints
    lo, hi = [], []
    for Bb, psi0 in ((sv.B0, float(prob.yaw[0])),
                     (sv.B1, None if wps[-1].yaw is None else float(wps[-1].yaw))):
        nr = np.linalg.norm(Bb[0])
        v0 = (-math.inf, math.inf) if psi0 is None else (psi0 / nr,) * 2
        lo += [v0[0]] + [0.0] * len(YAW_END_ORDERS)
        hi += [v0[1]] + [0.0] * len(YAW_END_ORDERS)
    for w in wps[1:-1]:
        lo.append(-math.inf if w.yaw is None else float(w.yaw))
        hi.append(math.inf if w.yaw is None else float(w.yaw))
    return np.array(lo), np.array(hi)


def yaw_guess(prob, tau_wp) -> np.ndarray:
    """Yaw control points fitting the smoothstep profile (least squares at the
    collocation samples; exact for a constant yaw)."""
    st = prob.structure
    tau = st.tau_colloc
    B = basis_matrix(prob.knots, st.degree, tau, 0)
    psi = yaw_profile(tau_wp, prob.yaw, tau)[:, 0]
    return np.linalg.lstsq(B, psi, rcond=None)[0]
