"""Spline bases and the FlatTrajectory representation (planner/spline.py, planner/trajectory.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dynamics.errors import TrajectoryFileError
from planner.spline import (
    DEBOOR_CHUNK,
    basis_matrix,
    basis_stack,
    bspline_eval,
    clamped_uniform_knots,
    deboor_derivatives,
    derivative_gram,
    distinct_sorted,
    yaw_profile,
)
from planner.trajectory import FlatTrajectory

DEG = 7
N_CTRL = 20


@pytest.fixture(scope="module")
def curve():
    rng = np.random.default_rng(0)
    knots = clamped_uniform_knots(N_CTRL, DEG)
    P = rng.normal(size=(N_CTRL, 3))
    return knots, P


def test_partition_of_unity_and_clamping(curve):
    knots, _ = curve
    tau = np.linspace(0, 1, 57)
    B = basis_matrix(knots, DEG, tau)
    np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=1e-13)
    assert B[0, 0] == pytest.approx(1.0) and B[-1, -1] == pytest.approx(1.0)


@pytest.mark.parametrize("k", range(1, 7))
def test_derivatives_match_finite_differences(curve, k):
    knots, P = curve
    tau = np.linspace(0.05, 0.95, 23)
    h = 1e-5
    D = bspline_eval(knots, DEG, P, tau, n_derivs=7)
    Dp = bspline_eval(knots, DEG, P, tau + h, n_derivs=7)
    Dm = bspline_eval(knots, DEG, P, tau - h, n_derivs=7)
    fd = (Dp[:, :, k - 1] - Dm[:, :, k - 1]) / (2 * h)
    # central difference error ~ h^2/6 |x^(k+2)|; relative 1e-6 of the derivative scale is
    # far above it and far below any indexing/scaling bug
    scale = np.abs(D[:, :, k]).max()
    np.testing.assert_allclose(fd, D[:, :, k], atol=1e-6 * scale)


def test_c6_continuity_at_interior_knots(curve):
    knots, P = curve
    interior = np.unique(knots[DEG + 1:-DEG - 1])
    eps = 1e-10
    left = bspline_eval(knots, DEG, P, interior - eps)
    right = bspline_eval(knots, DEG, P, interior + eps)
    for k in range(7):
        scale = np.abs(left[:, :, k]).max() + 1.0
        # derivative k changes by |x^(k+1)| eps across a gap of 2 eps: tiny for k <= 6
        assert np.abs(left[:, :, k] - right[:, :, k]).max() < 1e-6 * scale, k
    # the 7th derivative of a degree-7 spline jumps at the knots (so C^6 exactly)
    jump = np.abs(basis_matrix(knots, DEG, interior - eps, 7) @ P
                  - basis_matrix(knots, DEG, interior + eps, 7) @ P).max()
    assert jump > 1e-3


def test_rest_boundary_conditions():
    knots = clamped_uniform_knots(N_CTRL, DEG)
    rng = np.random.default_rng(1)
    P = rng.normal(size=(N_CTRL, 3))
    P[:7] = [1.0, 2.0, 3.0]
    P[-7:] = [-1.0, 0.5, 2.0]
    D = bspline_eval(knots, DEG, P, [0.0, 1.0])
    np.testing.assert_allclose(D[0, :, 0], [1, 2, 3])
    np.testing.assert_allclose(D[1, :, 0], [-1, 0.5, 2])
    for k in range(1, 7):
        # the tau-derivative rows have entries up to ~1e11 (k = 6); their cancellation on
        # equal control points is exact up to round-off of that size
        row = np.abs(basis_matrix(knots, DEG, [0.0, 1.0], k)).sum(axis=1)
        assert np.all(np.abs(D[:, :, k]) <= 1e-13 * row[:, None] * 4), k
    # and the k-th derivative at 0 depends only on the first k+1 control points
    for k in range(7):
        row = basis_matrix(knots, DEG, [0.0], k)[0]
        assert np.all(row[k + 1:] == 0.0)


@pytest.mark.parametrize("order", [2, 3, 4])
def test_derivative_gram_matches_quadrature(curve, order):
    knots, P = curve
    G = derivative_gram(knots, DEG, order)
    tau = np.linspace(0, 1, 20001)
    d = bspline_eval(knots, DEG, P, tau, n_derivs=order + 1)[:, :, order]
    fine = np.trapezoid(np.sum(d * d, axis=1), tau)
    exact = float(np.sum(P * (G @ P)))
    assert exact == pytest.approx(fine, rel=1e-5)   # trapezoid error O(dtau^2)
    assert np.all(np.abs(G @ np.ones(N_CTRL)) < 1e-6 * np.abs(G).max())  # constants are free


def test_yaw_profile_is_c2_and_interpolates():
    breaks = np.array([0.0, 0.3, 0.7, 1.0])
    vals = np.array([0.0, 1.0, 1.0, -0.5])
    out = yaw_profile(breaks, vals, breaks)
    np.testing.assert_allclose(out[:, 0], vals)
    np.testing.assert_allclose(out[:, 1:], 0.0, atol=1e-12)
    tau = np.linspace(0.01, 0.99, 41)
    h = 1e-6
    yp, ym = yaw_profile(breaks, vals, tau + h), yaw_profile(breaks, vals, tau - h)
    fd1 = (yp[:, 0] - ym[:, 0]) / (2 * h)
    fd2 = (yp[:, 1] - ym[:, 1]) / (2 * h)
    y = yaw_profile(breaks, vals, tau)
    np.testing.assert_allclose(fd1, y[:, 1], atol=1e-6)
    np.testing.assert_allclose(fd2, y[:, 2], atol=1e-4)


def _traj():
    knots = clamped_uniform_knots(N_CTRL, DEG)
    rng = np.random.default_rng(2)
    P = np.cumsum(rng.normal(scale=0.1, size=(N_CTRL, 3)), axis=0)
    P[:7] = P[0]
    P[-7:] = P[-1]
    return FlatTrajectory(duration=2.345678901234567, degree=DEG, knots=knots,
                          control_points=P, yaw_breaks=np.array([0.0, 0.4, 1.0]),
                          yaw_values=np.array([0.1, 0.7, 0.7]))


def test_time_scaling_of_flat_derivatives():
    tr = _traj()
    t = np.linspace(0.1, tr.duration - 0.1, 17)
    h = 1e-5
    X, Y = tr.flat_derivatives(t)
    Xp, Yp = tr.flat_derivatives(t + h)
    Xm, Ym = tr.flat_derivatives(t - h)
    for k in range(1, 7):
        fd = (Xp[:, :, k - 1] - Xm[:, :, k - 1]) / (2 * h)
        np.testing.assert_allclose(fd, X[:, :, k], atol=1e-6 * (np.abs(X[:, :, k]).max() + 1))
    for k in (1, 2):
        fd = (Yp[:, k - 1] - Ym[:, k - 1]) / (2 * h)
        np.testing.assert_allclose(fd, Y[:, k], atol=1e-5 * (np.abs(Y[:, k]).max() + 1))
    assert X.shape == (17, 3, 7) and Y.shape == (17, 3)


def test_to_dict_from_dict_is_bit_exact_through_json():
    tr = _traj()
    d = json.loads(json.dumps(tr.to_dict()))
    tr2 = FlatTrajectory.from_dict(d)
    t = np.linspace(0, tr.duration, 101)
    X1, Y1 = tr.flat_derivatives(t)
    X2, Y2 = tr2.flat_derivatives(t)
    assert np.array_equal(X1, X2) and np.array_equal(Y1, Y2)
    assert tr2.duration == tr.duration


@pytest.mark.parametrize("bad", [
    {"duration": -1.0}, {"degree": 5}, {"control_points": [[0.0, 0.0]]}, {"type": "nope"},
    {"knots": "x"},
])
def test_from_dict_rejects_malformed(bad):
    d = _traj().to_dict()
    d.update(bad)
    with pytest.raises(TrajectoryFileError):
        FlatTrajectory.from_dict(d)


# ------------------------------------------------------------------ local de Boor -------

def _same_bits(a, b):
    """Equal floats including the sign of zeros."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and np.array_equal(a, b) and np.array_equal(np.signbit(a),
                                                                          np.signbit(b))


@pytest.mark.parametrize("n_ctrl,degree", [(8, 7), (20, 7), (13, 8), (40, 9), (6, 3)])
def test_deboor_derivatives_are_scipys_bits(n_ctrl, degree):
    """The numpy de Boor reproduces scipy's BSpline(t, c, d)(tau, nu=k) bit for bit (it
    replaced it in FlatTrajectory, whose CSVs must not change), for (n, 3) and (n,) control
    points, at random times, at every knot and at the (clipped) ends; derivatives above
    the degree are 0."""
    from scipy.interpolate import BSpline

    rng = np.random.default_rng(n_ctrl)
    knots = clamped_uniform_knots(n_ctrl, degree)
    P = rng.normal(size=(n_ctrl, 3))
    tau = np.concatenate([rng.uniform(0, 1, 500), knots, [-0.2, 0.0, 1.0, 1.3]])
    n_d = degree + 3
    D = deboor_derivatives(knots, degree, P, tau, n_d)
    D1 = deboor_derivatives(knots, degree, P[:, 1], tau, n_d)
    assert D.shape == (n_d, tau.size, 3) and D1.shape == (n_d, tau.size)
    tc = np.clip(tau, 0.0, 1.0)
    for k in range(degree + 1):
        assert _same_bits(D[k], BSpline(knots, P, degree)(tc, nu=k)), k
        assert _same_bits(D1[k], BSpline(knots, P[:, 1], degree)(tc, nu=k)), k
    assert not D[degree + 1:].any()


def test_deboor_derivatives_empty_end_span_and_repeated_knots():
    """Knot vectors with an empty last span (t_{n-1} = t_n = 1) or a repeated interior knot
    take scipy's 0/0 = 0 convention: finite, the same bits."""
    from scipy.interpolate import BSpline

    for knots in (np.r_[np.zeros(8), 0.5, np.ones(9)],
                  np.r_[np.zeros(8), 0.3, 0.3, 0.3, 0.6, np.ones(8)]):
        P = np.random.default_rng(1).normal(size=(knots.size - 8, 3))
        tau = np.r_[np.linspace(0, 1, 101), 0.3, 0.6]
        D = deboor_derivatives(knots, 7, P, tau, 7)
        assert np.isfinite(D).all()
        for k in range(7):
            assert _same_bits(D[k], BSpline(knots, P, 7)(tau, nu=k))


def test_deboor_derivatives_blocks_and_dense_basis(curve):
    """More samples than one block: the same bits as block-sized calls, and the dense basis
    (an independent evaluation, planner.spline.bspline_eval) to rounding."""
    knots, P = curve
    tau = np.random.default_rng(2).uniform(0, 1, 2 * DEBOOR_CHUNK + 17)
    D = deboor_derivatives(knots, DEG, P, tau, 7)
    parts = [deboor_derivatives(knots, DEG, P, tau[i:i + 1000], 7)
             for i in range(0, tau.size, 1000)]
    assert _same_bits(D, np.concatenate(parts, axis=1))
    dense = bspline_eval(knots, DEG, P, tau, n_derivs=7)              # (N, 3, 7)
    for k in range(7):
        scale = np.abs(dense[:, :, k]).max()
        np.testing.assert_allclose(D[k], dense[:, :, k], rtol=0, atol=1e-12 * scale)


def test_flat_trajectory_samples_are_the_scipy_splines():
    """FlatTrajectory.flat_derivatives (load and spline yaw) keeps the bits of the scipy
    evaluation it replaced: T^-k BSpline(tau, nu=k)."""
    from scipy.interpolate import BSpline

    rng = np.random.default_rng(3)
    knots = clamped_uniform_knots(N_CTRL, DEG)
    P, cy = rng.normal(size=(N_CTRL, 3)), rng.normal(size=N_CTRL)
    tr = FlatTrajectory(duration=2.7, degree=DEG, knots=knots, control_points=P,
                        yaw_breaks=np.array([0.0, 1.0]), yaw_values=np.array([0.0, 0.0]),
                        yaw_control_points=cy)
    t = np.linspace(-0.1, 2.8, 301)
    X, Y = tr.flat_derivatives(t)
    tau = np.clip(t / 2.7, 0.0, 1.0)
    for k in range(7):
        assert _same_bits(X[:, :, k], BSpline(knots, P, DEG)(tau, nu=k) * 2.7 ** -k)
    for k in range(3):
        assert _same_bits(Y[:, k], BSpline(knots, cy, DEG)(tau, nu=k) * 2.7 ** -float(k))
    assert Y.flags.c_contiguous


def test_distinct_sorted_is_np_unique():
    rng = np.random.default_rng(4)
    for a in (rng.integers(0, 5, 50).astype(float), np.array([]), np.array([0.0, -0.0, 1.0]),
              np.r_[np.linspace(0, 1, 201), np.linspace(0, 1, 88)]):
        assert _same_bits(distinct_sorted(a), np.unique(a))


def test_gram_and_basis_stack_are_computed_once_per_grid():
    """derivative_gram and shared_basis_stack are cached (every NLP build of a plan asks for
    the same ones): equal to the direct computation, the Gram a fresh copy each time (a
    caller may change it), the stack one read-only array shared by its callers."""
    from planner.spline import _derivative_gram, shared_basis_stack

    knots = clamped_uniform_knots(19, DEG)
    tau = np.linspace(0.0, 1.0, 37)
    G1 = derivative_gram(knots, DEG, 4)
    hits = _derivative_gram.cache_info().hits
    G2 = derivative_gram(knots, DEG, 4)
    assert _derivative_gram.cache_info().hits == hits + 1
    np.testing.assert_array_equal(G1, G2)
    G1[0, 0] += 1.0
    np.testing.assert_array_equal(derivative_gram(knots, DEG, 4), G2)
    S = shared_basis_stack(knots, DEG, tau)
    np.testing.assert_array_equal(S, basis_stack(knots, DEG, tau))
    assert S.shape == (7, tau.size, 19) and not S.flags.writeable
    assert shared_basis_stack(knots.copy(), DEG, tau.copy()) is S
    assert shared_basis_stack(knots, DEG, tau[:-1]) is not S
