r"""``min_time`` with free segment durations (issue 12): the per-segment NLP pipeline.

1. The initial guess of :mod:`planner.solve` (min-snap global spline through the
   sqrt-distance allocation, slowed until it meets the limits) is projected onto one
   B-spline per segment (constrained least squares: rest (:mod:`planner.boundary`),
   waypoint and C^6 join rows hold exactly) with :math:`T_{0,i}` its segment durations.
2. :mod:`planner.segnlp` is solved with the exact per-sample Hessian; the collocation grid
   is doubled until the dense check passes (as in the global NLP).
3. Resolution where the limits bind: the segments whose collocation rows are active get
   nested knots (interior spans doubled, so the previous spline is represented exactly: a
   warm start at the same point) and the problem is re-solved with ``T0`` = the durations
   found (``s = 1``), until the duration improves by less than ``refine_rel`` (0.2 %).

Deterministic: the same mission gives the same sequence of solves.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from dynamics.errors import InvalidInputError
from dynamics.flatness import params_vector

from .boundary import END_ORDERS, end_values
from .limits import row_parameters
from .nlp import N_XD, PLAN_EQUALITY_TOL
from .segnlp import SegStructure, get_seg_solver
from .spline import basis_matrix, yaw_profile
from .trajectory import FlatTrajectory

__all__ = ["seg_trajectory", "plan_min_time_segments"]

_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
REFINE_REL = 2e-3       # stop refining when the duration improves by less than 0.2 %
MAX_LEVELS = 4          # at most this many resolution levels after the first solve
ACTIVE_TOL = 2e-3       # a collocation row within this (relative) of its bound is active
# Trust region on the time scales (used when the unbounded solve fails): every phase keeps
# s_i = T0_i / T_i in [1/rho, rho] and the next phase restarts from its plan with T0 = the
# durations found. Measured (rotor rows, waypoints_3d): the unbounded solve throws its
# first steps far out (the join rows hold s_i^k for k <= 6, the rotor rows x_L^(6)) and
# stops at 500 iterations; with rho = 1.25 the phases converge in 26-80 iterations each.
TRUST_RHO = 1.25
TRUST_SHRINK = 2        # a failed phase is retried from the last plan with rho -> sqrt(rho)
MAX_PHASES = 8
FIRST_ITER = 150        # iteration budget of the unbounded solve (measured successes: 26-115)
PHASE_ITER = 150        # and of every trust-region phase (measured successes: 23-80)


def seg_structure(prob, seg_ctrl, sps) -> SegStructure:
    d = prob.opts.degree
    return SegStructure(degree=d, seg_ctrl=tuple(int(n) for n in seg_ctrl),
                        seg_samples=tuple(int(sps * (n - d) + 1) for n in seg_ctrl),
                        rows=prob.structure.rows,
                        smoothness_order=int(prob.mission.objective.smoothness_order))


def seg_trajectory(st: SegStructure, Pall, T_seg, yaw) -> FlatTrajectory:
    """One clamped spline in ``tau = t/T``: the segments' knots mapped, joins of multiplicity
    ``d + 1`` (an exact representation; C^6 holds through the join rows)."""
    d = st.degree
    T = float(np.sum(T_seg))
    br = np.concatenate([[0.0], np.cumsum(T_seg) / T])
    br[-1] = 1.0
    kn = [np.zeros(d + 1)]
    for i in range(st.S):
        k = st.knots(i)
        inner = k[d + 1:-(d + 1)]
        kn.append(br[i] + inner * (br[i + 1] - br[i]))
        kn.append(np.full(d + 1, br[i + 1]))
    return FlatTrajectory(duration=T, degree=d, knots=np.concatenate(kn),
                          control_points=Pall, yaw_breaks=br, yaw_values=yaw)


def _bounds(prob, sv, st: SegStructure, T_fixed=None):
    """lbg / ubg of the per-segment NLP (row order of segnlp._linear_part)."""
    pos, vel = prob.pos, prob.vel
    lb, ub = [], []

    def eq(v):
        lb.append(np.asarray(v, float))
        ub.append(np.asarray(v, float))

    for i, e, w in ((0, 0, 0), (st.S - 1, 1, len(pos) - 1)):
        vals = end_values(pos[w], vel[w])        # physical: the velocity row carries s_i/T0_i
        for j, k in enumerate(END_ORDERS):
            eq(vals[j] / np.linalg.norm(sv.ends[i][e][k]))
    for i in range(st.S - 1):
        eq(pos[i + 1] / np.linalg.norm(sv.ends[i][1][0]))
        eq(pos[i + 1] / np.linalg.norm(sv.ends[i + 1][0][0]))
        nv = np.linalg.norm(sv.ends[i][1][1])
        v = vel[i + 1]
        lb.append(np.full(3, -np.inf) if v is None else v / nv)
        ub.append(np.full(3, np.inf) if v is None else v / nv)
        eq(np.zeros(3 * (N_XD - 1)))
    if st.fixed_time:
        eq([1.0])
    clo, cup, lp = row_parameters(prob.lim, prob.mission.vehicle, prob.opts, st.rows)
    N = int(sum(st.seg_samples))
    lb.append(np.tile(clo, N))
    ub.append(np.tile(cup, N))
    return np.concatenate(lb), np.concatenate(ub), lp


def _params(prob, sv, st, T0, weights, lp, T_fixed=None):
    lay = sv.p_layout
    p = np.zeros(sv.n_p)
    p[lay["veh"]] = params_vector(prob.mission.vehicle)
    p[lay["T0"]] = T0
    p[lay["w"]] = weights
    yaw = prob.yaw
    psi = [yaw_profile([0.0, 1.0], [yaw[i], yaw[i + 1]], st.sigma(i)) for i in range(st.S)]
    p[lay["psi"]] = np.concatenate(psi).reshape(-1)
    p[lay["lp"]] = lp if lp.size else 0.0
    p[lay["T"]] = T_fixed if T_fixed is not None else float(np.sum(T0))
    return p


def _project(sv, st, target, p, lbg, ubg):
    """Control points closest (least squares on 4 n_i samples per segment) to ``target(i,
    sigma)`` that satisfy every linear row (boundary, waypoints, C^6 joins) at ``s = 1`` (the
    durations ``T0`` of the parameters ``p``)."""
    A, b = _equality_system(sv, st, np.ones(st.S), p, lbg, ubg)
    fits, rhs = [], []
    for i in range(st.S):
        sg = np.linspace(0, 1, 4 * st.seg_ctrl[i])
        fits.append(scipy.sparse.csr_matrix(basis_matrix(st.knots(i), st.degree, sg, 0)))
        rhs.append(target(i, sg))
    F = scipy.sparse.block_diag(fits, format="csr")
    Y = np.vstack(rhs)
    F3 = scipy.sparse.kron(scipy.sparse.eye(3), F, format="csr")
    y3 = Y.reshape(-1, order="F")
    H = (F3.T @ F3 + 1e-9 * scipy.sparse.eye(F3.shape[1])).tocsc()
    K = scipy.sparse.bmat([[2 * H, A.T], [A, None]], format="csc")
    sol = scipy.sparse.linalg.spsolve(K, np.concatenate([2 * F3.T @ y3, b]))
    return sol[:3 * st.n_tot].reshape(st.n_tot, 3, order="F")


def _equality_system(sv, st, s_seg, p, lbg, ubg):
    """``(A, b)``, sparse ``A``: the linear equality rows (boundary, waypoints, C^6 joins;
    normalised by their basis norms) that involve the control points, ``A vec(P) = b`` at
    the time scales ``s_seg`` (the rows are linear in the control points there)."""
    x = np.concatenate([np.zeros(3 * st.n_tot), s_seg])
    A = sv.jac_lin(x, p).sparse()[:, :3 * st.n_tot]
    lo, hi = lbg[:A.shape[0]], ubg[:A.shape[0]]
    keep = np.nonzero(np.isfinite(lo) & (lo == hi) & (np.abs(A).sum(axis=1).A1 > 0))[0]
    return A[keep], lo[keep]


def _on_equality_rows(sv, st, P, s_seg, p, lbg, ubg):
    """``(P, residual)``: the solution's control points, projected onto the linear
    equality rows (:func:`_equality_system`, residual ~m at the waypoints) at its time
    scales when they miss them by more than :data:`planner.nlp.PLAN_EQUALITY_TOL` (a solve
    ending "Solved_To_Acceptable_Level" meets them only to Ipopt's
    ``acceptable_constr_viol_tol``, 1e-2: a 1 cm waypoint miss or a jump at a join), so every
    returned plan passes its waypoints and is C^6, as the global NLP's plans
    (``planner.checked._checked``). The correction ``D`` has the least integral of its
    :data:`planner.solve.PROJECTION_ORDER`-th derivative over the segments (as
    ``planner.solve._Problem.project``: a least-squares one bends the spline near the
    joins, its high derivatives break the limits); then the dense check decides."""
    from .solve import PROJECTION_ORDER, _least_integral
    from .spline import derivative_gram

    A, b = _equality_system(sv, st, s_seg, p, lbg, ubg)
    r = float(np.max(np.abs(A @ P.reshape(-1, order="F") - b), initial=0.0))
    if r > PLAN_EQUALITY_TOL:
        G = scipy.linalg.block_diag(*(derivative_gram(st.knots(i), st.degree,
                                                      PROJECTION_ORDER)
                                      for i in range(st.S)))
        D = _least_integral(np.kron(np.eye(3), G), A.toarray(),
                            (b - A @ P.reshape(-1, order="F"))[:, None])
        P = P + D[:, 0].reshape(st.n_tot, 3, order="F")
        r = float(np.max(np.abs(A @ P.reshape(-1, order="F") - b), initial=0.0))
    return P, r


def _solve_trust(prob, st, T0, P0, weights, progress, stats):
    """The first structure's solve: unbounded time scales, then trust-region phases.

    The unbounded solve (``s_i`` in [1e-2, 1e2]) gets :data:`FIRST_ITER` iterations; if it
    fails, phases with ``s_i`` in ``[1/rho, rho]`` (:data:`TRUST_RHO`) start from the guess.
    Each phase that returns a plan (dense-checked: a valid plan) becomes the start of the
    next, re-centred (``T0`` = its durations, ``s = 1``: the same spline); a phase that fails
    is retried with ``rho -> sqrt(rho)`` (at most :data:`TRUST_SHRINK` times). Stop when no
    time scale is at the box, the duration improves by less than :data:`REFINE_REL`, or
    after :data:`MAX_PHASES`; the shortest plan found is returned.
    Returns ``(traj, margins, res, st)`` like :func:`_solve_level`.
    """
    out = _solve_level(prob, st, T0, P0, weights, progress, stats,
                       max_iter=min(prob.opts.max_iter, FIRST_ITER))
    phases = stats.setdefault("phases", [])
    phases.append(("free", out[2]["status"], out[2]["iterations"], out[0] and out[0].duration))
    if out[0] is not None:
        return out
    first, best, rho, shrinks = out, None, TRUST_RHO, 0
    for _phase in range(MAX_PHASES):
        out = _solve_level(prob, st, T0, P0, weights, progress, stats, s_box=(1 / rho, rho),
                           max_iter=min(prob.opts.max_iter, PHASE_ITER))
        phases.append((round(rho, 4), out[2]["status"], out[2]["iterations"],
                       out[0] and out[0].duration))
        if out[0] is None:
            if best is None or shrinks >= TRUST_SHRINK:
                break
            shrinks += 1
            rho = math.sqrt(rho)
            continue
        gain = 1.0 if best is None else 1.0 - out[0].duration / best[0].duration
        if gain <= 0.0:
            break
        best = out
        s = out[2]["x"][3 * st.n_tot:]
        at_box = np.any(s > rho * (1 - 1e-3)) or np.any(s < (1 + 1e-3) / rho)
        if not at_box or gain < REFINE_REL:
            break
        st, P0 = out[3], out[2]["P"]
        T0 = T0 / s
    return best if best is not None else first


def _solve_level(prob, st, T0, P0, weights, progress, stats, s_box=(1e-2, 1e2),
                 max_iter=None):
    """One structure: solve, double the grid until the dense check passes.

    ``s_box``: the bounds of every time scale ``s_i = T0_i / T_i``; ``max_iter``: Ipopt's
    iteration budget (default ``PlanOptions.max_iter``). ``res["P"]`` holds the control points.
    """
    from .checked import _dense_check, margins_ok

    opts = prob.opts
    x0 = np.concatenate([P0.reshape(-1, order="F"), np.ones(st.S)])
    sps = opts.samples_per_span
    res = None
    for _refinement in range(opts.max_refinements + 1):
        t0 = time.perf_counter()
        sv, cached = get_seg_solver(st, opts.print_level, max_iter or opts.max_iter, opts.tol)
        stats["setup_time_s"] += 0.0 if cached else time.perf_counter() - t0
        lbg, ubg, lp = _bounds(prob, sv, st)
        p = _params(prob, sv, st, T0, weights, lp)
        lbx = np.concatenate([np.full(3 * st.n_tot, -np.inf), np.full(st.S, s_box[0])])
        ubx = np.concatenate([np.full(3 * st.n_tot, np.inf), np.full(st.S, s_box[1])])
        cb = sv.callback
        cb.arm(progress, lbg, ubg)
        t0 = time.perf_counter()
        r = sv.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        cb.disarm()
        ist = sv.solver.stats()
        res = {"x": np.array(r["x"]).ravel(), "g": np.array(r["g"]).ravel(),
               "f": float(r["f"]), "status": str(ist.get("return_status", "unknown")),
               "iterations": int(ist.get("iter_count", 0)),
               "solve_time_s": time.perf_counter() - t0, "lbg": lbg, "ubg": ubg, "sv": sv}
        stats["iterations"] += res["iterations"]
        stats["solve_time_s"] += res["solve_time_s"]
        x = res["x"]
        P = x[:3 * st.n_tot].reshape(st.n_tot, 3, order="F")
        s_seg = x[3 * st.n_tot:]
        Tseg = T0 / s_seg
        try:
            P, r = _on_equality_rows(sv, st, P, s_seg, p, lbg, ubg)
            res["P"], res["equality_residual"] = P, r
            traj = seg_trajectory(st, P, Tseg, prob.yaw)
            margins = _dense_check(prob, traj)
        except (ValueError, InvalidInputError, RuntimeError):
            traj, margins = None, {"nonfinite": (-math.inf, 0.0)}
            res["P"] = P
        else:
            if not r <= PLAN_EQUALITY_TOL:                       # (also NaN)
                margins["equality_rows"] = (1.0 - r / PLAN_EQUALITY_TOL, 0.0)
        if res["status"] not in _SUCCESS:
            return None, margins, res, st
        if margins_ok(margins, opts.check_tol):
            return traj, margins, res, st
        x0 = x
        sps *= 2
        st = SegStructure(st.degree, st.seg_ctrl,
                          tuple(int(sps * (n - st.degree) + 1) for n in st.seg_ctrl),
                          st.rows, st.smoothness_order, st.fixed_time, st.warm)
    return None, margins, res, st


def _active_segments(res, st) -> np.ndarray:
    sv = res["sv"]
    sl = sv.g_blocks["colloc"]
    g, lo, hi = res["g"][sl], res["lbg"][sl], res["ubg"][sl]
    act = (np.abs(g - lo) < ACTIVE_TOL) | (np.abs(hi - g) < ACTIVE_TOL)
    n_con = len(st.con_names())
    per_sample = act.reshape(-1, n_con).any(axis=1)
    seg_of = np.concatenate([np.full(n, i) for i, n in enumerate(st.seg_samples)])
    return np.bincount(seg_of, weights=per_sample, minlength=st.S) > 0


def _refined(st, active, sps):
    """Nested refinement: active segments get their interior spans halved."""
    d = st.degree
    ctrl = [2 * (n - d - 1) + 1 + d + 1 if a else n for n, a in zip(st.seg_ctrl, active)]
    return SegStructure(d, tuple(ctrl), tuple(int(sps * (n - d) + 1) for n in ctrl),
                        st.rows, st.smoothness_order, st.fixed_time, warm=True)


def plan_min_time_segments(prob, P_glob, T_glob, tau_wp, progress, stats):
    """Free segment durations; returns ``(traj, margins, res, tau_wp)`` like the cascade."""
    opts = prob.opts
    d = opts.degree
    S = len(prob.pos) - 1
    st = seg_structure(prob, [2 * (d + 1) - 2 + opts.ctrl_per_segment] * S,
                       opts.samples_per_span)
    T0 = T_glob * np.diff(tau_wp)
    glob = prob.trajectory(P_glob, T_glob, tau_wp)

    def target(i, sg):
        tau = tau_wp[i] + sg * (tau_wp[i + 1] - tau_wp[i])
        return glob.flat_derivatives(tau * T_glob)[0][:, :, 0]

    P0 = _fit(prob, st, target, T0)
    weights = (1.0, 0.0, opts.smoothness_weight / max(_quad(st, P0), 1e-300))
    best = _solve_trust(prob, st, T0, P0, weights, progress, stats)
    stats["levels"] = [(st.n_tot, best[2]["status"], best[0] and best[0].duration)]
    if best[0] is None:
        return (*best[:3], tau_wp)
    # measured: with one segment the nested refinement converges in 3 levels
    # (rest_to_rest 2.02 -> 1.87 -> 1.84 s); with several segments the refined NLP did not
    # converge in 200 warm-started iterations (waypoints_3d), so it is not tried there
    for _level in range(min(opts.resolution_levels, MAX_LEVELS) if S == 1 else 0):
        traj, _m, res, st_b = best
        active = _active_segments(res, st_b)
        if not active.any():
            break
        st_n = _refined(st_b, active, opts.samples_per_span)
        Tseg = _durations(traj)
        P = _fit(prob, st_n, lambda i, sg, traj=traj, Tseg=Tseg: _eval_seg(traj, Tseg, i, sg),
                 Tseg)
        out = _solve_level(prob, st_n, Tseg, P, weights, progress, stats)
        stats["levels"].append((st_n.n_tot, out[2]["status"],
                                out[0] and out[0].duration))
        if out[0] is None or out[0].duration > traj.duration * (1 - 1e-9):
            break
        gain = 1.0 - out[0].duration / traj.duration
        best = out
        if gain < REFINE_REL:
            break
    traj = best[0]
    br = traj.yaw_breaks
    return traj, best[1], best[2], np.asarray(br)


def _durations(traj) -> np.ndarray:
    return np.diff(traj.yaw_breaks) * traj.duration


def _eval_seg(traj, Tseg, i, sg):
    t0 = float(np.sum(Tseg[:i]))
    t = t0 + sg * Tseg[i]
    t = np.clip(t, 0.0, traj.duration)
    # evaluate inside the segment: nudge the ends off the joins (multiplicity d + 1)
    eps = 1e-12 * traj.duration
    t = np.clip(t, t0 + eps, t0 + Tseg[i] - eps)
    return traj.flat_derivatives(t)[0][:, :, 0]


def _quad(st, Pall) -> float:
    from .spline import derivative_gram

    off = st.offsets
    q = 0.0
    for i in range(st.S):
        G = derivative_gram(st.knots(i), st.degree, st.smoothness_order)
        Pi = Pall[off[i]:off[i + 1]]
        q += float(np.sum(Pi * (G @ Pi)))
    return q


def _fit(prob, st, target, T0):
    sv, _ = get_seg_solver(st, prob.opts.print_level, prob.opts.max_iter, prob.opts.tol)
    lbg, ubg, lp = _bounds(prob, sv, st)
    return _project(sv, st, target, _params(prob, sv, st, T0, (1.0, 0.0, 0.0), lp), lbg, ubg)
