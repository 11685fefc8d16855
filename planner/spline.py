r"""Spline bases of the planner: clamped B-splines for the load position, a C^2 yaw profile.

The load position is a clamped B-spline of degree ``d >= 7`` in the normalised time
:math:`\tau = t / T \in [0, 1]`,

.. math::

    x_L(t) = \sum_i P_i B_{i,d}(\tau), \qquad
    x_L^{(k)}(t) = T^{-k} \sum_i P_i B^{(k)}_{i,d}(\tau),

so :math:`x_L` is :math:`C^{d-1} \supseteq C^6` everywhere (uniform simple interior knots),
which is what the flatness map of paper Section III needs (the moment M uses
:math:`x_L^{(6)}`). With a clamped knot vector the k-th derivative at
:math:`\tau = 0` (resp. 1) depends only on the first (last) ``k + 1`` control points.

Everything here is plain numpy/scipy and deterministic: the same floats in give the same
floats out (the trajectory sidecar relies on it to reproduce samples bit-for-bit).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.interpolate import BSpline

__all__ = ["clamped_uniform_knots", "basis_matrix", "basis_stack", "derivative_gram",
           "bspline_eval", "yaw_profile"]


def clamped_uniform_knots(n_ctrl: int, degree: int) -> np.ndarray:
    """Clamped knot vector on [0, 1] with uniform simple interior knots.

    Parameters
    ----------
    n_ctrl : int
        Number of control points, ``>= degree + 1``.
    degree : int
        Polynomial degree ``d``.

    Returns
    -------
    ndarray, shape (n_ctrl + degree + 1,)
        ``d + 1`` zeros, ``n_ctrl - d - 1`` uniform interior knots, ``d + 1`` ones.
    """
    if degree < 1 or n_ctrl < degree + 1:
        raise ValueError(f"need degree >= 1 and n_ctrl >= degree + 1, got {n_ctrl}, {degree}")
    n_int = n_ctrl - degree - 1
    interior = np.arange(1, n_int + 1, dtype=float) / (n_int + 1)
    return np.concatenate([np.zeros(degree + 1), interior, np.ones(degree + 1)])


def basis_matrix(knots: np.ndarray, degree: int, tau, deriv: int = 0) -> np.ndarray:
    """Matrix of the ``deriv``-th derivative of the B-spline basis at ``tau``.

    Returns ``B`` with ``B[j, i] = d^deriv B_{i,d}/dtau^deriv (tau_j)``, shape (N, n_ctrl),
    so ``B @ P`` is the derivative of the curve with control points ``P``. Derivatives
    above the degree are zero. ``tau`` is clipped to [0, 1].
    """
    knots = np.asarray(knots, dtype=float)
    n = knots.size - degree - 1
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    if deriv > degree:
        return np.zeros((tau.size, n))
    spl = BSpline(knots, np.eye(n), degree, extrapolate=False)
    out = spl(tau, nu=deriv)
    # at tau = 1 exactly scipy's half-open spans still evaluate correctly for clamped knots
    return np.ascontiguousarray(np.nan_to_num(out, nan=0.0))


def basis_stack(knots: np.ndarray, degree: int, tau, n_derivs: int = 7) -> np.ndarray:
    """All basis derivatives 0..n_derivs-1 at ``tau``: shape (n_derivs, N, n_ctrl)."""
    return np.stack([basis_matrix(knots, degree, tau, k) for k in range(n_derivs)])


def bspline_eval(knots, degree, ctrl, tau, n_derivs: int = 7) -> np.ndarray:
    """Curve derivatives in tau: ``out[j, :, k] = d^k/dtau^k sum_i P_i B_i(tau_j)``.

    Parameters
    ----------
    ctrl : ndarray, shape (n_ctrl, 3)
    tau : array_like, shape (N,)

    Returns
    -------
    ndarray, shape (N, 3, n_derivs)
    """
    ctrl = np.asarray(ctrl, dtype=float)
    S = basis_stack(knots, degree, tau, n_derivs)          # (K, N, n)
    return np.einsum("knc,cd->ndk", S, ctrl)


def derivative_gram(knots: np.ndarray, degree: int, order: int) -> np.ndarray:
    r"""Gram matrix :math:`G_{ij} = \int_0^1 B^{(r)}_i(\tau) B^{(r)}_j(\tau)\, d\tau`.

    Exact (Gauss-Legendre with ``degree - order + 1`` nodes per knot span integrates the
    degree ``2 (degree - order)`` products exactly). Then
    :math:`\int_0^T \|x_L^{(r)}\|^2 dt = T^{1-2r}\,\mathrm{tr}(P^T G P)`.
    """
    knots = np.asarray(knots, dtype=float)
    n = knots.size - degree - 1
    if order > degree:
        return np.zeros((n, n))
    m = degree - order + 1
    xg, wg = np.polynomial.legendre.leggauss(m)
    brk = np.unique(knots)
    G = np.zeros((n, n))
    for a, b in zip(brk[:-1], brk[1:], strict=True):
        x = 0.5 * (b - a) * xg + 0.5 * (a + b)
        w = 0.5 * (b - a) * wg
        B = basis_matrix(knots, degree, x, order)
        G += (B * w[:, None]).T @ B
    return 0.5 * (G + G.T)


# -------------------------------------------------------------------------- yaw ---------

@lru_cache(maxsize=1)
def _smoothstep_coeffs():
    # s(u) = 10u^3 - 15u^4 + 6u^5: s(0)=0, s(1)=1, s' = s'' = 0 at both ends (C^2 joins)
    return np.array([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])


def yaw_profile(breaks, values, tau) -> np.ndarray:
    r"""C^2 yaw :math:`\psi(\tau)` through ``values`` at ``breaks`` (quintic smoothstep).

    Between consecutive breakpoints the yaw moves as
    :math:`\psi = \psi_i + (\psi_{i+1} - \psi_i)\, s(u)`, :math:`s = 10u^3 - 15u^4 + 6u^5`,
    whose first and second derivatives vanish at every breakpoint: the profile is C^2 and
    holds still at each waypoint (yaw rate and acceleration zero there).

    Parameters
    ----------
    breaks : array_like, shape (K,)
        Increasing normalised times in [0, 1] (first 0, last 1).
    values : array_like, shape (K,)
        Yaw (rad) at the breakpoints.
    tau : array_like, shape (N,)

    Returns
    -------
    ndarray, shape (N, 3)
        :math:`(\psi, d\psi/d\tau, d^2\psi/d\tau^2)`.
    """
    breaks = np.asarray(breaks, dtype=float)
    values = np.asarray(values, dtype=float)
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    out = np.zeros((tau.size, 3))
    if breaks.size < 2 or np.all(values == values[0]):
        out[:, 0] = values[0] if values.size else 0.0
        return out
    idx = np.clip(np.searchsorted(breaks, tau, side="right") - 1, 0, breaks.size - 2)
    a, b = breaks[idx], breaks[idx + 1]
    h = b - a
    u = (tau - a) / h
    dv = values[idx + 1] - values[idx]
    c = _smoothstep_coeffs()
    s = ((((c[5] * u + c[4]) * u + c[3]) * u) * u) * u
    ds = (((5 * c[5] * u + 4 * c[4]) * u + 3 * c[3]) * u) * u
    dds = ((20 * c[5] * u + 12 * c[4]) * u + 6 * c[3]) * u
    out[:, 0] = values[idx] + dv * s
    out[:, 1] = dv * ds / h
    out[:, 2] = dv * dds / (h * h)
    return out

