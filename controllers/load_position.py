r"""Load position controlled flight mode, Proposition 3, eqs. (36)-(38), cascaded as in Fig. 2.

.. math::
    A = -k_x e_x - k_v e_v + (m_Q + m_L)(\ddot x_L^d + g e_3) + m_Q l(\dot q\cdot\dot q) q
    \ (37), \qquad q_c = -A/\|A\| \ (36), \qquad F_n = (A\cdot q) q \ (38)

with :math:`e_x = x_L - x_L^d`, :math:`e_v = v_L - v_L^d`. The load attitude controller of
Prop. 2 then tracks :math:`q_c` (eqs. 27-31 with :math:`q_d := q_c`), and the attitude
controller (21) tracks :math:`R_c`; the thrust is :math:`f = F\cdot Re_3` (32).

Command derivatives :math:`\dot q_c, \ddot q_c, \Omega_c, \dot\Omega_c`:

The default ``q_command="load_force"`` points the cable command along the desired net force,
:math:`q_c = -A_x/\|A_x\|` with :math:`A_x = A - m_Q l (\dot q\cdot\dot q) q`, the direction
the flatness map gives (:math:`q \parallel -(\ddot x_L + g e_3)`). It equals (36) at
:math:`q = q_c` whenever :math:`\|A_x\| > m_Q l \|\dot q\|^2`; (36) itself
(``q_command="paper"``) flips to :math:`q_c = -q` when the cable rotates fast at low tension
(:math:`m_Q l \|\dot q\|^2 > (m_Q+m_L) T / m_L`, :math:`A` passes through 0), which
planned aggressive manoeuvres do. :math:`F_n = (A\cdot q) q` (38) keeps the full :math:`A`.

- ``derivatives="nominal"`` -- the nominal :math:`\dot q, \ddot q, \Omega, \dot\Omega` of the
  reference from the flatness map (the paper's simulation, which causes the double peaks of
  Fig. 6);
- ``derivatives="computed"`` -- time derivatives of the computed commands along the closed-loop
  model, symbolically (see :mod:`controllers.core`).
"""

from __future__ import annotations

import casadi as ca

from dynamics.params import VehicleParams

from .core import (
    E3,
    GeometricController,
    blend_weight,
    limit_position_error,
    load_attitude_force,
    rot,
    thrust_vector_law,
)
from .errors_so3_s2 import psi_q, psi_R
from .gains import AttitudeGains, ControllerOptions, LoadAttitudeGains, LoadPositionGains

__all__ = ["LoadPositionController"]


class LoadPositionController(GeometricController):
    """Track the load position of a flat reference (Prop. 3, Fig. 2).

    Parameters
    ----------
    params : VehicleParams
        The controller's (nominal) vehicle model.
    reference : FlatReference
    position_gains : LoadPositionGains, optional
    load_gains : LoadAttitudeGains, optional
    attitude_gains : AttitudeGains, optional
    options : ControllerOptions, optional
    """

    def __init__(self, params: VehicleParams, reference,
                 position_gains: LoadPositionGains | None = None,
                 load_gains: LoadAttitudeGains | None = None,
                 attitude_gains: AttitudeGains | None = None,
                 options: ControllerOptions | None = None):
        super().__init__(params, reference, options or ControllerOptions())
        self.position_gains = position_gains or LoadPositionGains()
        self.load_gains = load_gains or LoadAttitudeGains()
        self.attitude_gains = attitude_gains or AttitudeGains()

    def _key(self):
        return (self.position_gains, self.load_gains, self.attitude_gains, self.options)

    def _exprs(self, xs, s, jet):
        nom = s["nom"]
        mQ, mL, l, g = s["mQ"], s["mL"], s["l"], s["g"]
        xL, vL, q, w = xs[0:3], xs[3:6], xs[6:9], xs[9:12]
        R, Om = rot(xs), xs[21:24]
        dq = ca.cross(w, q)
        ex = xL - nom["xL"]
        ev = vL - nom["vL"]
        kx, kv = self.position_gains.k_x, self.position_gains.k_v
        exs = limit_position_error(ex, self.options)
        Ax = -kx * exs - kv * ev + (mQ + mL) * (nom["aL"] + g * E3)
        A = Ax + mQ * l * ca.dot(dq, dq) * q                                # (37)
        if self.options.q_command == "paper":
            qc = -A / ca.norm_2(A)                                          # (36)
        else:
            qc = -Ax / ca.norm_2(Ax)
        w = 1.0
        if jet is None:
            dqc, ddqc = nom["dq"], nom["ddq"]
        else:
            dqc = jet.D(qc)
            ddqc = jet.D(dqc)
            w = blend_weight(psi_q(q, qc), self.options.blend_width)
            dqc = w * dqc + (1 - w) * nom["dq"]
            ddqc = w * ddqc + (1 - w) * nom["ddq"]
        Fn = ca.dot(A, q) * q                                               # (38)
        F = load_attitude_force(q, dq, qc, dqc, ddqc, Fn, self.load_gains, mQ, l)
        f, M, Rc, Om_c, dOm_c = thrust_vector_law(F, s["P"][0], R, Om, s["J"], self.attitude_gains,
                                           jet=jet, Om_nom=nom["Omega"],
                                           dOm_nom=nom["dOmega"], weight=w,
                                           width=self.options.blend_width)
        return {"f": f, "M": M, "F": F, "Om_c": Om_c, "dOm_c": dOm_c,
                "Psi_R": psi_R(R, Rc), "Psi_q": psi_q(q, qc),
                "e_x": ex, "e_v": ev}
