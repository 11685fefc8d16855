"""The collocated system: state layout, quaternion helpers, dynamics and path quantities.

The collocated state ``y`` (23) is the taut state of :mod:`dynamics.state` with the attitude as
a unit quaternion, augmented with the thrust and the moment (see :mod:`planner.collocation`)::

    y = [x_L (3), v_L (3), q (3), omega (3), quat (4, Hamilton w,x,y,z), Omega (3), f, M (3)]

The physics is not written again here: eqs. 5-8 and 10 and the tension of eq. 6 are
:func:`dynamics.models.taut_dynamics` and :func:`dynamics.models.taut_tension` evaluated on the
taut state with ``R = R(quat)`` (also for the sampled outputs, :func:`_outputs_function`),
``x_Q = x_L - l q`` is the taut-to-full map of :mod:`dynamics.models`, the layout slices are
those of :mod:`dynamics.state` and the obstacle distance is
:func:`dynamics.geometry.segment_distance_sq_ca`.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from dynamics.models import _row_major, _taut_quad, taut_dynamics, taut_tension
from dynamics.so3 import vee
from dynamics.state import IDX_OMEGA_BODY, IDX_R, T_OMEGA, T_Q, T_VL, T_XL

__all__ = ["NX", "NV", "quat_to_rot_ca", "collocation_dynamics"]

# ------------------------------------------------------------------------ layout -------------
NX = 23
NV = 4
I_XL = T_XL          # x_L, v_L, q, omega: the taut layout of dynamics.state
I_VL = T_VL
I_Q = T_Q
I_W = T_OMEGA
I_QUAT = slice(12, 16)
I_OM = slice(16, 19)
I_F = 19
I_M = slice(20, 23)


# ------------------------------------------------------------------ quaternions -------------

def quat_to_rot_ca(qt):
    """Rotation matrix (body to world) of a Hamilton quaternion ``(w, x, y, z)``, any norm > 0.

    Homogeneous form ``R = (...)/|quat|^2``: an exact rotation for every non-zero quaternion.
    """
    w, x, y, z = qt[0], qt[1], qt[2], qt[3]
    n = w * w + x * x + y * y + z * z
    return ca.vertcat(
        ca.horzcat(w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z),
    ) / n


def _rot_to_quat_np(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(N, 4)`` of rotations ``(N, 3, 3)`` (Shepperd), sign-continuous in N."""
    R = np.asarray(R, dtype=float)
    n = R.shape[0]
    out = np.empty((n, 4))
    tr = np.trace(R, axis1=1, axis2=2)
    cand = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    for i in range(n):
        r = R[i]
        if k[i] == 0:
            w = 0.5 * math.sqrt(max(1.0 + tr[i], 0.0))
            out[i, 0] = w
            out[i, 1:] = vee(r) / (2 * w)          # (r_32 - r_23, ...) / (4 w)
        else:
            a = k[i] - 1
            b, c = (a + 1) % 3, (a + 2) % 3
            x = 0.5 * math.sqrt(max(1.0 + r[a, a] - r[b, b] - r[c, c], 0.0))
            v = np.empty(4)
            v[0] = (r[c, b] - r[b, c]) / (4 * x)
            v[1 + a] = x
            v[1 + b] = (r[b, a] + r[a, b]) / (4 * x)
            v[1 + c] = (r[c, a] + r[a, c]) / (4 * x)
            out[i] = v
        if i and np.dot(out[i], out[i - 1]) < 0:
            out[i] = -out[i]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _yaw_quat(psi: float) -> np.ndarray:
    """Quaternion of the rotation by ``psi`` (rad) about ``e3``."""
    return np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])


# ------------------------------------------------------------------ taut state ---------------

def _taut_state(y):
    """Taut layout (24) of :mod:`dynamics.state` from the collocated state ``y`` (23)."""
    R = quat_to_rot_ca(y[I_QUAT])
    return ca.vertcat(y[I_XL.start:I_W.stop], _row_major(R), y[I_OM])


def _taut_input(y):
    """Input ``u = (f, M)`` of :mod:`dynamics.models` from the collocated state ``y``."""
    return ca.vertcat(y[I_F], y[I_M])


@functools.lru_cache(maxsize=None)
def _outputs_function() -> ca.Function:
    """Output quantities of one collocated state through the shared models.

    ``'collocation_outputs'``: ``(y[23], p[10]) -> (R[9] row-major, aL[3], T, xQ[3], vQ[3])``
    with ``R = R(quat)``, ``a_L`` of eq. 6 (:func:`dynamics.models.taut_dynamics`), the tension
    ``T`` of eq. 6 (:func:`dynamics.models.taut_tension`) and ``x_Q = x_L - l q``,
    ``v_Q = v_L - l omega x q``; ``q`` is used as given (normalise it first).
    """
    y = ca.SX.sym("y", NX)
    p = ca.SX.sym("p", 10)
    x24, u = _taut_state(y), _taut_input(y)
    xdot = taut_dynamics()(x24, u, p)
    xQ, vQ = _taut_quad(x24, p)
    return ca.Function("collocation_outputs", [y, p],
                       [x24[IDX_R], xdot[I_VL], taut_tension()(x24, u, p), xQ, vQ],
                       ["y", "p"], ["R", "aL", "T", "xQ", "vQ"])


def _outputs_np(y: np.ndarray, p: np.ndarray) -> dict:
    """:func:`_outputs_function` on states ``y`` (N, 23) with ``q`` normalised (numpy).

    Returns ``'q'`` (N, 3) the unit cable direction, ``'R'`` (N, 3, 3), ``'aL' 'xQ' 'vQ'``
    (N, 3) and ``'tension'`` (N,).
    """
    n = y.shape[0]
    y = y.copy()
    y[:, I_Q] /= np.linalg.norm(y[:, I_Q], axis=1, keepdims=True)
    if n == 0:
        out = [np.zeros((k, 0)) for k in (9, 3, 1, 3, 3)]
    else:
        out = [np.asarray(v) for v in _outputs_function()(y.T, p)]
    R, aL, T, xQ, vQ = (np.ascontiguousarray(v.T) for v in out)
    return {"q": y[:, I_Q], "R": R.reshape(n, 3, 3), "aL": aL, "tension": T.reshape(n),
            "xQ": xQ, "vQ": vQ}


# ------------------------------------------------------------------ symbolic model ----------

@functools.lru_cache(maxsize=None)
def collocation_dynamics() -> ca.Function:
    """Right-hand side of the collocated system.

    Returns
    -------
    casadi.Function
        ``'collocation_dynamics'``: ``(y[23], v[4], p[10]) -> (ydot[23])``.  Eqs. 5-8 and 10
        come from :func:`dynamics.models.taut_dynamics` with ``R = R(quat)`` and ``u = (f, M)``;
        ``quat' = quat (x) (0, Omega)/2`` replaces eq. 9; ``(f', M') = v``.
    """
    y = ca.SX.sym("y", NX)
    v = ca.SX.sym("v", NV)
    p = ca.SX.sym("p", 10)
    xdot = taut_dynamics()(_taut_state(y), _taut_input(y), p)
    w, x, yy, z = y[12], y[13], y[14], y[15]
    ox, oy, oz = y[16], y[17], y[18]
    dquat = 0.5 * ca.vertcat(-x * ox - yy * oy - z * oz,
                             w * ox + yy * oz - z * oy,
                             w * oy + z * ox - x * oz,
                             w * oz + x * oy - yy * ox)
    ydot = ca.vertcat(xdot[I_XL.start:I_W.stop], dquat, xdot[IDX_OMEGA_BODY], v)
    return ca.Function("collocation_dynamics", [y, v, p], [ydot], ["y", "v", "p"], ["ydot"])


@functools.lru_cache(maxsize=32)
def _path_function(rows: tuple) -> ca.Function:
    """Path-constraint rows at one point: ``(y, p, lp) -> g``, the limits table's NLP rows.

    The quantities of :mod:`planner.limits` come from the collocation state: ``f`` and ``M``
    are states, ``T`` is eq. 6, ``R = R(quat)``, ``x_Q = x_L - l q`` (eq. 1); ``lp`` holds the
    rows' parameters (:func:`planner.limits.row_parameters`).
    """
    from planner.limits import n_parameters, nlp_rows

    y = ca.SX.sym("y", NX)
    p = ca.SX.sym("p", 10)
    lp = ca.SX.sym("lp", max(n_parameters(rows), 1))
    x24 = _taut_state(y)
    xQ, _ = _taut_quad(x24, p)                                          # x_Q = x_L - l q
    Q = {"f": y[I_F], "M": y[I_M], "tension": taut_tension()(x24, _taut_input(y), p),  # eq. 6
         "R": x24[IDX_R], "q": y[I_Q], "Omega": y[I_OM], "vL": y[I_VL], "xL": y[I_XL],
         "xQ": xQ}
    g = ca.vertcat(*nlp_rows(Q, lp, p, rows))
    return ca.Function("collocation_path", [y, p, lp], [g], ["y", "p", "lp"], ["g"])
