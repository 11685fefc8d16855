"""``min_time`` strategies: free segment durations first (planner.segsolve), then the
global-time-scale NLP cascade; and ``min_time`` with fixed interior waypoint times."""

from __future__ import annotations

import math

from .both_starts import SUMMED, ExactStart
from .options import PlanOptions

__all__ = ["_min_time_cascade", "_min_time_with_times", "_min_time_attempts"]


def _solve_mod():
    from . import solve

    return solve


def _min_time_with_times(prob, gram, T_lo, times, progress, stats):
    """``min_time`` with fixed interior waypoint times: bisection on the total duration.

    The allocation depends on ``T`` (anchors ``t_i / T``), so each candidate is a fixed-time
    feasibility solve (minimum smoothness); the shortest feasible one on a 2 % bracket is kept.
    """
    t_last = max(t for t in times if t is not None)
    T_guess, _, _ = _solve_mod()._guess_duration(prob, gram, T_lo)
    lo = max(T_lo, t_last * 1.001)
    hi = max(T_guess, lo * 1.5)
    best = None
    for _ in range(40):
        tau_wp = _solve_mod()._allocation(prob.pos, times, hi)
        P = prob.min_snap(tau_wp, hi, gram)
        out = _solve_mod()._solve_allocation(prob, "fixed_time", hi, P, tau_wp, True, progress,
                                             stats)
        if out[0] is not None:
            best = (*out, tau_wp)
            break
        lo, hi = hi, hi * 1.5
    if best is None:
        return (*out, tau_wp)
    while hi / lo > 1.02:
        mid = math.sqrt(lo * hi)
        tau_wp = _solve_mod()._allocation(prob.pos, times, mid)
        P = prob.min_snap(tau_wp, mid, gram)
        out = _solve_mod()._solve_allocation(prob, "fixed_time", mid, P, tau_wp, True, progress,
                                             stats)
        if out[0] is not None:
            best, hi = (*out, tau_wp), mid
        else:
            lo = mid
    return best


def _min_time_attempts(mission, opts: PlanOptions):
    """The ``min_time`` strategies tried in order, as ``(hessian, options)``.

    Measured on random 1-2 m waypoint missions (reference vehicle, thrust_max 12 N):
    with 3 or more waypoints the L-BFGS NLP needs 250-500+ iterations (it fails at 8) while
    the exact Hessian (:class:`planner.sample_hessian.SampleHessian`) converges in 40-150; on
    rest-to-rest moves it is the other way round (L-BFGS 20 iterations, the exact Hessian
    stalls in inertia corrections). The remaining strategies are fall-backs.
    """
    coarse = opts.replace(ctrl_per_segment=min(opts.ctrl_per_segment, 3))
    # the first strategy gets a budget (all measured exact-Hessian solves took <= 104
    # iterations) so that a failure leaves time for the fall-backs
    first = opts.replace(max_iter=min(opts.max_iter, 250))
    if len(mission.waypoints) > 2:
        return [("exact", first), ("lbfgs", opts), ("lbfgs", coarse)]
    return [("lbfgs", first), ("exact", opts)]


def _min_time_cascade(prob0, mission, opts, lim, T_lo, progress, stats):
    """Free-duration ``min_time``: the first strategy whose plan passes the dense check."""
    out = None
    tried = []
    if opts.free_durations:
        out = _free_durations(mission, opts, lim, T_lo, progress, stats, tried)
        if out[0] is not None:
            return out
    for hessian, o in _min_time_attempts(mission, opts):
        prob = _solve_mod()._Problem(mission, o, lim, o.samples_per_span, hessian)
        T, P, tau_wp = _solve_mod()._guess_duration(prob, prob.gram(), T_lo)
        T *= o.duration_guess_factor
        before = dict(stats)
        exact = (ExactStart(mission, o, lim, hessian, (T, P, tau_wp), before)
                 if o.free_stage_start == "both" and prob.structure.hessian == "exact"
                 else None)                          # (an L-BFGS free stage: one start only)
        try:
            # the fixed allocation's waypoint rows on their knot spans (sparse: a dense row
            # per waypoint made the first stage's KKT factorisation superlinear in them)
            traj, margins, res = _solve_mod()._solve_allocation(
                prob.with_waypoints_at(tau_wp), "min_time", T, P, tau_wp, False, progress,
                stats, keep_first=exact)
            if traj is not None and exact is not None and exact.entry is not None:
                traj, margins, res = _both_starts(exact, (traj, margins, res), stats, before)
        finally:
            if exact is not None:
                exact.close()
        tried.append(f"{hessian}/ctrl{o.ctrl_per_segment}: {res['status']}")
        out = (traj, margins, res, res.get("tau_wp", tau_wp))
        if traj is not None:
            break
    stats["strategy"] = tried[-1].split(":")[0]
    stats["attempts"] = tried
    return out


#: :func:`_both_starts` keeps the exact start's plan only when it is shorter by more than
#: this (relative): the two often end in the same optimum, differing at Ipopt's tolerance
#: (1e-9 .. 1e-8 relative on random 4-6 waypoint missions; measured, docs/mintime.md).
BOTH_STARTS_TIE = 1e-6


def _both_starts(exact, first, stats, before):
    """``free_stage_start = "both"``: the exact-Hessian start's plan
    (:class:`planner.both_starts.ExactStart`: the free stage and polish solved once more on the
    exact Hessian from the convexified solve's first-stage optimum, beside it in a child
    process when it can) against ``first``, the convexified start's ``(trajectory, margins,
    res)``. The shorter plan is kept, a tie (:data:`BOTH_STARTS_TIE`) to the first. ``stats``
    sums both solves' counters (:data:`planner.both_starts.SUMMED`) and keeps the other keys of
    the plan kept (``before``: ``stats`` before the first; ``allocation_stages`` of the second
    omit the first stage); ``stats["free_stage_candidates"]``: ``{start: (duration s,
    iterations)}``, the convexified start's iterations with the first stage's, the exact
    start's without; ``stats["free_stage_parallel"]``: whether the exact start ran in its own
    process."""
    second, st2 = exact.result()
    its1 = stats["iterations"] - before["iterations"]
    cands = {"convex": (first[0].duration, its1)}
    keep = "convex"
    if second[0] is not None:
        cands["exact"] = (second[0].duration, st2["iterations"])
        if second[0].duration < first[0].duration * (1.0 - BOTH_STARTS_TIE):
            keep = "exact"
    sums = {k: stats[k] + st2[k] for k in SUMMED}
    if keep == "exact":
        stats.clear()
        stats.update(st2)
    stats.update(sums, free_stage_candidates=cands, free_stage_start=keep,
                 free_stage_parallel=exact.parallel)
    if exact.error is not None:
        stats["free_stage_parallel_error"] = exact.error
    return first if keep == "convex" else second


def _free_durations(mission, opts, lim, T_lo, progress, stats, tried):
    """The per-segment NLP (planner.segsolve) from the cascade's initial guess."""
    from .segsolve import plan_min_time_segments

    prob = _solve_mod()._Problem(mission, opts, lim, opts.samples_per_span, "exact")
    T, P, tau_wp = _solve_mod()._guess_duration(prob, prob.gram(), T_lo)
    out = plan_min_time_segments(prob, P, T * opts.duration_guess_factor, tau_wp, progress,
                                 stats)
    tried.append(f"segments/ctrl{opts.ctrl_per_segment}: {out[2]['status']}")
    stats["strategy"] = tried[-1].split(":")[0]
    stats["attempts"] = tried
    return out
