r"""One time allocation solved: NLP numbers, grid refinement, free passage times, dense check.

:func:`_solve_allocation` is the inner loop of every flat plan (:mod:`planner.solve`,
:mod:`planner.mintime`): it fills the cached NLP of :mod:`planner.nlp` with a mission's
numbers (:func:`_nlp_input`), solves it, frees the interior passage times
(:mod:`planner.passage`) where :func:`planner.passage.free_allocation` allows, and doubles the
collocation grid until the plan passes the dense check of every limit.
"""

from __future__ import annotations

import math
import time

import numpy as np

from dynamics.errors import InvalidInputError
from dynamics.flatness import params_vector

from .boundary import END_ORDERS, end_values
from .constraints import dense_check
from .limits import row_parameters
from .nlp import NLPInput, get_solver, join_x, solve_nlp, split_passage, split_x
from .passage import MIN_SEGMENT_FRACTION, at_window_edge, window_bounds, windows
from .spline import basis_matrix, yaw_profile
from .yaw_joint import yaw_bounds, yaw_guess

__all__ = ["SUCCESS", "INFEASIBLE", "MAX_RECENTRES", "margins_ok"]

#: Ipopt statuses taken as a solution / as a proof of infeasibility.
SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
INFEASIBLE = ("Infeasible_Problem_Detected",)


def margins_ok(m: dict, tol: float) -> bool:
    """Whether every dense-check margin ``(margin, time)`` is at least ``-tol``."""
    return all(v[0] >= -tol for v in m.values())


def _nlp_input(prob, sv, P, T0, tau_wp, mode, fixed_s: bool, gram):
    st = prob.structure
    lim, opts = prob.lim, prob.opts
    veh = prob.mission.vehicle
    n, N = st.n_ctrl, st.n_colloc
    d, kn = st.degree, prob.knots
    # boundary bounds (rows normalised exactly as in nlp._build; the velocity row is
    # multiplied by the time scale there, so its value is the physical one)
    lb, ub = [], []
    for i, Bb in ((0, sv.B0), (len(prob.pos) - 1, sv.B1)):
        vals = end_values(prob.pos[i], prob.vel[i])
        for j, k in enumerate(END_ORDERS):
            v = vals[j] / np.linalg.norm(Bb[k])
            lb.append(v)
            ub.append(v)
    nI = st.n_interior
    Wpos = np.array([basis_matrix(kn, d, [tau_wp[i]], 0)[0] for i in range(1, nI + 1)])
    Wvel = np.array([basis_matrix(kn, d, [tau_wp[i]], 1)[0] for i in range(1, nI + 1)])
    if nI:
        lb.append(prob.pos[1:-1].reshape(-1))
        ub.append(prob.pos[1:-1].reshape(-1))
        vl = np.array([np.full(3, -np.inf) if v is None else v for v in prob.vel[1:-1]])
        vu = np.array([np.full(3, np.inf) if v is None else v for v in prob.vel[1:-1]])
        lb.append(vl.reshape(-1))
        ub.append(vu.reshape(-1))
    if st.yaw:
        ylo, yhi = yaw_bounds(prob, sv, tau_wp)
        lb.append(ylo)
        ub.append(yhi)
    if st.passage:
        lb.append(MIN_SEGMENT_FRACTION * np.diff(tau_wp))
        ub.append(np.full(nI + 1, np.inf))
    clo, cup, lp = row_parameters(lim, veh, opts, st.rows)
    lb.append(np.tile(clo, N))
    ub.append(np.tile(cup, N))
    lbg, ubg = np.concatenate(lb), np.concatenate(ub)
    assert lbg.size == sv.n_g, (lbg.size, sv.n_g)

    quad = float(np.sum(P * (gram @ P)))
    nu = 1.0 / max(quad, 1e-300)
    if mode == "min_time":
        weights = (1.0, 0.0, opts.smoothness_weight * nu)
    else:
        weights = (0.0, nu, 0.0)
    x0 = join_x(st, P, yaw_guess(prob, tau_wp) if st.yaw else None, 1.0, tau_wp[1:-1])
    lbx = np.full(sv.n_x, -np.inf)
    ubx = np.full(sv.n_x, np.inf)
    if fixed_s:
        lbx[st.i_s] = ubx[st.i_s] = 1.0
    else:
        lbx[st.i_s], ubx[st.i_s] = 1e-2, 1e2
    if st.passage:
        lbx[st.i_s + 1:], ubx[st.i_s + 1:] = window_bounds(kn, d, st.passage)
    psi_tau = yaw_profile(tau_wp, prob.yaw, st.tau_colloc)
    return NLPInput(veh=params_vector(veh), T0=T0, weights=weights, psi_tau=psi_tau,
                    Wpos=Wpos.reshape(nI, n), Wvel=Wvel.reshape(nI, n),
                    lp=lp, lbg=lbg, ubg=ubg,
                    lbx=lbx, ubx=ubx, x0=x0)


def _dense_check(prob, traj):
    # issue 14: chunked (bounded memory at any duration), planner.constraints.dense_check
    return dense_check(prob.fmap, traj, prob.lim, prob.opts.dense_dt)


#: How many times the windows of free passage times (planner.passage) may be re-centred
#: after a solution that sits on a window's edge.
MAX_RECENTRES = 3


def _solve_allocation(prob, mode, T0, P0, tau_wp, fixed_s, progress, stats):
    """Solve with refinement of the collocation grid until the dense check passes.

    With free passage times (:func:`free_allocation`, :mod:`planner.passage`) the NLP is
    solved first with the given allocation ``tau_wp``, then with the passage times free,
    warm-started from that optimum; the windows are re-centred on the solution and the NLP
    solved again while a passage time sits on a window edge (at most
    :data:`MAX_RECENTRES` times). If the free solve fails, the fixed allocation's optimum goes
    on (``stats["allocation"]`` says which ran). ``res["tau_wp"]`` is the allocation of the
    returned solution.
    """
    opts = prob.opts
    sps = opts.samples_per_span
    P, s, cy = P0, 1.0, None
    tau_wp = np.asarray(tau_wp, dtype=float)
    free = prob.free_passage()
    gram_cache = {}
    last = None
    refinement = recentres = 0
    pr, warm = prob, False
    stage = "fixed" if free else "final"
    fallback = None
    stats["allocation"] = "fixed"
    while True:
        t0 = time.perf_counter()
        sv, cached = get_solver(pr.structure, opts.print_level, opts.max_iter, opts.tol,
                                progress is not None)
        stats["setup_time_s"] += 0.0 if cached else time.perf_counter() - t0
        gram = gram_cache.setdefault(pr.structure.smoothness_order, sv.gram)
        inp = _nlp_input(pr, sv, P0, T0, tau_wp, mode, fixed_s, gram)
        if warm:
            inp.x0 = join_x(pr.structure, P, cy, s, tau_wp[1:-1])
        res = solve_nlp(sv, inp, progress)
        stats["iterations"] += res["iterations"]
        stats["solve_time_s"] += res["solve_time_s"]
        stats["refinements"] = refinement
        P, cy, s = split_x(pr.structure, res["x"])
        if pr.structure.passage:
            tau_wp = np.concatenate([[0.0], split_passage(pr.structure, res["x"]), [1.0]])
        res["tau_wp"] = tau_wp
        T = T0 / s
        last = res
        warm = True
        if res["status"] not in SUCCESS:
            if pr.structure.passage and fallback is not None:
                # the free allocation failed: go on from the fixed allocation's optimum
                stats["allocation"] = f"fixed (free passage times: {res['status']})"
                pr0, (P, cy, s, tau_wp) = fallback
                pr = pr0.with_samples(sps)
                free, fallback, stage = False, None, "final"
                continue
            return None, _checked(pr, P, T, tau_wp, cy)[1], res
        if stage == "fixed":
            # measured: from the min-snap guess the exact Hessian with the passage times free
            # takes huge first steps and fails (waypoints_3d: 250 iterations); from the
            # fixed-allocation optimum it converges
            stage = "final"
            fallback = (pr, (P, cy, s, tau_wp))
            stats["allocation"] = "free"
            pr = pr.with_passage(windows(pr.knots, pr.structure.degree, tau_wp))
            continue
        if free and recentres < MAX_RECENTRES and at_window_edge(
                pr.knots, pr.structure.degree, pr.structure.passage, tau_wp[1:-1]):
            recentres += 1
            stats["passage_recentres"] = recentres
            pr = pr.with_passage(windows(pr.knots, pr.structure.degree, tau_wp))
            continue
        traj, margins = _checked(pr, P, T, tau_wp, cy)
        if margins_ok(margins, opts.check_tol):
            return traj, margins, res
        if refinement == opts.max_refinements:
            return None, margins, last
        refinement += 1
        sps *= 2
        pr = pr.with_samples(sps)


def _checked(pr, P, T, tau_wp, cy):
    """``(trajectory, dense-check margins)`` of a solution (``None`` when it is not finite)."""
    try:
        traj = pr.trajectory(P, T, tau_wp, cy)
        return traj, _dense_check(pr, traj)
    except (ValueError, InvalidInputError):
        return None, {"nonfinite": (-math.inf, 0.0)}
