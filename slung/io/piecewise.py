r"""Degree-7 polynomial pieces of a planned trajectory (the numerics of the Crazyswarm export).

Everything here is plain numpy on a :class:`planner.trajectory.FlatTrajectory`; no file I/O.
A piece is a time interval ``[a, b]`` of the plan (kept as normalised times
:math:`\tau = t/T`, so that a piece that starts on a knot starts exactly there) and four
polynomials (x, y, z, yaw) of degree 7 in the local time :math:`s = t - a` (s), stored as
coefficients of increasing powers, shape ``(4, 8)``.

- :func:`exact_load_coefficients` -- the load path :math:`x_L` on one knot span of its
  clamped degree-7 B-spline *is* a degree-7 polynomial: its Taylor coefficients (from the
  exact B-spline derivatives at the middle of the piece, shifted to its start).
- :func:`hermite7` -- the two-point Hermite interpolant of degree 7 through value, 1st, 2nd
  and 3rd derivative at both ends: pieces built from the same end data join C^3.
- :func:`quadrotor_jets` -- :math:`x_Q = x_L - l q = x_L + l\,u/\|u\|`,
  :math:`u = \ddot x_L + g e_3` (paper eq. 1 with :math:`q = -u/\|u\|`), and its first three
  derivatives by truncated power-series arithmetic (exact up to rounding; the export checks
  the result against the flatness map :class:`dynamics.flatness.FlatnessMap`).
- :class:`YawPieces` -- the yaw profile of :func:`planner.spline.yaw_profile` (a quintic
  smoothstep between breakpoints): exact monomials inside one yaw segment, Hermite data at
  any time.
- :func:`polyval64` / :func:`polyval32` -- Horner evaluation in float64, and in float32 the
  way the Crazyflie firmware does it (``x = x * t + p[i]`` in single precision).
"""

from __future__ import annotations

import math

import numpy as np

from planner.spline import basis_stack

__all__ = ["DEGREE", "N_COEFFS", "taylor_shift", "exact_load_coefficients", "load_jets",
           "quadrotor_jets", "hermite7", "YawPieces", "polyval64", "polyval32"]

#: Polynomial degree of a firmware piece (``PP_DEGREE`` in the Crazyflie firmware).
DEGREE = 7
#: Coefficients per axis and piece.
N_COEFFS = DEGREE + 1

_FACT = np.array([math.factorial(k) for k in range(N_COEFFS)], dtype=float)


def taylor_shift(c: np.ndarray, delta) -> np.ndarray:
    r"""Re-expand :math:`\sum_k c_k (t - m)^k` about :math:`m + \delta`.

    ``c`` has the coefficients on its last axis; ``delta`` broadcasts against ``c[..., 0]``.
    Classical Horner-type Taylor shift (exact for polynomials, O(n^2) operations).
    """
    c = np.array(c, dtype=float, copy=True)
    d = np.asarray(delta, dtype=float)
    n = c.shape[-1]
    for i in range(n - 1):
        for k in range(n - 2, i - 1, -1):
            c[..., k] += d * c[..., k + 1]
    return c


def _tau_derivatives(traj, tau, n_derivs: int) -> np.ndarray:
    """Load-path derivatives in *physical* time at normalised times ``tau``: (N, 3, n_derivs)."""
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    S = basis_stack(traj.knots, traj.degree, tau, n_derivs)          # (K, N, n)
    X = np.einsum("knc,cd->ndk", S, traj.control_points)
    return X * (traj.duration ** -np.arange(float(n_derivs)))[None, None, :]


def exact_load_coefficients(traj, tau_a, tau_b) -> np.ndarray:
    r"""Monomial coefficients of :math:`x_L` on pieces that lie inside one knot span each.

    Parameters
    ----------
    traj : FlatTrajectory
        Degree-7 spline (on a knot span :math:`x_L` is then a degree-7 polynomial).
    tau_a, tau_b : array_like, shape (N,)
        Normalised start and end of each piece; ``[tau_a, tau_b]`` inside one knot span.

    Returns
    -------
    ndarray, shape (N, 3, 8)
        Coefficients of :math:`(t - a)^k`, ``a = tau_a T``. The derivatives are taken at the
        middle of the piece (never on a knot, where the 7th derivative jumps) and shifted.
    """
    if traj.degree != DEGREE:
        raise ValueError(f"exact pieces need a degree-{DEGREE} spline, got {traj.degree}")
    ta = np.atleast_1d(np.asarray(tau_a, dtype=float))
    tb = np.atleast_1d(np.asarray(tau_b, dtype=float))
    mid = 0.5 * (ta + tb)
    X = _tau_derivatives(traj, mid, N_COEFFS)                          # (N, 3, 8)
    c = X / _FACT[None, None, :]
    delta = (ta - mid) * traj.duration
    return taylor_shift(c, delta[:, None])


def load_jets(traj, tau, order: int = 3) -> np.ndarray:
    """:math:`x_L, \\dots, x_L^{(order)}` at normalised times ``tau``: (N, 3, order + 1)."""
    return _tau_derivatives(traj, tau, order + 1)


def _series_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cauchy product of truncated power series (coefficients on the last axis)."""
    n = a.shape[-1]
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
    for k in range(n):
        for j in range(k + 1):
            out[..., k] += a[..., j] * b[..., k - j]
    return out


def _series_pow(s: np.ndarray, alpha: float) -> np.ndarray:
    r"""Power series of :math:`S^\alpha` (``S_0 > 0``): :math:`k S_0 f_k =
    \sum_{j=1}^{k} ((\alpha + 1) j - k) S_j f_{k-j}`."""
    n = s.shape[-1]
    f = np.zeros_like(s)
    f[..., 0] = s[..., 0] ** alpha
    for k in range(1, n):
        acc = np.zeros_like(s[..., 0])
        for j in range(1, k + 1):
            acc += ((alpha + 1.0) * j - k) * s[..., j] * f[..., k - j]
        f[..., k] = acc / (k * s[..., 0])
    return f


def quadrotor_jets(traj, params, tau, order: int = 3) -> np.ndarray:
    r"""Derivatives 0..``order`` of the quadrotor position :math:`x_Q` at ``tau``.

    :math:`x_Q = x_L + l\,u/\|u\|` with :math:`u = \ddot x_L + g e_3` (taut cable); the
    derivatives of :math:`u/\|u\|` come from power-series arithmetic on the Taylor
    coefficients of :math:`u` (it needs :math:`x_L^{(2)} .. x_L^{(2 + order)}`).

    Returns
    -------
    ndarray, shape (N, 3, order + 1)
    """
    n = order + 1
    X = _tau_derivatives(traj, tau, order + 3)                         # x_L .. x_L^(order+2)
    fact = _FACT[:n]
    U = X[:, :, 2:2 + n] / fact[None, None, :]                         # Taylor coeffs of u
    U[:, 2, 0] += float(params.gravity)
    S = np.zeros((U.shape[0], n))
    for k in range(n):
        for j in range(k + 1):
            S[:, k] += np.sum(U[:, :, j] * U[:, :, k - j], axis=1)
    r = _series_pow(S, -0.5)                                           # 1/|u|
    W = _series_mul(U, r[:, None, :])                                  # u/|u| = -q
    xQ = X[:, :, :n] / fact[None, None, :] + float(params.cable_length) * W
    return xQ * fact[None, None, :]


# two-point Hermite of degree 7 in sigma = s/h: rows j = 0..3 (d^j/dsigma^j at sigma = 1) of
# the columns i = 4..7, i!/(i-j)!
_H_END = np.array([[math.factorial(i) / math.factorial(i - j) for i in range(4, 8)]
                   for j in range(4)])
_H_END_INV = np.linalg.inv(_H_END)
_H_LOW = np.array([[math.factorial(i) / math.factorial(i - j) if i >= j else 0.0
                    for i in range(4)] for j in range(4)])


def hermite7(d0: np.ndarray, d1: np.ndarray, h) -> np.ndarray:
    """Degree-7 polynomial with derivatives ``d0`` at local time 0 and ``d1`` at ``h``.

    Parameters
    ----------
    d0, d1 : ndarray, shape (..., 4)
        Value and derivatives 1..3 at the two ends (physical time units).
    h : float or ndarray broadcasting against ``d0[..., 0]``
        Piece duration, s (> 0).

    Returns
    -------
    ndarray, shape (..., 8)
        Coefficients of increasing powers of the local time.
    """
    d0 = np.asarray(d0, dtype=float)
    d1 = np.asarray(d1, dtype=float)
    h = np.asarray(h, dtype=float)[..., None]
    hp = h ** np.arange(4.0)
    a_low = d0 * hp / _FACT[:4]                                        # sigma coefficients
    rhs = d1 * hp - a_low @ _H_LOW.T
    a_high = rhs @ _H_END_INV.T
    a = np.concatenate([a_low, a_high], axis=-1)
    return a / (h ** np.arange(float(N_COEFFS)))


# smoothstep s(u) = 10 u^3 - 15 u^4 + 6 u^5 of planner.spline.yaw_profile
_SMOOTHSTEP = np.array([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])


class YawPieces:
    r"""The plan's yaw :math:`\psi(t)` as polynomials (see :func:`planner.spline.yaw_profile`).

    Between breakpoints :math:`\beta_i < \beta_{i+1}` (normalised time) the yaw is
    :math:`\psi_i + (\psi_{i+1} - \psi_i)\,s(u)`, :math:`u = (\tau - \beta_i)/(\beta_{i+1} -
    \beta_i)`: a quintic in :math:`t`, C^2 at the breakpoints. A constant profile (all values
    equal, or one breakpoint) is the constant ``values[0]``, as in ``yaw_profile``. A yaw
    spline (``traj.yaw_control_points``, same knots as the load) is a degree-7 polynomial on
    each knot span, exported exactly like the load.
    """

    #: A breakpoint closer than this (normalised time) to a piece end counts as the end.
    EDGE = 1e-12

    def __init__(self, traj):
        self.T = float(traj.duration)
        self.breaks = np.asarray(traj.yaw_breaks, dtype=float)
        self.values = np.asarray(traj.yaw_values, dtype=float)
        self.traj = traj
        self.spline = getattr(traj, "yaw_control_points", None)
        self.constant = self.spline is None and (
            self.breaks.size < 2 or bool(np.all(self.values == self.values[0])))

    def interior_breaks(self, tau_a: float, tau_b: float) -> np.ndarray:
        """Breakpoints strictly inside ``(tau_a, tau_b)`` (none for a constant yaw)."""
        if self.constant or self.spline is not None:
            return np.zeros(0)         # a spline yaw: pieces lie inside knot spans already
        b = self.breaks[1:-1]
        return b[(b > tau_a + self.EDGE) & (b < tau_b - self.EDGE)]

    def segment(self, tau: float, side: str) -> int:
        """Yaw segment holding ``tau``: ``side='right'`` the one starting there, ``'left'``
        the one ending there (at a breakpoint)."""
        k = int(np.searchsorted(self.breaks, tau, side="right" if side == "right" else "left"))
        return min(max(k - 1, 0), self.breaks.size - 2)

    def coefficients(self, seg: int, t0: float) -> np.ndarray:
        """Yaw segment ``seg`` as 8 coefficients of powers of ``t - t0`` (t0 in s)."""
        c = np.zeros(N_COEFFS)
        if self.spline is not None:    # derivatives at t0 (right-continuous on a knot)
            tau0 = min(max(t0 / self.T, 0.0), 1.0)
            S = basis_stack(self.traj.knots, self.traj.degree, np.array([tau0]), N_COEFFS)
            d = np.einsum("knc,c->k", S, self.spline) * self.T ** -np.arange(float(N_COEFFS))
            return d / _FACT
        if self.constant:
            c[0] = self.values[0] if self.values.size else 0.0
            return c
        b0, b1 = self.breaks[seg], self.breaks[seg + 1]
        h = b1 - b0
        lin = np.array([(t0 / self.T - b0) / h, 1.0 / (self.T * h)])   # u(t0 + s)
        p = np.zeros(1)
        for coef in _SMOOTHSTEP[::-1]:                                  # Horner composition
            p = np.polynomial.polynomial.polymul(p, lin)
            p[0] += coef
        dv = self.values[seg + 1] - self.values[seg]
        c[:p.size] = dv * p[:N_COEFFS]
        c[0] += self.values[seg]
        return c

    def jets(self, seg: int, t0: float) -> np.ndarray:
        """Yaw and its derivatives 1..3 of segment ``seg`` at time ``t0``: (4,)."""
        return self.coefficients(seg, t0)[:4] * _FACT[:4]


def polyval64(c: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Horner in float64: ``c`` (..., 8) increasing powers, ``t`` broadcasting to ``c[..., 0]``."""
    c = np.asarray(c, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    x = np.zeros(np.broadcast_shapes(c.shape[:-1], t.shape))
    for i in range(c.shape[-1] - 1, -1, -1):
        x = x * t + c[..., i]
    return x


def polyval32(c: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Horner entirely in float32 (coefficients and time rounded first), as the firmware's
    ``polyval``: ``x = x * t + p[i]``, every operation rounded to single precision."""
    c = np.asarray(c).astype(np.float32)
    t = np.asarray(t).astype(np.float32)
    x = np.zeros(np.broadcast_shapes(c.shape[:-1], t.shape), dtype=np.float32)
    for i in range(c.shape[-1] - 1, -1, -1):
        x = x * t + c[..., i]
    return x
