"""A failed dense check refines the sample grid only in the knot spans where it fails
(planner.grid.refined_samples, planner.nlp.Structure.extra_tau)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planner import grid, refine
from planner.api import PlanOptions, plan
from planner.constraints import dense_check, resolve_limits, violation_times
from planner.nlp import get_solver
from planner.solve import _Problem
from slung.io.examples import load_example


@pytest.fixture(scope="module")
def rest_to_rest():
    m = load_example("rest_to_rest")
    return m, plan(m, PlanOptions())


def test_violation_times_are_the_dense_grid_below_the_level(rest_to_rest):
    m, r = rest_to_rest
    opts = PlanOptions().resolved(m)
    prob = _Problem(m, opts, resolve_limits(m, opts), None)
    dt = opts.dense_dt
    worst = dense_check(prob.fmap, r.trajectory, prob.lim, dt)
    name, (m_w, t_w) = min(worst.items(), key=lambda kv: kv[1][0])
    n_grid = int(np.ceil(r.duration / dt)) + 1
    assert violation_times(prob.fmap, r.trajectory, prob.lim, dt, np.inf).size == n_grid
    assert violation_times(prob.fmap, r.trajectory, prob.lim, dt, m_w).size == 0   # strict
    near = violation_times(prob.fmap, r.trajectory, prob.lim, dt, m_w + 1e-12)
    assert t_w in near and near.size < 5
    # chunking (bounded memory) changes nothing
    small = violation_times(prob.fmap, r.trajectory, prob.lim, dt, m_w + 1e-3, chunk=97)
    np.testing.assert_array_equal(
        small, violation_times(prob.fmap, r.trajectory, prob.lim, dt, m_w + 1e-3))


def test_local_refinement_adds_rows_only_where_the_check_fails(monkeypatch):
    """rest_to_rest at 4 samples per span fails the dense check: the re-solves add samples
    in the failing spans and their neighbours only (measured: 52, then 100 samples added to
    the 61, against 61 -> 121 -> 241 samples when the whole grid doubles), every added sample
    inside such a span, and the plan passes the check within 0.2 % of the globally refined
    one's duration (measured 1.8703 vs 1.8689 s). Tried: with ``LOCAL_REFINEMENT`` off the
    ``extra_tau`` assertion fails."""
    m = load_example("rest_to_rest")
    structures, failing = [], []
    real_solve, real_refined = refine.solve_nlp, refine.refined_samples

    def spy(sv, inp, *a, **k):
        structures.append(sv.structure)
        return real_solve(sv, inp, *a, **k)

    def spy_refined(pr, traj):
        t = violation_times(pr.fmap, traj, pr.lim, pr.opts.dense_dt)
        n_sp = pr.structure.n_ctrl - pr.structure.degree
        failing.append(set(np.floor(t / traj.duration * n_sp).astype(int).tolist()))
        return real_refined(pr, traj)

    monkeypatch.setattr(refine, "solve_nlp", spy)
    monkeypatch.setattr(refine, "refined_samples", spy_refined)
    r = plan(m, PlanOptions(samples_per_span=4))
    assert r.stats["refinements"] >= 1 and len(structures) == r.stats["refinements"] + 1
    first, last = structures[0], structures[-1]
    assert not first.extra_tau and last.extra_tau and last.n_colloc == first.n_colloc
    n_sp = first.n_ctrl - first.degree
    near = {j + k for j in set().union(*failing) for k in grid.REFINE_NEIGHBOURS}
    assert set(np.floor(np.array(last.extra_tau) * n_sp).astype(int).tolist()) <= near
    assert min(r.stats["dense_check_margins"].values()) >= -PlanOptions().check_tol
    monkeypatch.setattr(refine, "LOCAL_REFINEMENT", False)
    structures.clear()
    glob = plan(m, PlanOptions(samples_per_span=4))
    assert glob.stats["refinements"] == r.stats["refinements"]
    assert last.n_samples < structures[-1].n_samples and not structures[-1].extra_tau
    assert r.duration == pytest.approx(glob.duration, rel=2e-3)


def test_a_violation_at_the_end_refines_the_last_span_and_its_neighbour(monkeypatch):
    """A violation at t = T (the dense grid's last point) is in the last knot span: that
    span and its left neighbour get the midpoints of their sample intervals (before the
    fix, t = T mapped to a span past the end and the neighbour was left out)."""
    from planner.nlp import Structure

    st = Structure(degree=7, n_ctrl=12, n_colloc=2 * (12 - 7) + 1, n_interior=0, rows=(),
                   smoothness_order=4, hessian="exact")
    n_sp = st.n_ctrl - st.degree
    pr = SimpleNamespace(structure=st, fmap=None, lim=None,
                         opts=SimpleNamespace(dense_dt=0.005))
    for t_bad, spans in ((2.0, {n_sp - 2, n_sp - 1}), (0.0, {0, 1}), (1.0, {1, 2, 3})):
        monkeypatch.setattr(grid, "violation_times", lambda *a, t=t_bad: np.array([t]))
        tau = grid.refined_samples(pr, SimpleNamespace(duration=2.0))
        assert set(np.floor(tau * n_sp).astype(int).tolist()) == spans, t_bad
        assert tau.size == 2 * len(spans)              # 2 sample intervals per span


def test_warm_multipliers_on_a_locally_refined_grid_keep_the_densities():
    """Multipliers that are a density times the samples' spacing map to the same density
    times the new spacing (exact for a linear density), the integral kept."""
    n_con = 1
    tc = np.linspace(0.0, 1.0, 5)
    tf = np.sort(np.concatenate([tc, [0.125, 0.375]]))

    def fake(tau, extra):
        st = SimpleNamespace(tau_colloc=tau, extra_tau=extra, con_names=lambda: ["r0"])
        return SimpleNamespace(g_blocks={"colloc": slice(0, tau.size * n_con)}, structure=st,
                               n_g=tau.size * n_con, n_x=1)

    w = grid.sample_weights
    dens = lambda t: 1.0 + 2.0 * t  # noqa: E731
    lam_x, lam_g = grid.warm_multipliers(fake(tc, ()), fake(tf, (0.125, 0.375)),
                                           {"lam_g": dens(tc) * w(tc), "lam_x": np.zeros(1)})
    np.testing.assert_allclose(lam_g, dens(tf) * w(tf), rtol=1e-12)
    assert w(tc).sum() == pytest.approx(1.0) and w(tf).sum() == pytest.approx(1.0)


def test_a_refined_grid_reuses_the_non_sample_rows_functions():
    """The non-sample rows with free passage times (SX Functions with their derivatives) are
    built once per structure without its samples: a refined grid's solver reuses them."""
    from benchmarks.cases import scaling_mission
    from planner import nlp_rows
    from planner.passage import windows

    m = scaling_mission(4)
    opts = PlanOptions().resolved(m)
    prob = _Problem(m, opts, resolve_limits(m, opts), None, "exact")
    prob = prob.with_passage(windows(prob.knots, prob.structure.degree,
                                     np.array([0.0, 0.3, 0.7, 1.0])))
    fine = prob.with_extra_samples([0.01, 0.02])
    before = len(nlp_rows._LINEAR)
    sv, _ = get_solver(prob.structure, 0, 50, 1e-8)
    grown = len(nlp_rows._LINEAR)
    sv_fine, _ = get_solver(fine.structure, 0, 50, 1e-8)
    assert grown <= before + 1 and len(nlp_rows._LINEAR) == grown
    assert sv_fine.n_g == sv.n_g + 2 * len(fine.structure.con_names())
