"""Projected RK4 steps, guards and full-state conversion of the hybrid simulator.

The casadi expressions here are shared by the single-step (event-locating) path
(:func:`step_function`) and the fused fast path (:mod:`dynamics.simulate.fused`):

- one classical RK4 step with the input held (zero-order hold) of the taut dynamics
  :math:`X_n` (paper eqs. 5-10) or the slack dynamics :math:`X_z` (eqs. 12-14);
- the projection onto the manifold (unit ``q``, ``omega . q = 0``, ``R`` on SO(3));
- the guard values of the paper's hybrid model (taut: tension ``T(x, u)``; slack:
  ``|x_L - x_Q| - l``).

Layouts (taut, slack, full) are the named slices of :mod:`dynamics.state`.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from ..errors import InvalidInputError
from ..models import N_PARAMS, slack_dynamics, slack_guard, taut_dynamics, taut_tension
from ..so3 import project_to_so3_ca
from ..state import (
    F_ATTITUDE,
    F_OMEGA,
    F_Q,
    F_VL,
    F_VQ,
    F_XL,
    F_XQ,
    IDX_ATTITUDE,
    IDX_OMEGA_BODY,
    IDX_R,
    MODES,
    N_FULL,
    N_INPUT,
    N_STATE,
    S_VL,
    S_VQ,
    S_XL,
    S_XQ,
    T_OMEGA,
    T_Q,
    T_VL,
    T_XL,
    TAUT,
)

__all__ = ["step_function"]


# ============================================================================ casadi expressions
def _project_expr(x, mode: str):
    """Projection after a step (casadi): unit ``q``, ``omega . q = 0``, ``R`` on SO(3).

    Parameters
    ----------
    x : casadi.SX or casadi.MX (24,)
        Native state of ``mode`` (taut :math:`X_n`, eqs. 5-10; slack :math:`X_z`, eqs. 12-14).
    mode : {'taut', 'slack'}

    Returns
    -------
    casadi.SX or casadi.MX (24,)
        ``R`` replaced by its orthogonal polar factor (Newton-Schulz,
        :func:`dynamics.so3.project_to_so3_ca`); taut only: ``q <- q/|q|`` and
        ``omega <- omega - (omega . q) q``.
    """
    R = ca.reshape(x[IDX_R], 3, 3).T          # row-major -> matrix
    Rp = project_to_so3_ca(R)
    r = ca.reshape(Rp.T, 9, 1)
    if mode == TAUT:
        q = x[T_Q] / ca.norm_2(x[T_Q])
        w = x[T_OMEGA] - ca.dot(x[T_OMEGA], q) * q
        return ca.vertcat(x[T_XL], x[T_VL], q, w, r, x[IDX_OMEGA_BODY])
    return ca.vertcat(x[S_XL], x[S_VL], x[S_XQ], x[S_VQ], r, x[IDX_OMEGA_BODY])


def _rk4_expr(f: ca.Function, x, u, p, h):
    """One classical RK4 step of ``x' = f(x, u, p)`` of length ``h``, ``u`` held."""
    k1 = f(x, u, p)
    k2 = f(x + 0.5 * h * k1, u, p)
    k3 = f(x + 0.5 * h * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _guard_expr(x, u, p, mode: str):
    """Guard value ``gamma`` (> 0: switch) and separation rate.

    taut: ``gamma = -T(x, u)`` (tension of :func:`dynamics.models.taut_tension`), rate 0
    (unused); slack: ``gamma = |x_L - x_Q| - l``, rate ``d/dt |x_L - x_Q|``
    (:func:`dynamics.models.slack_guard`).
    """
    if mode == TAUT:
        return -taut_tension()(x, u, p), 0.0 * x[0]
    gap, rate = slack_guard()(x, p)
    return gap, rate


def _step_expr(x, u, p, h, mode: str):
    """Projected RK4 step and the guard values at both ends: ``(x1, g0, r0, g1, r1)``."""
    f = taut_dynamics() if mode == TAUT else slack_dynamics()
    x1 = _project_expr(_rk4_expr(f, x, u, p, h), mode)
    g0, r0 = _guard_expr(x, u, p, mode)
    g1, r1 = _guard_expr(x1, u, p, mode)
    return x1, g0, r0, g1, r1


@functools.lru_cache(maxsize=len(MODES))     # one Function per mode: bounded by construction
def step_function(mode: str) -> ca.Function:
    """One projected RK4 step with held input, and the guard values at both ends.

    Parameters
    ----------
    mode : {'taut', 'slack'}
        Taut dynamics (paper eqs. 5-10) or slack dynamics (eqs. 12-14).

    Returns
    -------
    casadi.Function
        ``'rk4_step_<mode>'``: ``(x[24], u[4], p[10], h) -> (x_next[24], g0, r0, g1, r1)`` where
        ``g`` is the guard value (taut: ``-T``; slack: ``|x_L - x_Q| - l``) and ``r`` the
        separation rate ``d/dt |x_L - x_Q|`` (slack; 0 in taut) at the start (0) and end (1).
    """
    if mode not in MODES:
        raise InvalidInputError(f"unknown mode {mode!r}; allowed: {', '.join(MODES)}")
    x = ca.SX.sym("x", N_STATE)
    u = ca.SX.sym("u", N_INPUT)
    p = ca.SX.sym("p", N_PARAMS)
    h = ca.SX.sym("h")
    outs = _step_expr(x, u, p, h, mode)
    return ca.Function(f"rk4_step_{mode}", [x, u, p, h], list(outs),
                       ["x", "u", "p", "h"], ["x_next", "g0", "r0", "g1", "r1"])


def _full_expr(x, p, mode: str):
    """Full 30-state (casadi) from a native state (same formulas as :mod:`dynamics.state`).

    Taut: ``x_Q = x_L - l q``, ``v_Q = v_L - l omega x q``; slack: ``q = (x_L - x_Q)/r``,
    ``omega = q x (v_L - v_Q) / r`` with ``r = |x_L - x_Q|`` (``l = p[2]``).
    """
    l = p[2]
    if mode == TAUT:
        xL, vL, q, w = x[T_XL], x[T_VL], x[T_Q], x[T_OMEGA]
        return ca.vertcat(xL, vL, xL - l * q, vL - l * ca.cross(w, q), q, w, x[IDX_ATTITUDE])
    xL, vL, xQ, vQ = x[S_XL], x[S_VL], x[S_XQ], x[S_VQ]
    d = xL - xQ
    r = ca.norm_2(d)
    q = d / r
    return ca.vertcat(xL, vL, xQ, vQ, q, ca.cross(q, vL - vQ) / r, x[IDX_ATTITUDE])


# ============================================================================ numpy conversions
def _full_from_native(x: np.ndarray, mode: str, l: float) -> np.ndarray:
    """Full 30-state of one native state; same formulas as
    :func:`dynamics.state.full_from_taut` / :func:`dynamics.state.full_from_slack`, written out
    on Python floats for speed (``np.cross`` costs ~10 us per call)."""
    x = np.asarray(x, dtype=float)
    out = np.empty(N_FULL)
    out[F_XL] = x[T_XL]
    out[F_VL] = x[T_VL]
    out[F_ATTITUDE] = x[IDX_ATTITUDE]
    xs = x.tolist()
    if mode == TAUT:
        q0, q1, q2 = xs[T_Q]
        w0, w1, w2 = xs[T_OMEGA]
        v0, v1, v2 = xs[T_VL]
        out[F_XQ] = x[T_XL] - l * x[T_Q]
        out[F_VQ] = (v0 - l * (w1 * q2 - w2 * q1),    # v_Q = v_L - l omega x q
                     v1 - l * (w2 * q0 - w0 * q2),
                     v2 - l * (w0 * q1 - w1 * q0))
        out[F_Q] = x[T_Q]
        out[F_OMEGA] = x[T_OMEGA]
    else:
        out[F_XQ] = x[S_XQ]
        out[F_VQ] = x[S_VQ]
        d0, d1, d2 = (a - b for a, b in zip(xs[S_XL], xs[S_XQ]))
        r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        q0, q1, q2 = d0 / r, d1 / r, d2 / r
        v0, v1, v2 = (a - b for a, b in zip(xs[S_VL], xs[S_VQ]))
        out[F_Q] = (q0, q1, q2)
        out[F_OMEGA] = ((q1 * v2 - q2 * v1) / r,     # omega = q x (v_L - v_Q) / r
                        (q2 * v0 - q0 * v2) / r,
                        (q0 * v1 - q1 * v0) / r)
    return out


def _full_from_native_batch(X: np.ndarray, mode: str, l: float) -> np.ndarray:
    """Vectorised full states (N, 30) from native states (N, 24) (formulas of
    :func:`_full_from_native`)."""
    X = np.atleast_2d(X)
    out = np.empty((X.shape[0], N_FULL))
    out[:, F_XL] = X[:, T_XL]
    out[:, F_VL] = X[:, T_VL]
    out[:, F_ATTITUDE] = X[:, IDX_ATTITUDE]
    if mode == TAUT:
        q, w = X[:, T_Q], X[:, T_OMEGA]
        out[:, F_XQ] = X[:, T_XL] - l * q
        out[:, F_VQ] = X[:, T_VL] - l * np.cross(w, q)
        out[:, F_Q] = q
        out[:, F_OMEGA] = w
    else:
        d = X[:, S_XL] - X[:, S_XQ]
        r = np.linalg.norm(d, axis=1, keepdims=True)
        q = d / r
        out[:, F_XQ] = X[:, S_XQ]
        out[:, F_VQ] = X[:, S_VQ]
        out[:, F_Q] = q
        out[:, F_OMEGA] = np.cross(q, X[:, S_VL] - X[:, S_VQ]) / r
    return out


# ============================================================================ evaluation
class _Buffered:
    """Low-overhead evaluation of a dense casadi Function through ``Function.buffer()``.

    A plain call converts every numpy argument to a DM (~10 us each); the buffer API binds
    preallocated numpy arrays once, so an evaluation of the RK4 step costs ~5 us.
    """

    def __init__(self, f: ca.Function):
        self.f = f
        self.ins = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        dense = all(f.nnz_in(i) == f.numel_in(i) for i in range(f.n_in())) and \
            all(f.nnz_out(i) == f.numel_out(i) for i in range(f.n_out()))
        self._buf = None
        if dense:
            try:
                self._buf, self._eval = f.buffer()
                for i, a in enumerate(self.ins):
                    self._buf.set_arg(i, memoryview(a))
                for i, a in enumerate(self.outs):
                    self._buf.set_res(i, memoryview(a))
            except Exception:  # pragma: no cover - casadi build without the buffer API
                self._buf = None

    def __call__(self, *args):
        if self._buf is None:  # pragma: no cover - same column-major convention as the buffers
            dm = [ca.DM(np.reshape(np.ravel(v), self.f.size_in(i), order="F"))
                  for i, v in enumerate(args)]
            return [np.asarray(ca.densify(o), dtype=float).ravel(order="F")
                    for o in self.f(*dm)]
        for a, v in zip(self.ins, args, strict=True):
            a[:] = np.ravel(v)
        self._eval()
        return [o.copy() for o in self.outs]


#: Public name of :class:`_Buffered` (used by other engines, e.g. slung's MuJoCo loop).
BufferedFunction = _Buffered
