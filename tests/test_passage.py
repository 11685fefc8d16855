"""Free waypoint passage times (planner.passage, ``PlanOptions(allocation="free")``)."""

from __future__ import annotations

import numpy as np
import pytest
from hessian_check import callback_and_ad_hessians  # tests/hessian_check.py

import planner.checked as checked_mod
import planner.refine as solve_mod
from benchmarks.cases import scaling_mission
from benchmarks.ensemble_ab import random_zigzag
from planner.api import plan
from planner.constraints import resolve_limits
from planner.limits import active_rows
from planner.mission import mission_from_dict, mission_to_dict
from planner.nlp import Structure, get_solver
from planner.options import PlanOptions
from planner.passage import (
    at_window_edge,
    free_allocation,
    passage_function,
    window_bounds,
    window_data,
    window_functions,
    windows,
)
from planner.solve import _yaw_values
from planner.spline import basis_matrix, clamped_uniform_knots

#: position rows are O(1) m sums of basis values in [0, 1]: rounding of the power-basis
#: fit of degree 7 on [0, 1] (Chebyshev points) is ~1e-14; the tau-derivative carries 1/h
VALUE_TOL = 1e-11
DERIV_TOL = 1e-9
#: the waypoints are equality rows solved to Ipopt's tol (1e-6, scaled rows)
WAYPOINT_TOL = 1e-5


def _zigzag(n=4):
    return scaling_mission(n)


@pytest.fixture(scope="module")
def zigzag_plans():
    """``(mission, fixed-allocation plan, free-allocation plan)`` of the 4-waypoint zig-zag."""
    m = _zigzag(4)
    return m, plan(m, PlanOptions(allocation="fixed")), plan(m, PlanOptions())


def test_window_rows_equal_the_spline_basis():
    """On every span of a window the selected power-basis rows are the B-spline basis
    (values and tau-derivatives), at knots too (either side is C^6)."""
    d, n = 7, 38
    kn = clamped_uniform_knots(n, d)
    wins = windows(kn, d, [0.0, 0.2, 0.5, 0.7, 1.0])
    assert wins == ((0, 15), (6, 21), (15, 30))
    P = np.random.default_rng(0).normal(size=(n, 4))
    for (a, b), lo, hi in zip(wins, *window_bounds(kn, d, wins), strict=True):
        f = passage_function(tuple(kn), d, (a, b), 4)
        taus = np.concatenate([np.linspace(lo, hi, 41), kn[d + a:d + b + 2]])
        for t in taus:
            pos, vel = (np.array(v).ravel() for v in f(t, P[a:b + 1 + d]))
            np.testing.assert_allclose(pos, basis_matrix(kn, d, [t], 0)[0] @ P, rtol=0,
                                       atol=VALUE_TOL)
            np.testing.assert_allclose(vel, basis_matrix(kn, d, [t], 1)[0] @ P, rtol=0,
                                       atol=DERIV_TOL)


#: the window Functions' Jacobian and Hessian (analytic: the next orders' basis rows) against
#: casadi's AD of their rows: the same polynomials, the derivative coefficients (q C_q / h)
#: rounded once more than AD's chain (measured 2e-15 and 1.3e-14 of the largest entry)
WINDOW_DERIV_RTOL = 1e-12


def test_window_functions_equal_the_window_rows_and_their_ad_derivatives():
    """planner.passage.window_functions (one Function per window size, the spans' numbers an
    input): its rows are passage_function's bit for bit, on every span and at the knots; its
    Jacobian and Hessian of mu^T w equal casadi's AD of those rows."""
    import casadi as ca

    d, n = 7, 38
    kn = clamped_uniform_knots(n, d)
    knt = tuple(float(v) for v in kn)
    wins = windows(kn, d, [0.0, 0.2, 0.5, 0.7, 1.0])
    rng = np.random.default_rng(4)
    P = rng.normal(size=(n, 4))
    for (a, b), lo, hi in zip(wins, *window_bounds(kn, d, wins), strict=True):
        f = passage_function(knt, d, (a, b), 4)
        F, JF, HF = window_functions(b - a + 1, d, 4)
        D = ca.DM(window_data(knt, d, (a, b)))
        zs = ca.SX.sym("z", JF.size1_in(0))
        mus = ca.SX.sym("mu", 8)
        w = F(zs, D)
        ad = ca.Function("ad", [zs, mus], [ca.jacobian(w, zs), ca.hessian(ca.dot(mus, w), zs)[0]])
        for t in np.concatenate([np.linspace(lo, hi, 23), kn[d + a:d + b + 2]]):
            z = np.concatenate([[t], P[a:b + 1 + d].T.ravel()])
            mu = rng.normal(size=8)
            pos, vel = (np.array(v).ravel() for v in f(t, P[a:b + 1 + d]))
            w_v, J_v = JF(z, D)
            assert np.array_equal(np.array(w_v).ravel(), np.concatenate([pos, vel]))
            assert np.array_equal(np.array(F(z, D)).ravel(), np.concatenate([pos, vel]))
            J_ad, H_ad = (np.array(ca.densify(v)) for v in ad(z, mu))
            for got, ref in ((np.array(ca.densify(J_v)), J_ad),
                             (np.array(ca.densify(HF(z, D, mu))), H_ad)):
                assert np.abs(ref).max() > 0
                np.testing.assert_allclose(got, ref, rtol=0,
                                           atol=WINDOW_DERIV_RTOL * np.abs(ref).max())


def test_window_edge_detection():
    kn = clamped_uniform_knots(38, 7)
    wins = windows(kn, 7, [0.0, 0.2, 0.5, 0.7, 1.0])
    lo, hi = window_bounds(kn, 7, wins)
    mid = 0.5 * (lo + hi)
    assert not at_window_edge(kn, 7, wins, mid)
    assert at_window_edge(kn, 7, wins, [mid[0], hi[1], mid[2]])       # interior edge
    assert at_window_edge(kn, 7, wins, [mid[0], mid[1], lo[2]])
    assert not at_window_edge(kn, 7, wins, [lo[0], mid[1], mid[2]])    # 0 is the start


def _passage_structure(yaw: bool):
    """``(Structure, knots, windows)``: the exact-Hessian NLP of the 4-waypoint zig-zag's
    limits with 30 control points and its 3 passage times free."""
    lim = resolve_limits(_zigzag(4), PlanOptions())
    n, d = 30, 7
    kn = clamped_uniform_knots(n, d)
    wins = windows(kn, d, [0, 0.2, 0.45, 0.7, 1.0])
    st = Structure(degree=d, n_ctrl=n, n_colloc=2 * (n - d) + 1, n_interior=3,
                   rows=active_rows(lim), smoothness_order=4, hessian="exact", yaw=yaw,
                   passage=wins)
    return st, kn, wins


def _passage_point(st, kn, sv, rng):
    """A point of ``st``'s NLP: random control points, time scale 1, each passage time drawn
    inside its window (between 0.2 and 0.8 of it)."""
    x = rng.normal(size=sv.n_x) * 0.3
    x[st.i_s] = 1.0
    lo, hi = window_bounds(kn, st.degree, st.passage)
    x[st.i_s + 1:] = lo + (hi - lo) * rng.uniform(0.2, 0.8, len(st.passage))
    return x


@pytest.mark.parametrize("yaw", [False, True])
def test_exact_hessian_with_passage_times_matches_automatic_differentiation(
        yaw, vm_sample_functions):
    """SampleHessian + the passage rows' curvature (tau-tau and tau-P blocks) equal casadi's
    AD Hessian of the whole Lagrangian at an arbitrary point and multipliers."""
    st, kn, _ = _passage_structure(yaw)
    sv, _ = get_solver(st, 0, 10, 1e-6)
    rng = np.random.default_rng(1)
    x = _passage_point(st, kn, sv, rng)
    got, ref = callback_and_ad_hessians(sv, x, rng)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    tau = slice(st.i_s + 1, st.n_x)                       # the passage block on its own scale
    assert np.abs(ref[tau]).max() > 0
    np.testing.assert_allclose(got[tau], ref[tau], rtol=0, atol=1e-9 * np.abs(ref[tau]).max())


def _met_at_times(res):
    """Largest distance (m) of the plan from its waypoints at the reported passage times."""
    traj = res.trajectory
    t = np.array(res.waypoint_times)
    xd, _ = traj.flat_derivatives(t)
    pos = np.array([w.position for w in res.mission.waypoints], dtype=float)
    return float(np.abs(xd[:, :, 0] - pos).max())


def test_free_passage_times_shorten_min_time_and_meet_the_waypoints(zigzag_plans):
    """zig-zag of 4 waypoints (no rotor rows): the free allocation moves the passage times
    and gives a plan at least 3 % shorter than the sqrt-distance allocation (measured
    2.9584 -> 2.7761 s), through every waypoint at the reported times."""
    _, fixed, free = zigzag_plans
    assert fixed.stats["allocation"] == "fixed" and free.stats["allocation"] == "free"
    assert free.duration < 0.97 * fixed.duration
    assert _met_at_times(free) < WAYPOINT_TOL and _met_at_times(fixed) < WAYPOINT_TOL
    share_fixed = np.diff(fixed.waypoint_times) / fixed.duration
    share_free = np.diff(free.waypoint_times) / free.duration
    assert np.abs(share_free - share_fixed).max() > 0.01


def test_fixed_time_free_allocation_is_smoother():
    """fixed_time with the interior times free: same duration, the passage times move and
    the smoothness integral drops (built-in example: 233.4 -> 89.3)."""
    from slung.io.examples import load_example

    m = load_example("fixed_time")
    fixed = plan(m, PlanOptions(allocation="fixed"))
    free = plan(m, PlanOptions())
    assert free.duration == fixed.duration == m.objective.duration
    assert free.stats["objective"] < 0.7 * fixed.stats["objective"]
    assert _met_at_times(free) < WAYPOINT_TOL


def test_allocation_stays_fixed_where_the_mission_fixes_it():
    m = _zigzag(4)
    opts = PlanOptions()
    assert free_allocation(m, opts, False, _yaw_values(m))
    assert not free_allocation(m, opts.replace(allocation="fixed"), False, _yaw_values(m))
    d = mission_to_dict(m)
    d["waypoints"][2]["time"] = 1.5
    assert not free_allocation(mission_from_dict(d), opts, False, [0.0] * 5)
    d = mission_to_dict(m)
    d["waypoints"][2]["yaw"] = 0.5                       # the held yaw turns at waypoint 3
    d["waypoints"][3]["yaw"] = 1.0
    mt = mission_from_dict(d)
    assert not free_allocation(mt, opts, False, _yaw_values(mt))
    assert free_allocation(mt, opts, True, _yaw_values(mt))   # the joint yaw moves with it
    d = mission_to_dict(m)
    d["waypoints"] = [d["waypoints"][0], d["waypoints"][-1]]
    two = mission_from_dict(d)
    assert not free_allocation(two, opts, False, [0.0, 0.0])
    with pytest.raises(ValueError, match="allocation must be one of free, fixed"):
        PlanOptions(allocation="sqrt")


def test_narrow_windows_are_recentred(monkeypatch, zigzag_plans):
    """With windows of one knot span the optimum sits on an edge: the windows are re-centred
    and the plan still beats the fixed allocation."""
    from planner import passage

    def narrow_fn(knots, degree, tau_wp):
        return tuple((passage._span_of(knots, degree, t),) * 2 for t in np.asarray(tau_wp)[1:-1])

    monkeypatch.setattr(solve_mod, "windows", narrow_fn)
    m, fixed, _ = zigzag_plans
    res = plan(m, PlanOptions())
    assert res.stats.get("passage_recentres", 0) >= 1
    assert res.duration < 0.99 * fixed.duration
    assert _met_at_times(res) < WAYPOINT_TOL


def test_a_failed_resolve_after_a_recentring_keeps_the_converged_solve(monkeypatch,
                                                                          zigzag_plans):
    """When the re-solve after a re-centring fails, the stage's converged solve before it
    stands (stats["recentre_fallbacks"]): no restart, no other start, no fall-back to an
    earlier stage (before: the failure was taken for a failed stage; measured on 16 random
    waypoints seed 3, 7.45 s in 1015 iterations against 7.37 s in 275)."""
    from planner import passage

    def narrow_fn(knots, degree, tau_wp):
        return tuple((passage._span_of(knots, degree, t),) * 2 for t in np.asarray(tau_wp)[1:-1])

    monkeypatch.setattr(solve_mod, "windows", narrow_fn)
    seen = []

    def recentred(sv, limits):
        # the first solve whose windows moved from the previous solve's, same samples
        st = sv.structure
        prev = seen[-1] if seen else None
        seen.append(st)
        return (prev is not None and prev.passage and st.passage != prev.passage
                and st.n_colloc == prev.n_colloc and st.extra_tau == prev.extra_tau
                and sum(1 for a, b in zip(seen, seen[1:], strict=False)
                        if a.passage and b.passage != a.passage) == 1)

    _fail_solves(monkeypatch, recentred)
    m, fixed, _ = zigzag_plans
    res = plan(m, PlanOptions())
    assert res.stats["recentre_fallbacks"] == 1
    assert "free_restarts" not in res.stats and "free_starts" not in res.stats
    assert res.stats["allocation"] == "free"
    assert res.duration < 0.99 * fixed.duration
    assert _met_at_times(res) < WAYPOINT_TOL


def _fail_solves(monkeypatch, when, edit=None):
    """Make ``planner.refine.solve_nlp`` report ``Maximum_Iterations_Exceeded`` for the solves
    where ``when(solver, limits)`` holds (after solving them for real); ``edit(res)`` changes
    such a result further."""
    real = solve_mod.solve_nlp

    def failing(sv, inp, progress=None, *limits):
        res = real(sv, inp, progress, *limits)
        if when(sv, limits):
            res["status"] = "Maximum_Iterations_Exceeded"
            if edit is not None:
                edit(res)
        return res

    monkeypatch.setattr(solve_mod, "solve_nlp", failing)


def _budget_first(monkeypatch, free: bool, *limits):
    """Run the first free solve (``free``; else the first solve of all) of a plan with the
    ``solve_nlp`` limits ``limits`` (budget, violation cap, keep_best) instead of its own;
    returns the list of calls (clear it between plans)."""
    real = solve_mod.solve_nlp
    calls = []

    def budgeted(sv, inp, progress=None, *own):
        calls.append(bool(sv.structure.passage))
        first = (calls[-1] and sum(calls) == 1) if free else len(calls) == 1
        return real(sv, inp, progress, *(limits if first else own))

    monkeypatch.setattr(solve_mod, "solve_nlp", budgeted)
    return calls


def _free_stage(sv, limits):
    return bool(sv.structure.passage)


def _no_best_iterate(res):
    res["best_x"] = res["best_plan_x"] = None


def test_failed_free_stage_falls_back_to_the_fixed_allocation(monkeypatch, zigzag_plans):
    _fail_solves(monkeypatch, _free_stage, _no_best_iterate)
    m, fixed, _ = zigzag_plans
    res = plan(m, PlanOptions())
    assert res.stats["allocation"].startswith("fixed (free stage: Maximum_Iter")
    assert res.duration == pytest.approx(fixed.duration, rel=1e-6)


def test_refinement_after_a_failed_free_stage_warm_starts_from_the_fixed_solver(monkeypatch,
                                                                               zigzag_plans):
    """After a failed free stage hands back the fixed allocation's optimum, a grid refinement
    warm-starts from that optimum's multipliers: they must be read with the fixed stage's
    solver (the free one has the ordering rows too). Found on a random 8-waypoint mission
    (benchmarks/ensemble_ab.py, seed 19): ``ValueError: cannot reshape array of size 1118
    into shape (225,5)`` out of ``warm_multipliers``."""
    _fail_solves(monkeypatch, _free_stage, _no_best_iterate)
    monkeypatch.setattr(solve_mod, "FREE_RESTARTS", 0)
    monkeypatch.setattr(solve_mod, "WARM_START_HESSIANS", ("lbfgs", "exact"))
    m, fixed, _ = zigzag_plans
    res = plan(m, PlanOptions(samples_per_span=2))        # too coarse: the check refines
    assert res.stats["refinements"] >= 1
    assert res.stats["allocation"].startswith("fixed (free stage: Maximum_Iter")
    # from 2 samples per span and a warm start: another local optimum of the fixed allocation
    # (measured 2.9917 s against 2.9584 s)
    assert res.duration == pytest.approx(fixed.duration, rel=0.03)


def test_failed_free_stage_hands_on_its_best_feasible_iterate(monkeypatch, zigzag_plans):
    """A free stage that never converges (here: every free solve reported out of iterations,
    no restart) but passed a nearly feasible iterate shorter than the fixed allocation's
    optimum returns that iterate's plan when the dense check passes, not the fixed plan."""

    def useless_last_iterate(res):
        res["x"] = np.full_like(res["x"], np.nan)

    _fail_solves(monkeypatch, _free_stage, useless_last_iterate)
    monkeypatch.setattr(solve_mod, "FREE_RESTARTS", 0)
    m, fixed, free = zigzag_plans
    res = plan(m, PlanOptions())
    assert res.stats["allocation"] == ("free (free stage: Maximum_Iterations_Exceeded, best "
                                       "feasible iterate)")
    assert res.success and res.status == "Maximum_Iterations_Exceeded"
    assert res.duration < 0.99 * fixed.duration
    # the free stage's best iterate is (up to Ipopt's tolerance) its optimum here: the free
    # plan before the polish, 2.6812 s (measured), against the polished 2.6503 s
    assert free.duration <= res.duration < 1.02 * free.duration
    assert _met_at_times(res) < WAYPOINT_TOL
    assert min(res.stats["dense_check_margins"].values()) >= -PlanOptions().check_tol


def test_failed_polish_hands_on_its_best_feasible_iterate(monkeypatch, zigzag_plans):
    """The same for the polish (reported out of iterations at its optimum): its best nearly
    feasible iterate is shorter than the free stage's optimum, so it is the plan."""
    _fail_solves(monkeypatch, lambda sv, limits: bool(limits)
                 and limits[0] == solve_mod.POLISH_MAX_ITER)
    m, _, polished = zigzag_plans
    res = plan(m, PlanOptions())
    assert res.stats["allocation"] == ("free (polish stage: Maximum_Iterations_Exceeded, "
                                       "best feasible iterate)")
    # the free stage alone: 2.6812 s (measured); the polish's optimum 2.6503 s
    assert res.duration == pytest.approx(polished.duration, rel=1e-3)
    assert _met_at_times(res) < WAYPOINT_TOL


def test_free_stage_out_of_iterations_restarts_from_where_it_stopped(monkeypatch, zigzag_plans):
    """A free stage stopped by its iteration budget while already shorter than the fixed
    allocation is solved again from where it stopped (``planner.refine.FREE_RESTARTS``)
    instead of handing back the fixed allocation's plan: on random 8-waypoint missions that
    was 6.106 -> 3.986 s (docs/mintime.md, "Random missions: restarting a free stage")."""
    calls = _budget_first(monkeypatch, True, 6)       # the first free solve: 6 iterations
    m, fixed, free = zigzag_plans
    res = plan(m, PlanOptions())
    stages = res.stats["allocation_stages"]
    assert stages[1] == ("free", "Maximum_Iterations_Exceeded", 6)
    assert stages[2][:2] == ("free", "Solve_Succeeded")
    assert res.stats["free_restarts"] == 1
    assert res.stats["allocation"] == "free"
    # another start, so possibly another local optimum (measured 2.6581 s against 2.6503 s
    # without the budget), far from the fixed allocation's 2.9584 s
    assert res.duration < 0.99 * fixed.duration
    assert res.duration == pytest.approx(free.duration, rel=0.01)
    assert _met_at_times(res) < WAYPOINT_TOL
    # without the restart (and the second start) the same budget hands back the fixed
    # allocation's plan
    monkeypatch.setattr(solve_mod, "FREE_RESTARTS", 0)
    calls.clear()
    res0 = plan(m, PlanOptions(free_starts=0))
    assert res0.stats["allocation"].startswith("fixed (free stage: Maximum_Iter")
    assert res0.duration == pytest.approx(fixed.duration, rel=1e-6)


def test_free_stage_rejects_steps_that_trade_feasibility_for_time():
    """The free-passage solves run with Ipopt's ``theta_max_fact =
    planner.ipopt_options.PASSAGE_THETA_MAX_FACT``: on the random 8-waypoint mission seed 12
    (``benchmarks.ensemble_ab.random_zigzag``) Ipopt's default 1e4 let the free stage accept
    one step from a violation of 4e-3 to 169 (iteration 5), after which it ran out of
    iterations and so did its restart (4.5035 s plan, 3.8343 s with the second start, 75-89
    s CPU); with it the free stage converges on its first solve, to 3.7849 s in ~240
    iterations (tried: with 1e4 this test fails)."""
    r = plan(random_zigzag(8, 12), PlanOptions(free_starts=0))
    assert r.stats["allocation_stages"][1][:2] == ("free", "Solve_Succeeded")
    assert r.duration < 3.80


def test_restart_that_stays_infeasible_is_given_up(monkeypatch, zigzag_plans):
    """A free stage's restart whose iterates keep violating a row is stopped by
    ``planner.refine.RESTART_GIVE_UP`` (here made strict: any violation above 1e-12, three
    iterates in a row; on random missions the restarts that did not converge ran 183-255
    such iterations, 20-84 s CPU), and the stage's best nearly feasible iterate is the plan.
    That iterate misses a waypoint by 0.93 mm (measured): its control points are projected
    onto the waypoint and boundary rows (``planner.solve._Problem.project``), so the plan
    passes every waypoint exactly; without the projection the equality check
    (``planner.checked._checked``) rejects the iterate, and without both the plan misses."""
    from planner.solve import _Problem

    calls = _budget_first(monkeypatch, True, 6)
    monkeypatch.setattr(solve_mod, "RESTART_GIVE_UP", (1e-12, 3))
    m, fixed, _ = zigzag_plans
    res = plan(m, PlanOptions(free_starts=0))       # no second start from the fixed optimum
    stages = res.stats["allocation_stages"]
    assert stages[1] == ("free", "Maximum_Iterations_Exceeded", 6)
    assert stages[2][:2] == ("free", "Maximum_Iterations_Exceeded") and stages[2][2] <= 3
    assert res.stats["free_restarts"] == 1
    assert res.stats["allocation"] == ("free (free stage: Maximum_Iterations_Exceeded, best "
                                       "feasible iterate)")
    assert res.duration < 0.99 * fixed.duration
    assert _met_at_times(res) < WAYPOINT_TOL
    assert min(res.stats["dense_check_margins"].values()) >= -PlanOptions().check_tol
    monkeypatch.setattr(_Problem, "project", lambda self, P, tau_wp, T, rows=None: P)
    calls.clear()
    kept = plan(m, PlanOptions(free_starts=0))
    assert "best feasible iterate" not in kept.stats["allocation"]
    assert _met_at_times(kept) < WAYPOINT_TOL
    monkeypatch.setattr(checked_mod, "PLAN_EQUALITY_TOL", np.inf)
    calls.clear()
    raw = plan(m, PlanOptions(free_starts=0))
    assert raw.duration == pytest.approx(res.duration, rel=1e-9)
    assert _met_at_times(raw) > 10 * WAYPOINT_TOL          # 0.93 mm measured


def test_acceptable_level_solutions_are_put_through_their_waypoints(monkeypatch,
                                                                    zigzag_plans):
    """A solve that ends "Solved_To_Acceptable_Level" meets the waypoint and boundary rows
    only to Ipopt's ``acceptable_constr_viol_tol`` (1e-2). Here every solve's solution is
    shifted by 0.2 mm (a translation: no limit row changes) and reported so: the plan still
    passes every waypoint (``planner.checked._checked`` projects it back onto its rows), and
    with that check off it would miss them by the shift."""
    from planner.nlp import join_x, split_passage, split_x

    real = solve_mod.solve_nlp
    shift = 2e-4

    def acceptable(sv, inp, *a, **k):
        res = real(sv, inp, *a, **k)
        if res["status"] == "Solve_Succeeded":
            st = sv.structure
            P, cy, s = split_x(st, res["x"])
            res = dict(res, status="Solved_To_Acceptable_Level",
                       x=join_x(st, P + shift, cy, s, split_passage(st, res["x"])))
        return res

    monkeypatch.setattr(solve_mod, "solve_nlp", acceptable)
    m, _, free = zigzag_plans
    res = plan(m, PlanOptions())
    assert res.status == "Solved_To_Acceptable_Level"
    assert res.duration == pytest.approx(free.duration, rel=1e-3)
    assert _met_at_times(res) < WAYPOINT_TOL
    assert res.stats["waypoint_miss_m"] < WAYPOINT_TOL
    assert min(res.stats["dense_check_margins"].values()) >= -PlanOptions().check_tol
    monkeypatch.setattr(checked_mod, "PLAN_EQUALITY_TOL", np.inf)
    raw = plan(m, PlanOptions())
    assert _met_at_times(raw) == pytest.approx(shift, rel=0.05)
    assert raw.stats["waypoint_miss_m"] == pytest.approx(shift, rel=0.05)


def test_failed_free_stage_and_restart_start_again_from_the_fixed_optimum(monkeypatch,
                                                                          zigzag_plans):
    """A free stage and its restart that both end without converging (here budgeted to 6
    and 3 iterations) are followed by one more free stage from the fixed allocation's
    optimum, its load control points scaled by ``1 + FREE_START_EPS``
    (``PlanOptions.free_starts``): it converges and is the plan. On random 8-waypoint
    missions (free stage and restart failed) that was 4.504 -> 3.834 s and 4.785 -> 4.472 s.
    """
    from planner.nlp import split_x

    real = solve_mod.solve_nlp
    starts = []

    def budgeted(sv, inp, progress=None, *own):
        if not sv.structure.passage:
            return real(sv, inp, progress, *own)
        starts.append(split_x(sv.structure, inp.x0)[0])
        budget = {1: 6, 2: 3}.get(len(starts))
        return real(sv, inp, progress, *((budget,) if budget else own))

    monkeypatch.setattr(solve_mod, "solve_nlp", budgeted)
    m, fixed, free = zigzag_plans
    res = plan(m, PlanOptions())
    stages = res.stats["allocation_stages"]
    assert [st[:2] for st in stages[1:4]] == [("free", "Maximum_Iterations_Exceeded")] * 2 + [
        ("free", "Solve_Succeeded")]
    assert res.stats["free_starts"] == 2 and res.stats["free_restarts"] == 1
    np.testing.assert_allclose(starts[2], starts[0] * (1 + solve_mod.FREE_START_EPS),
                               rtol=1e-15, atol=0)
    assert res.stats["allocation"] == "free"
    assert res.duration == pytest.approx(free.duration, rel=0.01)
    assert res.duration < 0.99 * fixed.duration
    assert _met_at_times(res) < WAYPOINT_TOL
    starts.clear()
    one = plan(m, PlanOptions(free_starts=0))          # the option turns it off
    assert len(starts) == 2 and "free_starts" not in one.stats


def test_first_stage_out_of_iterations_restarts_from_its_best_iterate(monkeypatch,
                                                                     zigzag_plans):
    """The first stage (the given allocation) stopped after 5 iterations, already past a
    feasible plan shorter than the guess, is solved again from that iterate
    (``planner.refine.FIXED_RESTARTS``) instead of failing the cascade's first strategy: on a
    random 8-waypoint mission that stage wandered off to 85 times the guess's duration and
    the L-BFGS strategy planned 3.848 s; restarted, the exact one plans 3.739 s."""
    _budget_first(monkeypatch, False, 5, None, solve_mod.RESTART_FEASIBLE)
    m, _, free = zigzag_plans
    res = plan(m, PlanOptions())
    stages = res.stats["allocation_stages"]
    assert stages[0] == ("fixed", "Maximum_Iterations_Exceeded", 5)
    assert stages[1][:2] == ("fixed", "Solve_Succeeded")
    assert res.stats["fixed_restarts"] == 1
    assert res.stats["attempts"] == ["exact/ctrl6: Solve_Succeeded"]
    # another path to another local optimum: 2.6577 s measured, against 2.6503 s unbudgeted
    assert res.duration == pytest.approx(free.duration, rel=0.01)
    assert _met_at_times(res) < WAYPOINT_TOL


def test_first_stage_that_stays_infeasible_is_given_up_and_restarted(monkeypatch):
    """Random 8-waypoint mission seed 3 (``benchmarks.ensemble_ab.random_zigzag``). Its first
    stage (the given allocation, exact Hessian) converges directly (44 iterations, 3.7393 s,
    ~3 s CPU in all) since it keeps its trial points near feasible
    (``planner.ipopt_options.FIXED_THETA_MAX_FACT``). With Ipopt's default filter (1e4) it
    passes a feasible plan at 0.75 of the guess's duration, then wanders off (violation 27 at
    iteration 57, 85 times the guess's duration; it ended "Restoration_Failed" after 130
    iterations and 38 s of CPU): ``planner.refine.FIXED_GIVE_UP`` stops it after 20 iterates
    in a row above a violation of 3, and its restart from that plan (``FIXED_RESTARTS``)
    converges to the same plan (6-8 s CPU in all). Tried: without the guard the second part
    fails (130), with the default filter the first."""
    import planner.nlp as nlp
    r = plan(random_zigzag(8, 3), PlanOptions())
    stages = r.stats["allocation_stages"]
    assert stages[0][:2] == ("fixed", "Solve_Succeeded") and stages[0][2] < 60
    assert "fixed_restarts" not in r.stats and r.duration < 3.745
    monkeypatch.setattr(nlp, "FIXED_THETA_MAX_FACT", 1e4)         # Ipopt's default
    monkeypatch.setattr(nlp, "_SOLVERS", type(nlp._SOLVERS)(nlp._SOLVERS.size))
    r = plan(random_zigzag(8, 3), PlanOptions())
    stages = r.stats["allocation_stages"]
    assert stages[0][:2] == ("fixed", "Maximum_Iterations_Exceeded") and stages[0][2] < 100
    assert stages[1][:2] == ("fixed", "Solve_Succeeded")
    assert r.stats["fixed_restarts"] == 1
    assert r.stats["attempts"] == ["exact/ctrl6: Solve_Succeeded"]
    assert r.duration < 3.745


def test_free_stage_that_stays_infeasible_is_given_up(monkeypatch, zigzag_plans):
    """The free stage's first solve is stopped by ``planner.refine.FREE_GIVE_UP`` (here made
    strict: any violation above 1e-12, three iterates in a row; measured on a 16-waypoint
    rotor mission: 83 iterations cut a solve that ran > 400 s) and the plan still comes out
    valid: here the fixed allocation's, through every waypoint and within the dense check.
    Tried: without the guard the free stage's first solve converges (the first row fails)."""
    m, fixed, free = zigzag_plans
    monkeypatch.setattr(solve_mod, "FREE_GIVE_UP", (1e-12, 3))
    res = plan(m, PlanOptions(free_starts=0))
    stages = res.stats["allocation_stages"]
    assert stages[1][:2] == ("free", "Maximum_Iterations_Exceeded") and stages[1][2] <= 3
    # not 0.1 % shorter than the fixed optimum after 2 iterations: no restart, handed on
    assert res.stats["allocation"] == "fixed (free stage: Maximum_Iterations_Exceeded)"
    assert res.duration == pytest.approx(fixed.duration, rel=1e-9)
    assert _met_at_times(res) < WAYPOINT_TOL
    assert min(res.stats["dense_check_margins"].values()) >= -PlanOptions().check_tol


def test_free_stage_runs_without_ipopts_watchdog():
    """The free-passage solves run with Ipopt's watchdog off
    (``planner.ipopt_options.PASSAGE_WATCHDOG_TRIGGER``): on the random 8-waypoint mission seed
    10 the watchdog's full step sent the free stage's first solve off its path, to Ipopt's 250
    iterations (57 s CPU; its restart then planned 3.5014 s); without it that solve converges
    in ~136 iterations. Tried: with the watchdog on the first row fails. (Its plan: 3.5014 s
    while the cold polish was given up; 3.4755 s since a given-up polish is solved again
    warm, fourth session of 2026-12-25.)"""
    r = plan(random_zigzag(8, 10), PlanOptions(free_starts=0))
    assert r.stats["allocation_stages"][1][:2] == ("free", "Solve_Succeeded")
    assert r.duration == pytest.approx(3.4755, abs=2e-4)


def test_polish_first_solve_is_not_stopped_by_the_violation_cap(monkeypatch, zigzag_plans):
    """``POLISH_MAX_VIOLATION`` guards only a polish's re-solves: its first solve may pass
    through violations above it (here made tiny) and still converge to the polished plan
    (measured: the cap of 10 cut polishes that converged 0.3-1.6 % shorter)."""
    m, _, polished = zigzag_plans
    monkeypatch.setattr(solve_mod, "POLISH_MAX_VIOLATION", 1e-12)
    res = plan(m, PlanOptions())
    assert res.stats["allocation_stages"][-1][:2] == ("polish", "Solve_Succeeded")
    assert res.duration == pytest.approx(polished.duration, rel=1e-9)


@pytest.mark.parametrize("limits,value", [(("POLISH_MAX_ITER",), 2),
                                          (("COLD_POLISH_GIVE_UP", "WARM_POLISH_GIVE_UP"),
                                           (1e-12, 2)),
                                          (("POLISH_FIRST_GAIN",), (2, 0.5))])
def test_polish_budget_stops_it_and_hands_on_the_free_stage(monkeypatch, zigzag_plans, limits,
                                                            value):
    """The polish stops at its iteration budget, after a run of infeasible iterates or when
    it has not gained by its deadline (here all made tiny; the run's guard of its warm
    restart too), is solved once more warm, stops again, and the free stage's plan is
    returned: longer than the polished one (2.6503 s against 2.6812 s, measured), through
    every waypoint."""
    m, _, polished = zigzag_plans
    assert [s[0] for s in polished.stats["allocation_stages"]] == ["fixed", "free", "polish"]
    for limit in limits:
        monkeypatch.setattr(solve_mod, limit, value)
    res = plan(m, PlanOptions())
    stages = res.stats["allocation_stages"]
    assert [s[0] for s in stages] == ["fixed", "free", "polish", "polish"]
    assert all(st == "Maximum_Iterations_Exceeded" and it <= 3 for _, st, it in stages[2:])
    assert res.stats["polish_restarts"] == 1
    assert res.stats["allocation"] == "free (polish stage: Maximum_Iterations_Exceeded)"
    assert res.duration > polished.duration * 1.005
    assert _met_at_times(res) < WAYPOINT_TOL


@pytest.mark.parametrize("yaw", [False, True])
def test_sx_linear_rows_equal_the_mx_formulation(yaw):
    """planner.nlp_rows.linear_part with free passage times (the window Functions scattered
    into the rows, their Jacobian and the Hessian by the chain rule) against the same rows
    built in MX and differentiated by casadi's MX AD (the formulation before the SX one):
    values, Jacobian and the Hessian of lam^T g at an arbitrary point. Tolerance: both are
    the same polynomials in a different summation order."""
    import casadi as ca

    from planner.nlp import _layout
    from planner.nlp_rows import linear_part, linear_rows

    st, kn, wins = _passage_structure(yaw)
    d = st.degree
    B0 = np.vstack([basis_matrix(kn, d, [0.0], k) for k in range(7)])
    B1 = np.vstack([basis_matrix(kn, d, [1.0], k) for k in range(7)])
    lay = _layout([("veh", 3), ("T0", 1), ("lp", 2)])
    n_p = 6
    x, p = ca.MX.sym("x", st.n_x), ca.MX.sym("p", n_p)
    g_sx, jac_sx, hess_sx, sizes = linear_part(st, x, p, lay, B0, B1)
    g_mx, sizes_mx = linear_rows(st, x, p, lay, B0, B1)
    assert sizes == sizes_mx and {"wp_pos", "wp_vel", "wp_order"} <= {s for s, _ in sizes}
    lam = ca.MX.sym("lam", g_mx.numel())
    f = ca.Function("f", [x, p, lam], [g_sx, jac_sx, hess_sx(lam), g_mx,
                                       ca.jacobian(g_mx, x), ca.hessian(ca.dot(lam, g_mx), x)[0]])
    rng = np.random.default_rng(3)
    xv = rng.normal(size=st.n_x) * 0.3
    xv[st.i_s] = 1.3
    lo, hi = window_bounds(kn, d, wins)
    xv[st.i_s + 1:] = lo + (hi - lo) * rng.uniform(0.2, 0.8, 3)
    pv = np.array([0.5, 0.087, 1.0, 2.1, 0.0, 0.0])
    out = [np.array(ca.densify(v)) for v in f(xv, pv, rng.normal(size=g_mx.numel()))]
    for a, b in zip(out[:3], out[3:], strict=True):
        assert np.abs(b).max() > 0
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
    # the passage times' rows carry their curvature (tau-tau, tau-P and tau-s blocks)
    tau = slice(st.i_s + 1, st.n_x)
    assert np.abs(out[5][tau]).max() > 0
    np.testing.assert_allclose(out[2][tau], out[5][tau], rtol=0,
                               atol=1e-9 * np.abs(out[5][tau]).max())
