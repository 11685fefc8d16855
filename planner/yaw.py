r"""The yaw stage: with the load path planned, plan :math:`\psi(t)` for the least yaw torque.

The yaw is a flat output (paper Section III): it enters only through
:math:`b_{1d} = (\cos\psi, \sin\psi, 0)`, so with :math:`x_L(t)` fixed the thrust direction,
the thrust, the tension, tilt and swing do not change, and :math:`\psi` only turns the body
about :math:`b_3`: it sets :math:`\Omega` and :math:`M` (eqs. 9-10) and through :math:`M` the
rotor thrusts :math:`A^{-1}(f, M)` (:mod:`dynamics.rotors`).

:func:`plan_yaw` makes :math:`\psi` a B-spline on the load's knots (``FlatTrajectory.
yaw_control_points``) and solves, with Ipopt,

.. math::

    \min_c \int_0^T \Big(\frac{M_z}{M_{z,\max}}\Big)^2 dt
    + \epsilon \int_0^T (T^2 \ddot\psi)^2 dt

subject to every row of the limits table (:mod:`planner.limits`: rotor thrusts, body rate,
...) at the constraint samples, :math:`\psi` at the waypoints that give a yaw (the start keeps
the profile's value), and :math:`\dot\psi = 0` at the ends (at rest the body rate vanishes;
:math:`\ddot\psi` enters only the moment, an input, and is left free:
:data:`planner.boundary.YAW_END_ORDERS`). :math:`M_{z,\max}` is the yaw authority of the
rotors at mid-range thrust (or 1 N m without a rotor model). With a free yaw the body turns
with the swinging thrust axis instead of holding a heading against it; when yaws are given they
are reached with the least yaw torque rather than along the smoothstep profile.
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from dynamics.flatness import flatness_function, params_vector

from .boundary import YAW_END_ORDERS
from .constraints import dense_check
from .ipopt import ipopt_solver
from .limits import active_rows, row_parameters
from .nlp import N_XD, _sparse
from .options import YAW_MODES  # noqa: F401 - documented here
from .sample_functions import point_sx
from .spline import basis_matrix, derivative_gram
from .trajectory import FlatTrajectory

__all__ = ["plan_yaw", "YAW_MODES"]


#: Weight of the yaw-acceleration regulariser (keeps the spline smooth where M_z is flat).
_SMOOTH_WEIGHT = 1e-4


def _mz_function() -> ca.Function:
    X = ca.SX.sym("xL_d", 3, N_XD)
    Y = ca.SX.sym("psi_d", 1, 3)
    p = ca.SX.sym("p", 10)
    out = flatness_function()(xL_d=X, psi_d=Y, p=p)
    return ca.Function("yaw_moment", [X, Y, p], [out["M"][2]], ["xL_d", "psi_d", "p"], ["Mz"])


def _mz_inputs(traj, t, p):
    """Mapped inputs of :func:`_mz_function` along ``traj`` at times ``t``."""
    X, Y = traj.flat_derivatives(t)
    return (ca.DM(np.transpose(X, (1, 0, 2)).reshape(3, -1)), ca.DM(Y.reshape(1, -1)),
            ca.repmat(ca.DM(p), 1, t.size))


def _authority(mission, lim) -> float:
    rot = mission.vehicle.rotors
    if rot is None or not lim.has_rotors:
        return 1.0
    return float(rot.max_moments(lim.rotor_lower, lim.rotor_upper)[2])


def _equalities(mission, traj, waypoint_times, knots, d):
    """Rows (k, tau, value): psi^(k)(tau) = value in normalised time."""
    T = traj.duration
    wps = mission.waypoints
    psi0 = float(traj.flat_derivatives([0.0])[1][0, 0])
    rows = [(0, 0.0, psi0)] + [(k, tau, 0.0) for tau in (0.0, 1.0) for k in YAW_END_ORDERS]
    for i, (w, t) in enumerate(zip(wps, waypoint_times, strict=True)):
        if w.yaw is not None and i > 0:
            rows.append((0, min(max(t / T, 0.0), 1.0), float(w.yaw)))
    A = np.array([basis_matrix(knots, d, [tau], k)[0] for k, tau, _ in rows])
    return A, np.array([v for _, _, v in rows])


def plan_yaw(result, options) -> tuple[FlatTrajectory | None, dict]:
    """The least-yaw-torque yaw for ``result``'s load path (see the module docstring).

    Parameters
    ----------
    result : PlanResult
        A plan whose load path is kept.
    options : PlanOptions

    Returns
    -------
    (FlatTrajectory or None, dict)
        The trajectory with the yaw spline (``None`` when the solve fails or the dense check
        does not pass), and a report: ``status``, ``iterations``, ``solve_time_s``,
        ``max_abs_Mz`` before/after (N m), ``authority`` (N m), ``dense_check_margins``.
    """
    from .constraints import resolve_limits

    t0 = time.perf_counter()
    mission, traj = result.mission, result.trajectory
    lim = resolve_limits(mission, options)
    veh = mission.vehicle
    T, d, knots = traj.duration, traj.degree, traj.knots
    n = traj.control_points.shape[0]
    spans = max(int(np.unique(knots).size) - 1, 1)
    tau = np.linspace(0.0, 1.0, options.samples_per_span * spans + 1)
    N = tau.size
    X, _ = traj.flat_derivatives(tau * T)                                   # (N, 3, 7)
    Ytau = np.transpose(X * (T ** np.arange(7.0))[None, None, :], (1, 0, 2)).reshape(3, 7 * N)
    B = [basis_matrix(knots, d, tau, k) for k in range(3)]                  # (N, n) each
    rows = active_rows(lim)
    lo, hi, lp = row_parameters(lim, veh, options, rows)
    lp = lp if lp.size else np.zeros(1)
    p = params_vector(veh)
    point, _ = point_sx(rows)        # symbolic: this NLP differentiates it
    mz = _mz_function()
    auth = _authority(mission, lim)

    c = ca.MX.sym("c", n)
    psi_tau = ca.vertcat(*[ca.mtimes(_sparse(B[k]), c).T for k in range(3)])   # 3 x N
    psi_tau = ca.reshape(psi_tau, 1, 3 * N)
    g_rows = point.map(N, "serial")(ca.DM(Ytau), psi_tau, ca.DM.ones(1, N) / T,
                                    ca.repmat(ca.DM(p), 1, N), ca.repmat(ca.DM(lp), 1, N))
    psi_t = psi_tau * ca.repmat(ca.DM([[1.0, 1.0 / T, 1.0 / T ** 2]]), 1, N)
    Xphys = np.transpose(X, (1, 0, 2)).reshape(3, 7 * N)
    Mz = mz.map(N, "serial")(ca.DM(Xphys), psi_t, ca.repmat(ca.DM(p), 1, N))
    w = np.full(N, T / (N - 1))
    w[[0, -1]] *= 0.5
    G2 = derivative_gram(knots, d, 2)
    J = ca.dot(ca.DM(w), (Mz / auth).T ** 2) + _SMOOTH_WEIGHT * ca.bilin(ca.DM(G2), c, c) / T
    A, b = _equalities(mission, traj, result.waypoint_times, knots, d)
    g = ca.vertcat(ca.vec(g_rows), ca.mtimes(ca.DM(A), c))
    lbg = np.concatenate([np.tile(lo, N), b])
    ubg = np.concatenate([np.tile(hi, N), b])
    keep = ~(np.isinf(lbg) & np.isinf(ubg))
    idx = np.nonzero(keep)[0].tolist()
    solver = ipopt_solver("slung_yaw", {"x": c, "f": J, "g": g[idx]},
                       {"ipopt": {"print_level": 0, "sb": "yes", "mumps_scaling": 0,
                                  "max_iter": 300, "tol": 1e-6,
                                  # exact (SX, n yaw variables: cheap): L-BFGS stopped with
                                  # Error_In_Step_Computation after 122 iterations on the
                                  # rotor-limited L-shaped move of tests/test_rotors.py once
                                  # the load path changed in the last digits; exact: 14
                                  "hessian_approximation": "exact"},
                        "print_time": False, "error_on_fail": False, "expand": True})
    # start: the profile's yaw projected on the spline (least squares)
    psi_prof = traj.flat_derivatives(tau * T)[1][:, 0]
    c0 = np.linalg.lstsq(B[0], psi_prof, rcond=None)[0]
    Mz0 = float(np.max(np.abs(np.array(mz.map(N, "serial")(*_mz_inputs(traj, tau * T, p))))))
    sol = solver(x0=c0, lbg=lbg[keep], ubg=ubg[keep])
    st = solver.stats()
    report = {"status": str(st.get("return_status")), "iterations": int(st.get("iter_count", 0)),
              "max_abs_Mz_profile": Mz0, "authority": auth}
    new = None
    if st.get("success", False):
        cy = np.array(sol["x"]).ravel()
        cand = FlatTrajectory(duration=T, degree=d, knots=knots, control_points=traj.control_points,
                              yaw_breaks=np.array([0.0, 1.0]),
                              yaw_values=np.array([cy @ B[0][0], cy @ B[0][-1]]),
                              yaw_control_points=cy)
        from dynamics.flatness import FlatnessMap

        fmap = FlatnessMap(veh)
        margins = dense_check(fmap, cand, lim, options.dense_dt)      # chunked, bounded memory
        report["dense_check_margins"] = {k: v[0] for k, v in margins.items()}
        tt = np.linspace(0.0, T, max(int(math.ceil(T / options.dense_dt)), 2) + 1)
        report["max_abs_Mz"] = float(np.max(np.abs(np.array(mz.map(tt.size, "serial")(
            *_mz_inputs(cand, tt, p))))))
        if all(v[0] >= -options.check_tol for v in margins.values()):
            new = cand
        else:
            report["status"] += " (dense check failed: profile yaw kept)"
    report["solve_time_s"] = time.perf_counter() - t0
    return new, report
