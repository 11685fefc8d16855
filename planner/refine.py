r"""One time allocation solved: NLP numbers, grid refinement, free passage times, dense check.

:func:`_solve_allocation` is the inner loop of every flat plan (:mod:`planner.solve`,
:mod:`planner.mintime`): it fills the cached NLP of :mod:`planner.nlp` with a mission's
numbers (:func:`_nlp_input`), solves it, frees the interior passage times
(:mod:`planner.passage`) where :func:`planner.passage.free_allocation` allows, and refines the
collocation grid where the plan fails the dense check of every limit until it passes
(:func:`refined_samples`).
"""

from __future__ import annotations

import time

import numpy as np

from dynamics.flatness import params_vector

from .boundary import END_ORDERS, end_values
from .checked import _checked, margins_ok
from .grid import (
    COLD_POLISH_GIVE_UP,
    LOCAL_REFINEMENT,
    LOCAL_WARM_HESSIANS,
    WARM_START,
    WARM_START_HESSIANS,
    refined_samples,
    warm_multipliers,
)
from .limits import row_parameters
from .nlp import NLPInput, get_solver, join_x, solve_nlp, split_passage, split_x
from .passage import MIN_SEGMENT_FRACTION, at_window_edge, waypoint_support, window_bounds, windows
from .spline import basis_matrix, yaw_profile
from .yaw_joint import yaw_bounds, yaw_guess

__all__ = ["SUCCESS", "INFEASIBLE", "MAX_RECENTRES"]

#: Ipopt statuses taken as a solution / as a proof of infeasibility.
SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
INFEASIBLE = ("Infeasible_Problem_Detected",)


def _nlp_input(prob, sv, P, T0, tau_wp, mode, fixed_s: bool, gram, weight_factor=1.0):
    st = prob.structure
    lim, opts = prob.lim, prob.opts
    veh = prob.mission.vehicle
    n, N = st.n_ctrl, st.n_samples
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
    if st.wp_support and st.wp_support != waypoint_support(kn, d, tau_wp):
        raise ValueError(f"waypoint spans {st.wp_support} are not those of tau = {tau_wp}")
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
        weights = (1.0, 0.0, opts.smoothness_weight * weight_factor * nu)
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


#: How many times the windows of free passage times (planner.passage) may be re-centred
#: after a solution that sits on a window's edge.
MAX_RECENTRES = 3

#: The last ``min_time`` stage with free passage times (the polish) re-solves with this
#: fraction of ``PlanOptions.smoothness_weight``. Measured (durations, no rotor rows, free
#: allocation, against the same stage at the full weight): zig-zag of 4 waypoints 2.681 ->
#: 2.650 s, waypoints_3d 2.915 -> 2.895 s at no extra CPU; with the weight this small from
#: the free stage on, waypoints_3d with rotor rows failed and fell back to the fixed
#: allocation (4.170 s), hence a separate stage that falls back to the free one.
POLISH_WEIGHT_FACTOR = 0.1
#: Iteration budget of each polish solve, and the bound violation (of the NLP's normalised
#: rows) at which a polish's re-solve (after a grid refinement or a re-centring) is given up;
#: every polish solve also stops after :data:`RESTART_GIVE_UP`'s run of infeasible iterates.
#: Measured before :data:`planner.ipopt_options.PASSAGE_THETA_MAX_FACT`: on 16 zig-zag waypoints the
#: polish wandered off (violation 1.4 at iteration 7, 231 at 13) and ran into Ipopt's 250
#: iterations at 2.3 s CPU each. With it (fifth session of 2026-12-24, docs/mintime.md) the
#: cap of 10 on the first solve cut polishes that then converged 0.3-1.6 % shorter in 100-171
#: iterations (random 8 waypoints seeds 0, 2, 8, 13; 16 waypoints seeds 0, 1, 5, 6), while a
#: refined re-solve without it ran 85 iterations at ~1.6 s each (8 waypoints seed 4).
POLISH_MAX_ITER = 250
POLISH_MAX_VIOLATION = 10.0
#: A polish is given up when none of its first ``count`` iterates is nearly feasible
#: (:data:`RESTART_FEASIBLE`) with an objective ``rel`` below its start's (``(count, rel)``;
#: the free stage's plan, or the polish's best iterate, is then handed on as after any
#: failed polish). Measured on random 8- and 16-waypoint missions (docs/mintime.md, fourth
#: session of 2026-12-24): the polishes that converged to a shorter plan first passed such an
#: iterate at iterations 12-34, those that did not never did in their 150 (seeds 0 and 2:
#: 150 iterations each, the objective up to 1.3x the start's in the barrier's first steps).
#: Only the stage's first solve: its re-solves after a grid refinement or a re-centring
#: start from its own optimum (measured: cut at 60, one such re-solve lost its plan, +0.8 %).
#: 60 became 150 with :data:`planner.ipopt_options.PASSAGE_THETA_MAX_FACT`: the polishes above that
#: converged shorter had not gained 0.1 % by iteration 60.
POLISH_FIRST_GAIN = (150, 1e-3)


def _stages(free: bool, fixed_s: bool) -> list:
    """``[(name, passage times free, smoothness weight factor), ...]`` of one allocation.

    The free stage starts from the fixed allocation's optimum: from the min-snap guess the
    exact Hessian with free passage times took huge first steps and failed (waypoints_3d,
    250 iterations).
    """
    if not free:
        return [("fixed", False, 1.0)]
    out = [("fixed", False, 1.0), ("free", True, 1.0)]
    if not fixed_s:
        out.append(("polish", True, POLISH_WEIGHT_FACTOR))
    return out


#: How many times a free stage that ended without converging (Ipopt's iteration budget) is
#: started again from its best nearly feasible iterate (else its last one) when that is
#: already shorter than the previous stage's optimum (:func:`_restartable`). Measured on
#: seeded random missions (benchmarks/ensemble_ab.py, docs/mintime.md "Random missions"):
#: one restart converged on 5 of 9 failed free stages at 8 and 16 waypoints. With 2 the
#: second never ran there (a failed restart's best iterate was its own start); restarting
#: from the last iterate instead converged 2 times of 3 in an earlier variant, at 250 more
#: iterations each (up to 0.6 s each at 16 waypoints).
FREE_RESTARTS = 1
#: When a free stage and its restarts all end without converging, the free stage is solved
#: ``PlanOptions.free_starts`` more times from the fixed allocation's optimum, its load
#: control points scaled by ``1 + k FREE_START_EPS`` at the k-th (each start its own
#: restarts); the plan is the shortest candidate of all of them. The stage's outcome is
#: chaotic in its start at the rounding level (``python -m
#: benchmarks.free_stage_sensitivity``, docs/mintime.md, fourth session of 2026-12-24): on
#: random 8-waypoint missions a relative change of 1e-12 .. 1e-8 of that start moved the
#: plan by 11-65 % on the missions whose free stage failed, and left the missions whose free
#: stage converged unchanged. Measured with 1e-8 (seeds 12 and 19, the two of 20 whose free
#: stage and restart failed): 4.504 -> 3.834 s and 4.785 -> 4.472 s. (All before
#: :data:`planner.ipopt_options.PASSAGE_THETA_MAX_FACT`, which removed the failures behind that
#: chaos: the spread over those eps is now <= 0.9 %, fifth session of 2026-12-24.)
FREE_START_EPS = 1e-8
#: How many times the first stage (the given allocation, ``min_time``) that ended without
#: converging is started again from its best nearly feasible iterate when that is shorter
#: than the guess (0.1 %); without it the cascade goes on to its next strategy
#: (:func:`planner.mintime._min_time_attempts`). Measured on a random 8-waypoint mission
#: (``benchmarks.ensemble_ab``, seed 3): the exact-Hessian fixed stage passed a feasible
#: iterate at 0.752 of the guess's duration (iteration 38), then wandered off to 85 times it
#: (Restoration_Failed after 130 iterations); restarted there it converged in 46 iterations,
#: and the plan is 3.739 s against the L-BFGS strategy's 3.848 s (980 -> 388 iterations).
FIXED_RESTARTS = 1
#: The first stage of ``min_time`` (the given allocation) is given up after ``count``
#: consecutive iterates that violate some normalised row by more than ``level`` (``(level,
#: count)``); it is then restarted as above or the cascade goes on. It starts feasible (the
#: guess). Measured (``benchmarks.ensemble_ab``, docs/mintime.md, 2026-12-25): on random
#: 8-waypoint missions the converging first stages stayed above 3 for at most 3 iterates in
#: a row, but for one that wandered to 9 times the guess's duration and back (42 in a row,
#: 160 iterations); the guard cut it and its restart planned the same (10.5 -> 6.8 s CPU),
#: as on seed 3 (above 3 from iteration 56, "Restoration_Failed" at 130: 44 -> 7 s CPU);
#: with rotor rows seed 3 stayed above 7 from its second iterate on, at up to 4 s per
#: iteration (the regularised KKT systems), and took > 400 s; cut, 30 s.
FIXED_GIVE_UP = (3.0, 20)
#: Every stage remembers its iterate of least objective among those violating no
#: (normalised) row by more than this; a restart starts there (:func:`planner.nlp.solve_nlp`).
RESTART_FEASIBLE = 1e-3


#: A free stage's restart is given up when ``count`` consecutive iterates violate some
#: normalised row by more than ``level`` (``(level, count)``; the best iterate is then handed
#: on as after any failed restart). Measured on the traces of the random 8- and 16-waypoint
#: missions (docs/mintime.md, "Where the failing stages spend their time"): the restarts that
#: converged stayed above 10 for at most 48 consecutive iterations (the first free stages
#: for at most 78); the three that did not converge stayed above it from their first
#: iterations on, for 183-255 iterations and 20-84 s of CPU, and none of them passed an
#: iterate shorter than its start.
RESTART_GIVE_UP = (10.0, 80)
#: A free-stage solve before any restart of that start (its first solve, each
#: ``free_starts`` start, their re-centred and refined re-solves) is given up after
#: ``count`` consecutive iterates above a violation of ``level`` (``(level, count)``), as
#: the first stage is (:data:`FIXED_GIVE_UP`); it is then restarted from its best nearly
#: feasible iterate (:data:`FREE_RESTARTS`, under :data:`RESTART_GIVE_UP`) or handed on.
#: It starts from a feasible optimum, and under :data:`planner.ipopt_options.PASSAGE_THETA_MAX_FACT`
#: its filter admits violations up to ~10 only outside the restoration phase. Measured
#: (docs/mintime.md, third session of 2026-12-25): the two free stages of the ensembles
#: that derailed (8 random waypoints seed 10: 250 iterations, 57 s CPU; 16 waypoints with
#: rotor rows seed 0: > 400 s, both through Ipopt's watchdog, since turned off by
#: :data:`planner.ipopt_options.PASSAGE_WATCHDOG_TRIGGER`) were cut after 170 and 83 iterations and
#: their restarts converged (the same plan in 26 s; 9.0923 s in 91 s); on the 8-waypoint
#: ensembles with and without rotor rows and 16 waypoints seeds 0-10 it never fired.
FREE_GIVE_UP = (3.0, 20)


#: The polish's warm restart (``planner.grid.WARM_START["polish_restart"]``: after the cold
#: polish was given up, from the free stage's optimum and multipliers) is given up after
#: ``count`` consecutive iterates above a violation of ``level`` (``(level, count)``; the
#: free stage's plan, or the best iterate, is then handed on). Measured on the traces of
#: warm polishes of 16 random waypoints seeds 0-15 (docs/mintime.md, fourth session of
#: 2026-12-25): the 14 that converged stayed above 3 for at most 11 iterates in a row; the 2
#: that did not were above it from iterations 13-17 on until :data:`RESTART_GIVE_UP` cut
#: them at 79 (1.5 s per iteration: 194 s CPU for seed 12; cut at 20, 15 s, the same plan).
WARM_POLISH_GIVE_UP = (3.0, 20)


def _restartable(x, s: float, tau_wp, s_prev: float) -> bool:
    """Whether a failed free stage's restart point ``x`` (its best nearly feasible iterate,
    else its last; time scale ``s``, allocation ``tau_wp``) is worth a restart: finite,
    strictly ordered passage times, and a duration at least 0.1 % shorter than the
    previous stage's optimum (time scale ``s_prev``)."""
    return bool(np.all(np.isfinite(x)) and np.all(np.diff(tau_wp) > 0)
                and s > s_prev * (1.0 + 1e-3))


def _iterate(st, x) -> tuple:
    """``(P, cy, s, tau_wp)`` of an NLP vector ``x`` of structure ``st``."""
    P, cy, s = split_x(st, x)
    return P, cy, s, np.concatenate([[0.0], split_passage(st, x), [1.0]])


def _best_iterate(pr, name: str, best, s_prev: float, T0: float, res: dict, stats: dict):
    """The plan of a failed free or polish stage's best nearly feasible iterate ``best`` (from
    :func:`planner.nlp.solve_nlp`, over its restarts; :func:`_checked` projects its load
    control points onto the boundary and waypoint rows; with a joint yaw spline an iterate
    meeting every equality row to :data:`planner.nlp.PLAN_EQUALITY_TOL`)
    when it is shorter than the previous stage's optimum (time scale ``s_prev``) and passes
    the dense check, as ``(trajectory, margins, res)``; else None. Not a converged optimum,
    but a valid plan (every limit holds at the dense check, every waypoint is met) that the
    fixed allocation's is not close to: measured on a
    random 16-waypoint mission, 13.58 s for the fixed allocation against a free iterate at
    ~7.6 s (docs/mintime.md, "Random missions: restarting a free stage")."""
    if best is None or best[2] <= s_prev * (1.0 + 1e-3):
        return None
    P, cy, s, tau_wp, x = best
    traj, margins = _checked(pr, P, T0 / s, tau_wp, cy)    # projected onto the waypoints
    if traj is None or not margins_ok(margins, pr.opts.check_tol):
        return None
    stats["allocation"] = f"free ({name} stage: {res['status']}, best feasible iterate)"
    return traj, margins, dict(res, x=x, tau_wp=tau_wp)


def _label(stage) -> str:
    """``stats["allocation"]`` of a stage's plan: "free" when its passage times were free."""
    return "free" if stage[1] else "fixed"


def _solve_allocation(prob, mode, T0, P0, tau_wp, fixed_s, progress, stats, first=None,
                      keep_first=None):
    """Solve with refinement of the collocation grid until the dense check passes.

    With free passage times (:func:`free_allocation`, :mod:`planner.passage`) the NLP runs in
    stages (:func:`_stages`): first with the given allocation ``tau_wp``, then with the passage
    times free, warm-started from that optimum, then (``min_time``) a polish with the smaller
    smoothness weight :data:`POLISH_WEIGHT_FACTOR`. The windows are re-centred on the solution
    and the stage solved again while a passage time sits on a window edge (at most
    :data:`MAX_RECENTRES` times; when such a re-solve fails, the converged solve before it
    stands, ``stats["recentre_fallbacks"]``). A polish started cold that is given up is solved
    once more, warm from the free stage's optimum (``planner.grid.WARM_START
    ["polish_restart"]``, :data:`WARM_POLISH_GIVE_UP`, ``stats["polish_restarts"]``). A first
    stage that fails (or is given up after a run of infeasible iterates, :data:`FIXED_GIVE_UP`)
    after passing a feasible iterate shorter than the guess starts again there
    (:data:`FIXED_RESTARTS`), a free stage likewise from its best iterate
    (:data:`FREE_RESTARTS`; also after a run of infeasible iterates, :data:`FREE_GIVE_UP`), and
    once more from the nudged fixed optimum when that fails too (``PlanOptions.free_starts``,
    ``stats["free_starts"]``: how many starts). A stage that fails hands on the last successful
    stage's optimum (``stats["allocation"]``: "free" or "fixed", with the failed stage and its
    status after a fall-back; ``stats["allocation_stages"]``: (stage, status, iterations) of
    every solve). The grid is refined after the last stage, in the knot spans where the dense
    check fails (:data:`LOCAL_REFINEMENT`). ``res["tau_wp"]`` is the allocation of the returned
    solution. ``keep_first`` (a callable) is called with the first stage's optimum (its entry
    of ``done``) when the free stage begins; ``first`` takes such an entry to start at the
    free stage without solving the first again (``PlanOptions.free_stage_start = "both"``,
    :mod:`planner.both_starts`).
    """
    opts = prob.opts
    sps = opts.samples_per_span
    P, s, cy = P0, 1.0, None
    tau_wp = np.asarray(tau_wp, dtype=float)
    stages = _stages(prob.free_passage(), fixed_s)
    k = 0                                    # the stage being solved
    done = []                      # successful stages: (pr, solution, res, k, solver)
    gram_cache = {}
    refinement = recentres = restarts = fixed_restarts = free_starts = 0
    restart_s = 0.0
    best_it = None             # this stage's best nearly feasible iterate (free, polish)
    fresh = True               # the solve is the stage's first (not a refinement, re-centring)
    pr, warm = prob, False
    prev = None                  # (solver, result, why) to warm-start the next solve from
    recentred = None     # the converged solve before a re-centring: (pr, solution, res, sv)
    stats["allocation"] = "fixed"
    stats["allocation_stages"] = []
    if first is not None:             # the first stage's optimum given: its free stage next
        done, k, warm = [first], 1, True
        pr, (P, cy, s, tau_wp), res, _, sv = first
        prev = (sv, res, "stage")
        pr = pr.with_passage(windows(pr.knots, pr.structure.degree, tau_wp))
        stats["allocation"] = _label(stages[1])
    while True:
        name, _, factor = stages[k]
        t0 = time.perf_counter()
        dual = (prev is not None and WARM_START[prev[2]]
                and pr.structure.hessian in (LOCAL_WARM_HESSIANS
                                             if prev[2] in ("local", "polish_restart")
                                             else WARM_START_HESSIANS))
        sv, cached = get_solver(pr.structure, opts.print_level, opts.max_iter, opts.tol,
                                progress is not None, dual)
        stats["setup_time_s"] += 0.0 if cached else time.perf_counter() - t0
        gram = gram_cache.setdefault(pr.structure.smoothness_order, sv.gram)
        inp = _nlp_input(pr, sv, P0, T0, tau_wp, mode, fixed_s, gram, factor)
        if warm:
            inp.x0 = join_x(pr.structure, P, cy, s, tau_wp[1:-1])
        if dual:
            inp.lam_x0, inp.lam_g0 = warm_multipliers(prev[0], sv, prev[1])
        prev = None
        polish = name == "polish"
        res = solve_nlp(sv, inp, progress, POLISH_MAX_ITER if polish else None,
                        POLISH_MAX_VIOLATION if polish and not fresh else None,
                        RESTART_FEASIBLE,
                        WARM_POLISH_GIVE_UP if polish and fresh and dual
                        else COLD_POLISH_GIVE_UP
                        if polish and fresh and WARM_START["polish_restart"]
                        else RESTART_GIVE_UP if (name == "free" and restarts) or polish
                        else FREE_GIVE_UP if name == "free"
                        else FIXED_GIVE_UP if not done and not fixed_s else None,
                        POLISH_FIRST_GAIN if polish and fresh else None,
                        False if opts.free_stage_start == "exact" else None)
        was_fresh, fresh = fresh, False
        stats["iterations"] += res["iterations"]
        stats["solve_time_s"] += res["solve_time_s"]
        stats["refinements"] = refinement
        stats["allocation_stages"].append((name, res["status"], res["iterations"]))
        P, cy, s = split_x(pr.structure, res["x"])
        if pr.structure.passage:
            tau_wp = np.concatenate([[0.0], split_passage(pr.structure, res["x"]), [1.0]])
        res["tau_wp"] = tau_wp
        warm = True
        fell_back = res["status"] not in SUCCESS and recentred is not None
        if fell_back:
            # the re-solve after a re-centring failed: the stage's converged solve before it
            # stands (a passage time on its window's edge), not a failed stage
            pr, (P, cy, s, tau_wp), res, sv = recentred
            stats["recentre_fallbacks"] = stats.get("recentre_fallbacks", 0) + 1
        recentred = None
        if res["status"] not in SUCCESS:
            if not done:
                x_b = res.get("best_x")
                b = None if x_b is None else split_x(pr.structure, x_b)
                if (b is not None and not fixed_s and fixed_restarts < FIXED_RESTARTS
                        and _restartable(x_b, b[2], tau_wp, 1.0)):
                    # the first stage wandered off after passing a feasible plan shorter
                    # than the guess: start it again there, with a fresh barrier
                    fixed_restarts += 1
                    stats["fixed_restarts"] = fixed_restarts
                    P, cy, s = b
                    continue
                return None, _checked(pr, P, T0 / s, tau_wp, cy)[1], res
            x_r = res["x"] if res.get("best_x") is None else res["best_x"]
            P_r, cy_r, s_r, tau_r = _iterate(pr.structure, x_r)
            # the plan candidate: with the load spline alone its waypoint and boundary rows
            # are met exactly by a projection (_best_iterate), with a joint yaw spline the
            # iterate must meet every equality row already (planner.nlp.PLAN_EQUALITY_TOL)
            x_p = res.get("best_plan_x" if pr.structure.yaw else "best_x")
            cand = None if x_p is None else (*_iterate(pr.structure, x_p), x_p)
            if cand is not None and (best_it is None or cand[2] > best_it[2]):
                best_it = cand
            if (name == "free" and restarts < FREE_RESTARTS
                    and _restartable(x_r, s_r, tau_r, max(done[-1][1][2], restart_s))):
                # Ipopt ran out of iterations on the way to a shorter plan: start the same
                # stage again from its best nearly feasible iterate (else its last one),
                # with a fresh barrier and re-centred windows
                restarts += 1
                stats["free_restarts"] = stats.get("free_restarts", 0) + 1
                stats.setdefault("free_restart_starts", []).append(
                    (round(float(s_r / done[-1][1][2]), 4),
                     res.get("best_x") is not None))
                P, cy, s, tau_wp = P_r, cy_r, s_r, tau_r
                restart_s = s_r          # a further restart must start from a shorter plan
                pr = pr.with_passage(windows(pr.knots, pr.structure.degree, tau_wp))
                continue
            if name == "free" and free_starts < opts.free_starts:
                # another draw: the same stage from the fixed optimum, nudged
                # (PlanOptions.free_starts); best_it keeps the candidates of every start
                free_starts += 1
                stats["free_starts"] = free_starts + 1
                pr, (P, cy, s, tau_wp), _, _, _ = done[-1]
                P = P * (1.0 + free_starts * FREE_START_EPS)
                pr = pr.with_passage(windows(pr.knots, pr.structure.degree, tau_wp))
                restarts, restart_s = 0, 0.0
                continue
            if polish and was_fresh and not dual and WARM_START["polish_restart"]:
                # the cold polish was given up: once more from the free stage's optimum, warm
                # (its multipliers, a small barrier parameter; best_it keeps the cold one's)
                pr, (P, cy, s, tau_wp), res_free, _, sv_free = done[-1]
                prev, fresh = (sv_free, res_free, "polish_restart"), True
                stats["polish_restarts"] = stats.get("polish_restarts", 0) + 1
                continue
            out = _best_iterate(pr, name, best_it, done[-1][1][2], T0, res, stats)
            if out is not None:
                return out
            # this stage failed: go on from the last successful one's optimum (no later stage)
            failed = res["status"]
            # (with its own solver: a refinement warm-starts from res, so the two must agree)
            pr, (P, cy, s, tau_wp), res, k, sv = done.pop()
            stats["allocation"] = f"{_label(stages[k])} ({name} stage: {failed})"
            stages = stages[:k + 1]
            pr = pr.with_samples(sps)
        elif (name == "free" and free_starts and best_it is not None
              and best_it[2] > s * (1.0 + 1e-3)
              and (out := _best_iterate(pr, name, best_it, s, T0, res, stats)) is not None):
            return out       # a later start converged, but to a longer plan than an earlier's
        elif (not fell_back and pr.structure.passage and recentres < MAX_RECENTRES
              and at_window_edge(pr.knots, pr.structure.degree, pr.structure.passage,
                                 tau_wp[1:-1])):
            recentres += 1
            stats["passage_recentres"] = recentres
            recentred = (pr, (P, cy, s, tau_wp), res, sv)
            pr = pr.with_passage(windows(pr.knots, pr.structure.degree, tau_wp))
            continue
        elif k + 1 < len(stages):
            if k == 0 and keep_first is not None:
                keep_first((pr, (P, cy, s, tau_wp), res, k, sv))
            done.append((pr, (P, cy, s, tau_wp), res, k, sv))
            k += 1
            best_it, fresh = None, True
            prev = (sv, res, "stage")
            stats["allocation"] = _label(stages[k])
            if stages[k][1] and not pr.structure.passage:
                pr = pr.with_passage(windows(pr.knots, pr.structure.degree, tau_wp))
            continue
        traj, margins = _checked(pr, P, T0 / s, tau_wp, cy)
        if margins_ok(margins, opts.check_tol):
            return traj, margins, res
        if refinement == opts.max_refinements:
            return None, margins, res
        refinement += 1
        tau_add = refined_samples(pr, traj) if LOCAL_REFINEMENT else np.zeros(0)
        prev = (sv, res, "local" if tau_add.size else "refinement")
        if tau_add.size:
            pr = pr.with_extra_samples(tau_add)
        else:
            sps *= 2
            pr = pr.with_samples(sps)
