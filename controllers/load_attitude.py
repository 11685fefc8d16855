r"""Load attitude controlled flight mode, Proposition 2, eqs. (25)-(32), cascaded onto (21).

The desired cable direction :math:`q_d(t)` (with :math:`\dot q_d, \ddot q_d`) is the nominal
one of a flat reference. The commanded force

.. math::
    F = F_n - F_{pd} - F_{ff}, \quad F_n = -(q_d\cdot q) q \ (28), \quad
    F_{pd} = -k_q e_q - k_\omega e_{\dot q} \ (29),

    F_{ff} = m_Q l \langle q, q_d\times\dot q_d\rangle (q\times\dot q)
             + m_Q l (q_d \times \ddot q_d)\times q \ (30)

sets the thrust axis :math:`b_{3c} = F/\|F\|` (26), :math:`R_c` (25, 31), the thrust
:math:`f = F\cdot Re_3` (32) and the moment (21) with :math:`R_c, \Omega_c`.
"""

from __future__ import annotations

import casadi as ca

from dynamics.params import VehicleParams

from .core import GeometricController, blend_weight, load_attitude_force, rot, thrust_vector_law
from .errors_so3_s2 import psi_q, psi_R
from .gains import AttitudeGains, ControllerOptions, LoadAttitudeGains

__all__ = ["LoadAttitudeController"]


class LoadAttitudeController(GeometricController):
    """Track the nominal cable direction of a flat reference (Prop. 2).

    Parameters
    ----------
    params : VehicleParams
    reference : FlatReference
        Source of :math:`q_d, \\dot q_d, \\ddot q_d` and yaw.
    load_gains : LoadAttitudeGains, optional
    attitude_gains : AttitudeGains, optional
    options : ControllerOptions, optional
        ``derivatives`` selects nominal or computed :math:`\\Omega_c, \\dot\\Omega_c`;
        ``normal_force`` selects eq. (28) or ``F_n = -c q`` (Remark 6).
    """

    def __init__(self, params: VehicleParams, reference,
                 load_gains: LoadAttitudeGains | None = None,
                 attitude_gains: AttitudeGains | None = None,
                 options: ControllerOptions | None = None):
        super().__init__(params, reference, options or ControllerOptions())
        self.load_gains = load_gains or LoadAttitudeGains()
        self.attitude_gains = attitude_gains or AttitudeGains()

    def _key(self):
        return (self.load_gains, self.attitude_gains, self.options)

    def _exprs(self, xs, s, jet):
        nom = s["nom"]
        q, w = xs[6:9], xs[9:12]
        R, Om = rot(xs), xs[21:24]
        dq = ca.cross(w, q)
        qd, dqd, ddqd = nom["q"], nom["dq"], nom["ddq"]
        c = self.options.normal_force
        Fn = -ca.dot(qd, q) * q if c is None else -c * q
        F = load_attitude_force(q, dq, qd, dqd, ddqd, Fn, self.load_gains, s["mQ"], s["l"])
        f, M, Rc, Om_c, dOm_c = thrust_vector_law(F, s["P"][0], R, Om, s["J"], self.attitude_gains,
                                           jet=jet, Om_nom=nom["Omega"],
                                           dOm_nom=nom["dOmega"],
                                           weight=blend_weight(psi_q(q, qd),
                                                               self.options.blend_width),
                                           width=self.options.blend_width)
        return {"f": f, "M": M, "F": F, "Om_c": Om_c, "dOm_c": dOm_c,
                "Psi_R": psi_R(R, Rc), "Psi_q": psi_q(q, qd),
                "e_x": xs[0:3] - nom["xL"], "e_v": xs[3:6] - nom["vL"]}
