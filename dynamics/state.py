"""State-vector layouts shared by the models, the simulator and the controllers.

All vectors are flat float arrays. ``R`` is stored **row-major** (``R_11, R_12,
R_13, R_21, ...``), the same order as the trajectory CSV, so
``R = x[IDX_R].reshape(3, 3)`` in numpy.

Taut-cable state :math:`X_n` (paper eqs. 5-10), 24 entries::

    x_L(0:3)  v_L(3:6)  q(6:9)  omega(9:12)  R(12:21)  Omega(21:24)

Slack-cable state :math:`X_z` (paper eqs. 12-14), 24 entries::

    x_L(0:3)  v_L(3:6)  x_Q(6:9)  v_Q(9:12)  R(12:21)  Omega(21:24)

Full state (what controllers receive, whatever the mode), 30 entries::

    x_L(0:3) v_L(3:6) x_Q(6:9) v_Q(9:12) q(12:15) omega(15:18) R(18:27) Omega(27:30)

In the slack mode ``q`` is the unit vector from quadrotor to load and
``omega = q x (v_L - v_Q) / |x_L - x_Q|`` (the rate of that direction).

Input ``u = (f, M_x, M_y, M_z)``: thrust in N along ``R e3`` and body moment in N m.
"""

from __future__ import annotations

import numpy as np

TAUT = "taut"
SLACK = "slack"
MODES = (TAUT, SLACK)

N_STATE = 24
N_FULL = 30
N_INPUT = 4

# taut layout
T_XL = slice(0, 3)
T_VL = slice(3, 6)
T_Q = slice(6, 9)
T_OMEGA = slice(9, 12)
# slack layout
S_XL = slice(0, 3)
S_VL = slice(3, 6)
S_XQ = slice(6, 9)
S_VQ = slice(9, 12)
# common to both
IDX_R = slice(12, 21)
IDX_OMEGA_BODY = slice(21, 24)
IDX_ATTITUDE = slice(12, 24)     # R and Omega together (the attitude block)
# full layout
F_XL = slice(0, 3)
F_VL = slice(3, 6)
F_XQ = slice(6, 9)
F_VQ = slice(9, 12)
F_Q = slice(12, 15)
F_OMEGA = slice(15, 18)
F_R = slice(18, 27)
F_OMEGA_BODY = slice(27, 30)
F_ATTITUDE = slice(18, 30)       # R and Omega together (the attitude block)


def taut_state(x_L, v_L, q, omega, R, Omega) -> np.ndarray:
    """Pack a taut-mode state vector (``R`` as a 3x3 matrix)."""
    return np.concatenate([np.ravel(x_L), np.ravel(v_L), np.ravel(q), np.ravel(omega),
                           np.asarray(R, dtype=float).reshape(9), np.ravel(Omega)]).astype(float)


def slack_state(x_L, v_L, x_Q, v_Q, R, Omega) -> np.ndarray:
    """Pack a slack-mode state vector (``R`` as a 3x3 matrix)."""
    return np.concatenate([np.ravel(x_L), np.ravel(v_L), np.ravel(x_Q), np.ravel(v_Q),
                           np.asarray(R, dtype=float).reshape(9), np.ravel(Omega)]).astype(float)


def full_from_taut(x: np.ndarray, cable_length: float) -> np.ndarray:
    """Full 30-state from a taut state: ``x_Q = x_L - l q``, ``v_Q = v_L - l omega x q``."""
    x = np.asarray(x, dtype=float)
    xL, vL, q, w = x[T_XL], x[T_VL], x[T_Q], x[T_OMEGA]
    xQ = xL - cable_length * q
    vQ = vL - cable_length * np.cross(w, q)
    return np.concatenate([xL, vL, xQ, vQ, q, w, x[IDX_R], x[IDX_OMEGA_BODY]])


def full_from_slack(x: np.ndarray) -> np.ndarray:
    """Full 30-state from a slack state (``q`` = direction quadrotor -> load)."""
    x = np.asarray(x, dtype=float)
    xL, vL, xQ, vQ = x[S_XL], x[S_VL], x[S_XQ], x[S_VQ]
    d = xL - xQ
    r = float(np.linalg.norm(d))
    q = d / r
    w = np.cross(q, vL - vQ) / r
    return np.concatenate([xL, vL, xQ, vQ, q, w, x[IDX_R], x[IDX_OMEGA_BODY]])


def full_state(x: np.ndarray, mode: str, cable_length: float) -> np.ndarray:
    """Full 30-state from a mode's native state."""
    if mode == TAUT:
        return full_from_taut(x, cable_length)
    if mode == SLACK:
        return full_from_slack(x)
    raise ValueError(f"unknown mode {mode!r}; allowed: {', '.join(MODES)}")
