r"""Configuration error functions on SO(3), S^2 and R^3 (paper Section IV, eqs. 15-20).

All functions work on casadi ``SX``/``MX``/``DM`` expressions (3-vectors are 3x1 column
vectors, rotations 3x3 matrices); cached named ``casadi.Function`` wrappers give numpy access.

SO(3) (quadrotor attitude), with the configuration error
:math:`\Psi_R = \tfrac12 \operatorname{tr}(I - R_d^T R)` (in [0, 2]):

.. math::
    e_R = \tfrac12 (R_d^T R - R^T R_d)^\vee \quad (15), \qquad
    e_\Omega = \Omega - R^T R_d \Omega_d \quad (16)

S^2 (load attitude, the cable direction), with :math:`\Psi_q = 1 - q_d^T q` (in [0, 2]):

.. math::
    e_q = \hat q^2 q_d \quad (17), \qquad
    e_{\dot q} = \dot q - (q_d \times \dot q_d) \times q \quad (18)

R^3: :math:`e_x = x - x_d` (19), :math:`e_v = v - v_d` (20).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from dynamics.so3 import hat_ca

__all__ = [
    "hat", "vee", "psi_R", "e_R", "e_Omega", "psi_q", "e_q", "e_dq",
    "so3_error_function", "s2_error_function",
]


def hat(w):
    """Hat map, :math:`\\hat w y = w \\times y` (casadi)."""
    return hat_ca(w)


def vee(S):
    """Inverse hat map of the skew part of a 3x3 casadi matrix."""
    return 0.5 * ca.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1])


def psi_R(R, Rd):
    """:math:`\\Psi_R = \\tfrac12 \\operatorname{tr}(I - R_d^T R)`, dimensionless in [0, 2]."""
    return 0.5 * (3.0 - ca.trace(ca.mtimes(Rd.T, R)))


def e_R(R, Rd):
    """Attitude error vector, eq. (15): :math:`\\tfrac12 (R_d^T R - R^T R_d)^\\vee`."""
    E = ca.mtimes(Rd.T, R)
    return 0.5 * ca.vertcat(E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1])


def e_Omega(R, Omega, Rd, Omega_d):
    """Angular-velocity error, eq. (16): :math:`\\Omega - R^T R_d \\Omega_d` (rad/s, body)."""
    return Omega - ca.mtimes(R.T, ca.mtimes(Rd, Omega_d))


def psi_q(q, qd):
    """:math:`\\Psi_q = 1 - q_d^T q`, dimensionless in [0, 2]."""
    return 1.0 - ca.dot(qd, q)


def e_q(q, qd):
    """Load-attitude error, eq. (17): :math:`\\hat q^2 q_d = (q \\cdot q_d) q - q_d`."""
    return ca.cross(q, ca.cross(q, qd))


def e_dq(q, dq, qd, dqd):
    """Load-attitude rate error, eq. (18): :math:`\\dot q - (q_d \\times \\dot q_d) \\times q`."""
    return dq - ca.cross(ca.cross(qd, dqd), q)


@lru_cache(maxsize=None)
def so3_error_function() -> ca.Function:
    """``'so3_errors'``: ``(R[9 row-major], Omega[3], Rd[9 row-major], Omega_d[3])
    -> (Psi_R, e_R[3], e_Omega[3])``, eqs. (15)-(16)."""
    r = ca.SX.sym("R", 9)
    rd = ca.SX.sym("Rd", 9)
    Om = ca.SX.sym("Omega", 3)
    Omd = ca.SX.sym("Omega_d", 3)
    R = ca.reshape(r, 3, 3).T
    Rd = ca.reshape(rd, 3, 3).T
    return ca.Function("so3_errors", [r, Om, rd, Omd],
                       [psi_R(R, Rd), e_R(R, Rd), e_Omega(R, Om, Rd, Omd)],
                       ["R", "Omega", "Rd", "Omega_d"], ["Psi_R", "e_R", "e_Omega"])


@lru_cache(maxsize=None)
def s2_error_function() -> ca.Function:
    """``'s2_errors'``: ``(q[3], dq[3], qd[3], dqd[3]) -> (Psi_q, e_q[3], e_dq[3])``,
    eqs. (17)-(18)."""
    q, dq, qd, dqd = (ca.SX.sym(n, 3) for n in ("q", "dq", "qd", "dqd"))
    return ca.Function("s2_errors", [q, dq, qd, dqd],
                       [psi_q(q, qd), e_q(q, qd), e_dq(q, dq, qd, dqd)],
                       ["q", "dq", "qd", "dqd"], ["Psi_q", "e_q", "e_dq"])
