r"""Boundary conditions of the load path: what "at rest" and "a given velocity" pin.

The one source of truth for the start/goal rows of every planner that works on the flat
outputs (the global NLP :mod:`planner.nlp`, the per-segment NLP :mod:`planner.segnlp`, their
bounds and the guesses/projections in :mod:`planner.solve` and :mod:`planner.segsolve`) and for
the yaw stage (:mod:`planner.yaw`).

A waypoint at rest fixes the *state* of the vehicle, and through the flatness map (paper
Section III, :mod:`dynamics.flatness`) the state is a function of the flat outputs and a finite
number of their derivatives:

* load velocity :math:`v_L = \dot x_L`: order 1;
* cable direction :math:`q = -(\ddot x_L + g e_3)/\|\ddot x_L + g e_3\|` (from
  :math:`T q = -m_L(\ddot x_L + g e_3)`, eq. 6): order 2;
* cable rate :math:`\omega = q \times \dot q` (eq. 7): order 3;
* attitude :math:`R`: :math:`b_3` along :math:`f R e_3 = m_Q(\ddot x_Q + g e_3) - T q` with
  :math:`\ddot x_Q = \ddot x_L - l \ddot q` (eq. 1), :math:`b_1` from :math:`\psi`: order 4;
* body rate :math:`\hat\Omega = R^T \dot R` (eq. 9), with :math:`\dot\psi`: order 5.

The moment :math:`M = J\dot\Omega + \Omega\times J\Omega` (eq. 10) needs order 6 (and
:math:`\ddot\psi`). It is an *input*, not state: it may step at a rest end, so order 6 is left
free there. A rest end therefore pins :math:`x_L^{(k)}` for :math:`k = 0..5` only:
the position, and :math:`x_L^{(1..5)} = 0`; then the load hangs still
(:math:`q = -e_3`, :math:`\omega = 0`), the quadrotor hovers above it (:math:`R e_3 = e_3`,
:math:`\Omega = 0`, thrust :math:`f = (m_Q + m_L) g`).

A start or goal with a given velocity keeps the same rows with :math:`\dot x_L` = the given
velocity (steady flight: no acceleration, jerk, snap or crackle at the end). An interior
waypoint pins its position and, when given, its velocity (:data:`WAYPOINT_ORDERS`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["STATE_ORDER", "END_ORDERS", "N_END_ROWS", "WAYPOINT_ORDERS", "YAW_STATE_ORDER",
           "YAW_END_ORDERS", "YAW_ROW_ORDERS", "end_values"]

#: Highest derivative of the load position x_L that the vehicle state (x_L, v_L, q, omega,
#: R, Omega) depends on through the flatness map: the body rate Omega needs x_L^(5) (see the
#: module docstring; x_L^(6) enters only the moment M, an input).
STATE_ORDER = 5

#: Derivative orders of x_L pinned at the start and at the goal (position + 1..STATE_ORDER).
END_ORDERS = tuple(range(STATE_ORDER + 1))

#: Rows per side (start or goal) of the boundary conditions.
N_END_ROWS = len(END_ORDERS)

#: Derivative orders of x_L an interior waypoint may pin: the position always, the velocity
#: when the waypoint gives one.
WAYPOINT_ORDERS = (0, 1)

#: Highest derivative of the yaw psi in the state: Omega needs psi' (eq. 9), M needs psi''.
YAW_STATE_ORDER = 1

#: Derivative orders of psi pinned to zero at a rest end by the yaw stage (psi itself is set
#: by the waypoint's yaw or by the profile).
YAW_END_ORDERS = tuple(range(1, YAW_STATE_ORDER + 1))

#: Derivative orders of psi in the end rows of a planner that plans the yaw jointly with the
#: load (psi itself, free or the given yaw, and the yaw state): psi'' (the yaw moment) is free.
YAW_ROW_ORDERS = (0,) + YAW_END_ORDERS


def end_values(position, velocity=None, T: float = 1.0) -> np.ndarray:
    r"""Values of the pinned derivatives at a start or goal, one row per :data:`END_ORDERS`.

    Parameters
    ----------
    position : array_like (3,)
        Load position (m).
    velocity : array_like (3,) or None
        Given load velocity (m/s); ``None`` means at rest.
    T : float
        Time scale (s) of the derivative: row ``k`` is :math:`T^k x_L^{(k)}`, the ``k``-th
        derivative with respect to the normalised time :math:`\tau = t / T`; ``T = 1`` gives
        the physical derivatives (SI units).

    Returns
    -------
    ndarray (N_END_ROWS, 3)
        Row 0 the position, row 1 the velocity (zero at rest), rows 2..5 zero.
    """
    out = np.zeros((N_END_ROWS, 3))
    out[0] = np.asarray(position, dtype=float).reshape(3)
    if velocity is not None:
        out[1] = np.asarray(velocity, dtype=float).reshape(3) * T
    return out
