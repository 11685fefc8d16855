"""Legendre-Gauss collocation tables and the per-interval collocation equations."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .model import NV, NX, collocation_dynamics


@functools.lru_cache(maxsize=None)
def _gauss_tables(degree: int):
    """``tau`` (d+1: 0 and the Legendre roots), ``C`` (d+1 x d+1 derivative), ``D`` (end)."""
    tau = np.concatenate([[0.0], ca.collocation_points(degree, "legendre")])
    d = degree
    C = np.zeros((d + 1, d + 1))
    D = np.zeros(d + 1)
    for r in range(d + 1):
        coeff = np.array([1.0])
        for m in range(d + 1):
            if m != r:
                coeff = np.convolve(coeff, [1.0, -tau[m]]) / (tau[r] - tau[m])
        D[r] = np.polyval(coeff, 1.0)
        dcoeff = np.polyder(coeff)
        for j in range(d + 1):
            C[r, j] = np.polyval(dcoeff, tau[j])
    return tau, C, D


def _lagrange_basis(tau: np.ndarray, s) -> np.ndarray:
    """Lagrange basis through the points ``tau`` evaluated at ``s``: shape (len(s), len(tau))."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    L = np.ones((s.size, tau.size))
    for r in range(tau.size):
        for m in range(tau.size):
            if m != r:
                L[:, r] *= (s - tau[m]) / (tau[r] - tau[m])
    return L


@functools.lru_cache(maxsize=None)
def _interval_function(degree: int) -> ca.Function:
    """One mesh interval: ``(y0, Yc[23 x d], v, h, p, s) -> (defects[23 x d], y_end)``.

    ``defects_j = (sum_r C_rj Y_r - h f(Y_j, v)) / s`` (scaled by the state scales ``s``).
    """
    tau, C, D = _gauss_tables(degree)
    y0 = ca.SX.sym("y0", NX)
    Yc = ca.SX.sym("Yc", NX, degree)
    v = ca.SX.sym("v", NV)
    h = ca.SX.sym("h")
    p = ca.SX.sym("p", 10)
    s = ca.SX.sym("s", NX)
    dyn = collocation_dynamics()
    Y = [y0] + [Yc[:, j] for j in range(degree)]
    defects = []
    for j in range(1, degree + 1):
        dy = sum(C[r, j] * Y[r] for r in range(degree + 1))
        defects.append((dy - h * dyn(Y[j], v, p)) / s)
    yend = sum(D[r] * Y[r] for r in range(degree + 1))
    return ca.Function(f"collocation_interval_{degree}", [y0, Yc, v, h, p, s],
                       [ca.horzcat(*defects), yend],
                       ["y0", "Yc", "v", "h", "p", "s"], ["defects", "y_end"])

