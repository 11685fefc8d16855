"""The refined grid's re-solve starts from the coarser grid's multipliers (planner.refine)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planner import refine
from planner.api import PlanOptions, plan
from planner.ipopt_options import WARM_START_OPTIONS


def _fake_solver(n_samples, n_con, blocks, n_x):
    """The attributes of ``planner.nlp._Solver`` that :func:`refine.warm_multipliers` reads."""
    g_blocks, i = {}, 0
    for name, size in blocks + [("colloc", n_samples * n_con)]:
        g_blocks[name] = slice(i, i + size)
        i += size
    st = SimpleNamespace(tau_colloc=np.linspace(0.0, 1.0, n_samples), extra_tau=(),
                         con_names=lambda: [f"r{k}" for k in range(n_con)])
    return SimpleNamespace(g_blocks=g_blocks, structure=st, n_g=i, n_x=n_x)


def test_warm_multipliers_map_blocks_and_samples():
    n_con = 2
    c = _fake_solver(5, n_con, [("start_d0", 3), ("wp_pos", 3)], 10)
    f = _fake_solver(9, n_con, [("start_d0", 3), ("wp_pos", 3), ("wp_order", 2)], 12)
    lam_c = np.arange(c.n_g, dtype=float) + 1.0
    lam_xc = np.arange(10, dtype=float) - 4.0
    lam_x, lam_g = refine.warm_multipliers(c, f, {"lam_g": lam_c, "lam_x": lam_xc})
    assert lam_g.shape == (f.n_g,) and lam_x.shape == (f.n_x,)
    # boundary and waypoint rows copied, a new block at 0
    np.testing.assert_array_equal(lam_g[f.g_blocks["start_d0"]], lam_c[c.g_blocks["start_d0"]])
    np.testing.assert_array_equal(lam_g[f.g_blocks["wp_pos"]], lam_c[c.g_blocks["wp_pos"]])
    np.testing.assert_array_equal(lam_g[f.g_blocks["wp_order"]], 0.0)
    # samples: interpolated in tau per row, halved with the halved spacing; the integral
    # (sum of the multipliers, trapezoid-like) is kept
    Lc = lam_c[c.g_blocks["colloc"]].reshape(5, n_con)
    Lf = lam_g[f.g_blocks["colloc"]].reshape(9, n_con)
    np.testing.assert_allclose(Lf[::2], Lc / 2)
    np.testing.assert_allclose(Lf[1::2], (Lc[:-1] + Lc[1:]) / 4)
    np.testing.assert_array_equal(lam_x[:10], lam_xc)
    np.testing.assert_array_equal(lam_x[10:], 0.0)


def test_refinement_resolves_warm_to_the_same_plan(monkeypatch):
    """rest_to_rest at 4 samples per span refines (twice: 61 -> 121 -> 241 samples); the warm
    re-solves end at the cold ones' duration (measured: 1.868875 against 1.868814 s) and the
    refined solves get the mapped multipliers."""
    from slung.io.examples import load_example

    m = load_example("rest_to_rest")
    seen = []
    real = refine.solve_nlp

    def spy(sv, inp, *a, **k):
        seen.append((sv.structure.n_colloc, inp.lam_g0 is not None,
                     None if inp.lam_g0 is None else inp.lam_g0.size == sv.n_g))
        return real(sv, inp, *a, **k)

    monkeypatch.setattr(refine, "solve_nlp", spy)
    warm = plan(m, PlanOptions(samples_per_span=4))
    assert warm.stats["refinements"] >= 1
    assert seen[0][1] is False and all(w and ok for _, w, ok in seen[1:])
    monkeypatch.setitem(refine.WARM_START, "refinement", False)
    cold = plan(m, PlanOptions(samples_per_span=4))
    assert warm.duration == pytest.approx(cold.duration, rel=1e-4)
    assert min(warm.stats["dense_check_margins"].values()) >= -PlanOptions().check_tol
    assert WARM_START_OPTIONS["warm_start_init_point"] == "yes"


def _wandering_polish_settings(monkeypatch):
    """The settings under which the polishes below wandered off (before the sixth session of
    2026-12-25): Ipopt's default filter in the first stage and an exact Hessian from the
    first iteration (``planner.ipopt_options.FIXED_THETA_MAX_FACT = 1e4``,
    ``planner.sample_hessian.CONVEX_START = None``); with the defaults both missions' cold
    polishes converge (seed 5: a 3.8737 s plan, seed 24: 4.1564 s). Fresh solvers before and
    after (the options are built into them)."""
    import planner.nlp as nlp
    import planner.sample_hessian as sh

    monkeypatch.setattr(nlp, "FIXED_THETA_MAX_FACT", 1e4)
    monkeypatch.setattr(sh, "CONVEX_START", None)
    monkeypatch.setattr(nlp, "_SOLVERS", type(nlp._SOLVERS)(nlp._SOLVERS.size))


@pytest.fixture
def wandering_polishes(monkeypatch):
    """:func:`_wandering_polish_settings` for a whole test."""
    _wandering_polish_settings(monkeypatch)


def test_a_given_up_polish_is_solved_again_warm(monkeypatch, wandering_polishes):
    """A cold polish (the free allocation's last stage, a tenth of the smoothness weight)
    that is given up is solved once more from the free stage's optimum and multipliers
    (planner.grid.WARM_START["polish_restart"]). Measured on 8 random waypoints, seed 5
    (docs/mintime.md, fourth session of 2026-12-25; here under :func:`wandering_polishes`):
    the cold polish wandered off (objective +2 % after 149 iterations) and was given up, the
    free stage's 4.0770 s plan handed on; the warm one converges, 4.0623 s. Tried: with the
    restart off the last assertion fails."""
    from benchmarks.ensemble_ab import random_zigzag

    seen = []
    real = refine.solve_nlp

    def spy(sv, inp, *a, **k):
        res = real(sv, inp, *a, **k)
        seen.append((inp.lam_g0 is not None, res["status"]))
        return res

    monkeypatch.setattr(refine, "solve_nlp", spy)
    res = plan(random_zigzag(8, 5, False), PlanOptions())
    stages = [s for s, _, _ in res.stats["allocation_stages"]]
    k = stages.index("polish")                  # (the fixed stage restarts once on seed 5)
    assert len(seen) == len(stages) and stages[k - 1:k + 2] == ["free", "polish", "polish"]
    assert [w for w, _ in seen[:k + 2]] == [False] * (k + 1) + [True]
    assert seen[k][1] == "Maximum_Iterations_Exceeded" and seen[k + 1][1] == "Solve_Succeeded"
    assert res.stats["polish_restarts"] == 1 and res.stats["allocation"] == "free"
    assert res.duration < 4.07


def test_a_cold_polish_that_wanders_off_is_cut_early_and_solved_again_warm(monkeypatch):
    """A cold polish whose iterates stay above a violation of 10 for 30 in a row
    (planner.grid.COLD_POLISH_GIVE_UP) is given up there and solved again warm. Measured on 8
    random waypoints, seed 24 (docs/mintime.md, fifth session of 2026-12-25): the cold polish
    left the feasible region at iteration 51 and was cut at 80 (at 148, after 24.8 s CPU in
    all, under the free stages' 80 in a row); the warm one converges in 24 to the same
    4.1564 s plan in 6.8 s (the free stage's plan: 4.1906 s). Under the defaults (first
    part: the convexified start of planner.sample_hessian.CONVEX_START) that cold polish
    converges, the same plan; the second part under :func:`_wandering_polish_settings`."""
    from benchmarks.ensemble_ab import random_zigzag

    res = plan(random_zigzag(8, 24, False), PlanOptions())
    stages = res.stats["allocation_stages"]
    assert [s for s, _, _ in stages] == ["fixed", "free", "polish"]
    assert stages[2][1] == "Solve_Succeeded" and "polish_restarts" not in res.stats
    assert res.duration < 4.17
    _wandering_polish_settings(monkeypatch)
    res = plan(random_zigzag(8, 24, False), PlanOptions())
    stages = res.stats["allocation_stages"]
    assert [s for s, _, _ in stages] == ["fixed", "free", "polish", "polish"]
    assert stages[2][1] == "Maximum_Iterations_Exceeded" and stages[2][2] <= 90
    assert stages[3][1] == "Solve_Succeeded" and res.stats["polish_restarts"] == 1
    assert res.duration < 4.17
