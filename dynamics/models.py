"""Hybrid dynamics of the quadrotor with a cable-suspended load (paper Section II).

Every model is a named SX :class:`casadi.Function`, built once (``functools.lru_cache``) and
taking the vehicle parameters as an *input* ``p`` (10x1, :func:`params_vector`), so one Function
serves every vehicle::

    p = (m_Q, m_L, l, g, J11, J12, J13, J22, J23, J33)

State layouts are those of :mod:`dynamics.state` (taut 24, slack 24, full 30); ``R`` is stored
row-major; ``u = (f, M_x, M_y, M_z)``.

Taut cable, :math:`X_n` on :math:`SE(3) \\times TS^2` (eqs. 5-10)::

    x_L' = v_L                                                        (5)
    (m_Q + m_L)(v_L' + g e3) = (q . f R e3 - m_Q l (q' . q')) q        (6)
    q' = omega x q                                                    (7)
    m_Q l omega' = -q x f R e3                                        (8)
    R' = R hat(Omega)                                                 (9)
    J Omega' + Omega x J Omega = M                                    (10)

Slack cable, :math:`X_z` (eqs. 12-14): the load is ballistic, the quadrotor is a free rigid body.

Hybrid transitions (paper Section II-C): taut -> slack when the tension ``T`` reaches 0
(identity map, :func:`taut_to_slack`); slack -> taut when ``|x_Q - x_L|`` reaches ``l`` while
increasing (inelastic impulse along the cable, :func:`retaut_reset`).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .errors import InvalidInputError
from .params import VehicleParams
from .so3 import hat_ca
from .state import (
    F_OMEGA,
    F_Q,
    F_VL,
    F_VQ,
    F_XL,
    F_XQ,
    IDX_OMEGA_BODY,
    IDX_R,
    N_INPUT,
    N_STATE,
    S_VL,
    S_VQ,
    S_XL,
    S_XQ,
    full_from_taut,
)

__all__ = [
    "N_PARAMS", "PARAM_NAMES", "params_vector", "unpack_params",
    "taut_dynamics", "taut_tension", "slack_dynamics", "slack_guard",
    "taut_energy", "slack_energy", "taut_input_power", "slack_input_power",
    "energy", "input_power", "retaut_reset", "retaut_reset_function", "taut_to_slack",
    "slack_from_full", "taut_from_full",
]

#: Names of the entries of the parameter vector ``p``.
PARAM_NAMES = ("m_Q", "m_L", "l", "g", "J11", "J12", "J13", "J22", "J23", "J33")
N_PARAMS = len(PARAM_NAMES)

_E3 = ca.DM([0.0, 0.0, 1.0])


def params_vector(params: VehicleParams) -> np.ndarray:
    """The 10-vector ``p = (m_Q, m_L, l, g, J11, J12, J13, J22, J23, J33)`` of a vehicle.

    Parameters
    ----------
    params : VehicleParams
        The vehicle (masses in kg, length in m, g in m/s^2, inertia in kg m^2).

    Returns
    -------
    ndarray, shape (10,)
    """
    if not isinstance(params, VehicleParams):
        raise InvalidInputError(
            f"params must be a VehicleParams, got {type(params).__name__}")
    J = params.inertia
    return np.array([params.quad_mass, params.load_mass, params.cable_length, params.gravity,
                     J[0, 0], J[0, 1], J[0, 2], J[1, 1], J[1, 2], J[2, 2]], dtype=float)


def unpack_params(p):
    """Split a casadi/numpy parameter vector into ``(m_Q, m_L, l, g, J)`` (``J`` 3x3 symmetric)."""
    mQ, mL, l, g = p[0], p[1], p[2], p[3]
    J = ca.vertcat(ca.horzcat(p[4], p[5], p[6]),
                   ca.horzcat(p[5], p[7], p[8]),
                   ca.horzcat(p[6], p[8], p[9]))
    return mQ, mL, l, g, J


def _rot(x):
    """3x3 rotation from the row-major entries ``x[12:21]`` of a (taut or slack) state."""
    r = x[IDX_R.start:IDX_R.stop]
    return ca.vertcat(ca.horzcat(r[0], r[1], r[2]),
                      ca.horzcat(r[3], r[4], r[5]),
                      ca.horzcat(r[6], r[7], r[8]))


def _row_major(M):
    return ca.vertcat(M[0, 0], M[0, 1], M[0, 2], M[1, 0], M[1, 1], M[1, 2],
                      M[2, 0], M[2, 1], M[2, 2])


def _attitude_rates(R, Om, M, J):
    """Eqs. (9)-(10): ``R' = R hat(Omega)``, ``Omega' = J^{-1}(M - Omega x J Omega)``."""
    Rdot = ca.mtimes(R, hat_ca(Om))
    Omdot = ca.solve(J, M - ca.cross(Om, ca.mtimes(J, Om)))
    return _row_major(Rdot), Omdot


def _symbols():
    x = ca.SX.sym("x", N_STATE)
    u = ca.SX.sym("u", N_INPUT)
    p = ca.SX.sym("p", N_PARAMS)
    return x, u, p


def _build_taut(_sign_variant: float = 1.0) -> ca.Function:
    """Build the taut model (5)-(10).

    ``_sign_variant`` multiplies the ``m_Q l |q'|^2`` term of (6). It is a test hook only: the
    physical model is ``+1``; ``-1`` gives a deliberately wrong model whose energy balance fails.
    """
    x, u, p = _symbols()
    mQ, mL, l, g, J = unpack_params(p)
    vL, q, w = x[3:6], x[6:9], x[9:12]
    R, Om = _rot(x), x[21:24]
    f, M = u[0], u[1:4]
    F = f * ca.mtimes(R, _E3)                       # thrust in the world frame, N
    dq = ca.cross(w, q)                             # (7)
    aL = (ca.dot(q, F) - _sign_variant * mQ * l * ca.dot(dq, dq)) * q / (mQ + mL) - g * _E3  # (6)
    dw = -ca.cross(q, F) / (mQ * l)                 # (8)
    dR, dOm = _attitude_rates(R, Om, M, J)          # (9), (10)
    xdot = ca.vertcat(vL, aL, dq, dw, dR, dOm)
    name = "taut_dynamics" if _sign_variant == 1.0 else "taut_dynamics_variant"
    return ca.Function(name, [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])


@functools.lru_cache(maxsize=None)
def taut_dynamics() -> ca.Function:
    """Taut-cable dynamics, eqs. (5)-(10).

    Returns
    -------
    casadi.Function
        ``'taut_dynamics'``: ``(x[24], u[4], p[10]) -> (xdot[24])``, taut layout
        ``[x_L, v_L, q, omega, R (row-major), Omega]``; ``u = (f [N], M [N m])``.
        ``omega . q`` is conserved by (7)-(8) (``d/dt (omega . q) = 0``).
    """
    return _build_taut(1.0)


@functools.lru_cache(maxsize=None)
def taut_tension() -> ca.Function:
    """Signed cable tension implied by eq. (6).

    ``T = m_L / (m_Q + m_L) (m_Q l |q'|^2 - q . f R e3)`` in N, so that the load obeys
    ``m_L (a_L + g e3) = -T q``. At hover ``T = m_L g``. ``T < 0`` means the taut model would need
    the cable to push: that is the guard :math:`S_z` of the slack mode.

    Returns
    -------
    casadi.Function
        ``'taut_tension'``: ``(x[24], u[4], p[10]) -> (T)``.
    """
    x, u, p = _symbols()
    mQ, mL, l, _, _ = unpack_params(p)
    q, w, R = x[6:9], x[9:12], _rot(x)
    F = u[0] * ca.mtimes(R, _E3)
    dq = ca.cross(w, q)
    T = mL / (mQ + mL) * (mQ * l * ca.dot(dq, dq) - ca.dot(q, F))
    return ca.Function("taut_tension", [x, u, p], [T], ["x", "u", "p"], ["T"])


@functools.lru_cache(maxsize=None)
def slack_guard() -> ca.Function:
    """Guard :math:`S_n` of the slack mode: the cable re-tightens when ``gap`` reaches 0 while
    ``rate > 0``.

    Returns
    -------
    casadi.Function
        ``'slack_guard'``: ``(x[24], p[10]) -> (gap, rate)`` with ``gap = |x_L - x_Q| - l`` (m)
        and ``rate = d/dt |x_L - x_Q|`` (m/s), slack layout.
    """
    x = ca.SX.sym("x", N_STATE)
    p = ca.SX.sym("p", N_PARAMS)
    d = x[0:3] - x[6:9]
    r = ca.norm_2(d)
    rate = ca.dot(d, x[3:6] - x[9:12]) / r
    return ca.Function("slack_guard", [x, p], [r - p[2], rate], ["x", "p"], ["gap", "rate"])


@functools.lru_cache(maxsize=None)
def slack_dynamics() -> ca.Function:
    """Slack-cable dynamics, eqs. (12)-(14).

    ``m_L (v_L' + g e3) = 0`` (12), ``m_Q (v_Q' + g e3) = f R e3`` (13), attitude (9)-(10) (14).

    Returns
    -------
    casadi.Function
        ``'slack_dynamics'``: ``(x[24], u[4], p[10]) -> (xdot[24])``, slack layout
        ``[x_L, v_L, x_Q, v_Q, R (row-major), Omega]``.
    """
    x, u, p = _symbols()
    mQ, _, _, g, J = unpack_params(p)
    vL, vQ = x[3:6], x[9:12]
    R, Om = _rot(x), x[21:24]
    f, M = u[0], u[1:4]
    aL = -g * _E3                                               # (12)
    aQ = f * ca.mtimes(R, _E3) / mQ - g * _E3                   # (13)
    dR, dOm = _attitude_rates(R, Om, M, J)                      # (14)
    xdot = ca.vertcat(vL, aL, vQ, aQ, dR, dOm)
    return ca.Function("slack_dynamics", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])


def _energy_expr(xL, vL, xQ, vQ, Om, p):
    mQ, mL, _, g, J = unpack_params(p)
    kin = 0.5 * mQ * ca.dot(vQ, vQ) + 0.5 * mL * ca.dot(vL, vL) \
        + 0.5 * ca.dot(Om, ca.mtimes(J, Om))                                  # (2)
    pot = mQ * g * xQ[2] + mL * g * xL[2]                                     # (3)
    return kin + pot


def _taut_quad(x, p):
    l = p[2]
    xL, vL, q, w = x[0:3], x[3:6], x[6:9], x[9:12]
    return xL - l * q, vL - l * ca.cross(w, q)       # (1) and its derivative


@functools.lru_cache(maxsize=None)
def taut_energy() -> ca.Function:
    """Total mechanical energy (eqs. 2-3) of a taut state, J.

    ``E = 1/2 m_Q |v_Q|^2 + 1/2 m_L |v_L|^2 + 1/2 Omega . J Omega + m_Q g e3.x_Q + m_L g e3.x_L``
    with ``x_Q = x_L - l q``, ``v_Q = v_L - l omega x q``.

    Returns
    -------
    casadi.Function
        ``'taut_energy'``: ``(x[24], p[10]) -> (E)``.
    """
    x = ca.SX.sym("x", N_STATE)
    p = ca.SX.sym("p", N_PARAMS)
    xQ, vQ = _taut_quad(x, p)
    E = _energy_expr(x[0:3], x[3:6], xQ, vQ, x[21:24], p)
    return ca.Function("taut_energy", [x, p], [E], ["x", "p"], ["E"])


@functools.lru_cache(maxsize=None)
def slack_energy() -> ca.Function:
    """Total mechanical energy (eqs. 2-3) of a slack state, J.

    Returns ``'slack_energy'``: ``(x[24], p[10]) -> (E)``.
    """
    x = ca.SX.sym("x", N_STATE)
    p = ca.SX.sym("p", N_PARAMS)
    E = _energy_expr(x[0:3], x[3:6], x[6:9], x[9:12], x[21:24], p)
    return ca.Function("slack_energy", [x, p], [E], ["x", "p"], ["E"])


def _power_expr(R, vQ, Om, u):
    return u[0] * ca.dot(ca.mtimes(R, _E3), vQ) + ca.dot(u[1:4], Om)


@functools.lru_cache(maxsize=None)
def taut_input_power() -> ca.Function:
    """Power of the inputs in the taut mode, W: ``P = f R e3 . v_Q + M . Omega``.

    Along the taut dynamics ``dE/dt = P`` (the cable constraint does no work).

    Returns
    -------
    casadi.Function
        ``'taut_input_power'``: ``(x[24], u[4], p[10]) -> (P)``.
    """
    x, u, p = _symbols()
    _, vQ = _taut_quad(x, p)
    P = _power_expr(_rot(x), vQ, x[21:24], u)
    return ca.Function("taut_input_power", [x, u, p], [P], ["x", "u", "p"], ["P"])


@functools.lru_cache(maxsize=None)
def slack_input_power() -> ca.Function:
    """Power of the inputs in the slack mode, W: ``'slack_input_power'`` ``(x, u, p) -> P``."""
    x, u, p = _symbols()
    P = _power_expr(_rot(x), x[9:12], x[21:24], u)
    return ca.Function("slack_input_power", [x, u, p], [P], ["x", "u", "p"], ["P"])


def energy(mode: str) -> ca.Function:
    """The energy Function of a mode (``'taut'`` or ``'slack'``)."""
    if mode == "taut":
        return taut_energy()
    if mode == "slack":
        return slack_energy()
    raise InvalidInputError(f"unknown mode {mode!r}; allowed: taut, slack")


def input_power(mode: str) -> ca.Function:
    """The input-power Function of a mode (``'taut'`` or ``'slack'``)."""
    if mode == "taut":
        return taut_input_power()
    if mode == "slack":
        return slack_input_power()
    raise InvalidInputError(f"unknown mode {mode!r}; allowed: taut, slack")


# ----------------------------------------------------------------------------- transitions
def slack_from_full(full: np.ndarray) -> np.ndarray:
    """Slack 24-state ``[x_L, v_L, x_Q, v_Q, R, Omega]`` from a full 30-state."""
    full = np.asarray(full, dtype=float)
    return np.concatenate([full[F_XL], full[F_VL], full[F_XQ], full[F_VQ],
                           full[18:27], full[27:30]])


def taut_from_full(full: np.ndarray) -> np.ndarray:
    """Taut 24-state ``[x_L, v_L, q, omega, R, Omega]`` from a full 30-state."""
    full = np.asarray(full, dtype=float)
    return np.concatenate([full[F_XL], full[F_VL], full[F_Q], full[F_OMEGA],
                           full[18:27], full[27:30]])


def taut_to_slack(x_taut: np.ndarray, cable_length: float) -> np.ndarray:
    """Transition map :math:`\\Delta_{n \\to z}` (identity): the same physical state, slack layout.

    ``x_Q = x_L - l q`` and ``v_Q = v_L - l omega x q`` (via :func:`dynamics.state.full_from_taut`).
    """
    return slack_from_full(full_from_taut(x_taut, cable_length))


def retaut_reset(x_slack: np.ndarray, params) -> np.ndarray:
    """Transition map :math:`\\Delta_{z \\to n}`: inelastic re-tightening of the cable.

    The paper models the re-taut event as "an inelastic collision of two objects, that ensures
    :math:`\\dot x_Q^+ - \\dot x_L^+ = 0`". We read that as a perfectly inelastic impulse **along
    the cable only**: a cable can only pull along itself and transmits no tangential impulse, so
    only the relative velocity along ``q`` is removed, which is also what the taut mode requires
    (``d/dt |x_L - x_Q| = 0``); the tangential relative velocity is kept and becomes the cable
    angular velocity ``omega``. With

    ``q = (x_L - x_Q)/|x_L - x_Q|``, ``mu = m_Q m_L / (m_Q + m_L)``,
    ``P = mu (v_L - v_Q) . q`` (N s, > 0 when the bodies separate),

    ``v_L+ = v_L - P q / m_L``, ``v_Q+ = v_Q + P q / m_Q``, ``omega = q x (v_L+ - v_Q+) / l``.

    Consequences (checked in the tests): total linear momentum is conserved, the relative velocity
    along ``q`` vanishes, and the kinetic energy drops by ``1/2 mu ((v_L - v_Q) . q)^2 >= 0``.
    Positions, ``R`` and ``Omega`` are unchanged; the taut state keeps ``x_L`` and ``q`` (at the
    located event ``|x_L - x_Q| = l`` to root-finding accuracy, so ``x_Q = x_L - l q`` moves the
    quadrotor by at most that amount).

    Parameters
    ----------
    x_slack : ndarray (24,)
        Slack state ``[x_L, v_L, x_Q, v_Q, R, Omega]``.
    params : VehicleParams or ndarray (10,)
        Vehicle, or its parameter vector :func:`params_vector`.

    Returns
    -------
    ndarray (24,)
        Taut state ``[x_L, v_L+, q, omega, R, Omega]``.
    """
    p = params_vector(params) if isinstance(params, VehicleParams) else np.asarray(params, float)
    mQ, mL, l = float(p[0]), float(p[1]), float(p[2])
    x = np.asarray(x_slack, dtype=float)
    if x.shape != (N_STATE,):
        raise InvalidInputError(f"x_slack must have shape ({N_STATE},), got {x.shape}")
    xL, vL, xQ, vQ = x[S_XL], x[S_VL], x[S_XQ], x[S_VQ]
    d = xL - xQ
    r = float(np.linalg.norm(d))
    if not r > 0.0:
        raise InvalidInputError(
            "retaut_reset: load and quadrotor coincide, cable direction undefined")
    q = d / r
    mu = mQ * mL / (mQ + mL)
    P = mu * float(np.dot(vL - vQ, q))
    vLp = vL - P * q / mL
    vQp = vQ + P * q / mQ
    w = np.cross(q, vLp - vQp) / l
    return np.concatenate([xL, vLp, q, w, x[IDX_R], x[IDX_OMEGA_BODY]])


@functools.lru_cache(maxsize=None)
def retaut_reset_function() -> ca.Function:
    """casadi version of :func:`retaut_reset`.

    Returns ``'retaut_reset'``: ``(x_slack[24], p[10]) -> (x_taut[24])``.
    """
    x = ca.SX.sym("x", N_STATE)
    p = ca.SX.sym("p", N_PARAMS)
    mQ, mL, l = p[0], p[1], p[2]
    xL, vL, xQ, vQ = x[0:3], x[3:6], x[6:9], x[9:12]
    d = xL - xQ
    q = d / ca.norm_2(d)
    mu = mQ * mL / (mQ + mL)
    P = mu * ca.dot(vL - vQ, q)
    vLp = vL - P * q / mL
    vQp = vQ + P * q / mQ
    w = ca.cross(q, vLp - vQp) / l
    xt = ca.vertcat(xL, vLp, q, w, x[12:21], x[21:24])
    return ca.Function("retaut_reset", [x, p], [xt], ["x_slack", "p"], ["x_taut"])
