"""The convexified start of the free-passage solves' exact Hessian
(planner.sample_hessian.CONVEX_START, SampleHessian.convex_start) and its PSD projection."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hessian_check import (  # tests/hessian_check.py
    callback_and_ad_hessians,
    full_hessian,
    random_parameters,
)
from test_passage import _passage_point, _passage_structure

import planner.sample_hessian as sh
from planner.nlp import get_solver

#: scipy's ``sqrtm`` (Schur method) is accurate to ~1e-12 of ``||H||`` on these 13 x 13
#: matrices; eigh to ~1e-15. 1e-10 leaves a margin for matrices whose eigenvalues span 1e9.
PSD_RTOL = 1e-10


#: Eigenvalue tolerance (relative to the samples' part's 2-norm) of the callback checks: see
#: the comment in the test.
SAMPLES_EIG_RTOL = 1e-8


def test_psd_part_is_the_nearest_psd_matrix():
    """psd_part(H) = (H + sqrtm(H^2)) / 2 (an independent formula of the projection onto the
    PSD cone) on a stack of indefinite 13 x 13 matrices over 9 decades of scale; PSD input
    comes back unchanged, negative definite input as 0."""
    rng = np.random.default_rng(3)
    M = rng.normal(size=(40, 13, 13)) * np.logspace(-3, 6, 40)[:, None, None]
    H = 0.5 * (M + np.swapaxes(M, 1, 2))
    got = sh.psd_part(H)
    for Hj, Gj in zip(H, got, strict=True):
        want = 0.5 * (Hj + np.real(scipy.linalg.sqrtm(Hj @ Hj)))
        scale = np.abs(Hj).max()
        np.testing.assert_allclose(Gj, want, rtol=0, atol=PSD_RTOL * scale)
        assert np.linalg.eigvalsh(Gj).min() > -PSD_RTOL * scale
        assert np.linalg.eigvalsh(Hj).min() < -1e-3 * scale      # they were indefinite
    P = H @ np.swapaxes(H, 1, 2)                                   # PSD
    np.testing.assert_allclose(sh.psd_part(P), P, rtol=0,
                               atol=PSD_RTOL * np.abs(P).max())
    np.testing.assert_allclose(sh.psd_part(-P), 0.0, rtol=0, atol=PSD_RTOL * np.abs(P).max())


def _eigs(M):
    return np.linalg.eigvalsh(0.5 * (M + M.T))


def test_a_passage_solve_starts_convexified_then_exact(vm_sample_functions):
    """The free-passage NLP's Hessian callback: after restart() its per-sample part is the
    PSD projection (the callback's Hessian minus the objective's and boundary rows' is PSD,
    and it differs from the exact Hessian by a PSD matrix, i.e. only negative curvature was
    removed); once the time scale has stalled for CONVEX_START[0] evaluations it is the
    exact (AD) Hessian again, and the next restart() convexifies again. A Hessian that
    dropped the samples' curvature altogether, or kept it, fails the first part."""
    st, kn, _ = _passage_structure(False)
    sv, _ = get_solver(st, 0, 10, 1e-6)
    cb = sv.hess_cb
    assert cb.convex_start
    rng = np.random.default_rng(1)
    x = _passage_point(st, kn, sv, rng)
    exact, ref = callback_and_ad_hessians(sv, x, np.random.default_rng(2))   # exact mode
    np.testing.assert_allclose(exact, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    p, lam_f, lam_g = random_parameters(sv, np.random.default_rng(2))   # the same as above
    full = full_hessian
    rest = full(cb.hess_rest(x, p, lam_f, lam_g))
    cb.restart()
    convex = full(cb(x, p, lam_f, lam_g))
    assert cb.convex_evals == 1
    # the samples' part is ~8e9 in norm, the objective's and passage rows' entries ~4e15,
    # so the subtractions below leave ~1 of rounding per entry: 1e-8 of the norm bounds it
    norm = np.linalg.norm(exact - rest, 2)
    tol = SAMPLES_EIG_RTOL * norm
    assert _eigs(convex - rest).min() > -tol                    # the samples' part is PSD
    assert _eigs(exact - rest).min() < -0.1 * norm              # (it was not before)
    assert _eigs(convex - exact).min() > -tol                   # negative curvature removed
    assert _eigs(convex - exact).max() > 0.1 * norm
    scale = np.abs(ref).max()
    k = sh.CONVEX_START[0]
    for _ in range(k - 1):                                      # the time scale stalls ...
        np.testing.assert_array_equal(full(cb(x, p, lam_f, lam_g)), convex)
    again = full(cb(x, p, lam_f, lam_g))                        # ... so exact from here on
    assert not cb.convex and cb.convex_evals == k
    np.testing.assert_allclose(again, ref, rtol=0, atol=1e-12 * scale)
    cb.restart()
    np.testing.assert_array_equal(full(cb(x, p, lam_f, lam_g)), convex)


def test_the_convex_phase_lasts_while_the_time_scale_moves(vm_sample_functions):
    """While the time scale changes by more than CONVEX_START[1] per CONVEX_START[0]
    evaluations the callback stays convexified (an off-by-one in the window or a criterion
    on the wrong variable ends it early)."""
    st, kn, _ = _passage_structure(False)
    sv, _ = get_solver(st, 0, 10, 1e-6)
    cb = sv.hess_cb
    rng = np.random.default_rng(4)
    x = _passage_point(st, kn, sv, rng)
    p, lam_f, lam_g = random_parameters(sv, rng)
    k, rel = sh.CONVEX_START
    cb.restart()
    step = 1.0 + 2.0 * rel / k                 # k steps: (1 + 2 rel / k)^k - 1 > 2 rel
    for i in range(3 * k):
        x[st.i_s] = step ** i
        x[st.i_s + 1:] += 1e-6                 # the passage times move too: not the criterion
        cb(x, p, lam_f, lam_g)
        assert cb.convex, i
    for _ in range(k):                         # stalled: exact within k evaluations
        cb(x, p, lam_f, lam_g)
    assert not cb.convex and 3 * k < cb.convex_evals < 4 * k


@pytest.mark.parametrize("start", ["convex", "exact", "both"])
def test_every_passage_solve_of_a_plan_starts_convexified(monkeypatch, start):
    """A min_time plan with free passage times (zig-zag of 4 waypoints): the first stage
    (fixed allocation) is exact throughout, every solve with passage times starts
    convexified and turns exact before it ends (planner.nlp.solve_nlp restarts the callback
    before each solve); with ``free_stage_start = "exact"`` none is convexified, with
    "both" (both starts in this process) the first stage is solved once, then the passage
    solves of the convexified start, then those of the exact one (a tie here: the
    convexified start's plan kept)."""
    from test_passage import _zigzag

    import planner.both_starts as both_starts
    import planner.refine as refine
    from planner.api import PlanOptions, plan

    seen, restarts = [], []
    real_solve, real_restart = refine.solve_nlp, sh.SampleHessian.restart

    def spy(sv, inp, *a, **k):
        n0 = len(restarts)
        res = real_solve(sv, inp, *a, **k)
        assert restarts[n0:] == [sv.hess_cb]                 # one restart, of its callback
        seen.append((bool(sv.structure.passage), res["convex_hessian_evals"],
                     res["iterations"], sv.hess_cb.convex))
        return res

    def restart(self, convex=None):
        restarts.append(self)
        return real_restart(self, convex)

    monkeypatch.setattr(refine, "solve_nlp", spy)
    monkeypatch.setattr(sh.SampleHessian, "restart", restart)
    monkeypatch.setattr(both_starts, "PARALLEL", False)        # every solve in this process
    res = plan(_zigzag(4), PlanOptions(free_stage_start=start))
    assert res.stats["allocation"] == "free"
    fixed = [s for s in seen if not s[0]]
    free = [s for s in seen if s[0]]
    assert fixed and all(n == 0 for _, n, _, _ in fixed)
    assert free and all(not convex for *_, convex in free), free
    n_conv = [1 <= n <= its for _, n, its, _ in free]
    if start == "convex":
        assert all(n_conv)
    elif start == "exact":
        assert not any(n_conv)
    else:
        assert seen[:len(fixed)] == fixed                     # the first stage once, first
        k = n_conv.index(False)
        assert k >= 2 and all(n_conv[:k]) and not any(n_conv[k:]), n_conv
        c = res.stats["free_stage_candidates"]
        assert abs(c["exact"][0] / c["convex"][0] - 1.0) < 1e-6
        assert res.stats["free_stage_start"] == "convex" and res.duration == c["convex"][0]
