r"""Quadrotor position controller of Lee, Leok, McClamroch (2010) (the paper's [6]).

Used while the cable is slack (Remark 5); it tracks the nominal quadrotor trajectory
:math:`x_Q^d(t)` of the reference (flatness map, eq. 1):

.. math::
    F = -k_x e_x - k_v e_v + m_Q g e_3 + m_Q \ddot x_Q^d, \quad b_{3c} = F/\|F\|,
    \quad f = F\cdot Re_3,

:math:`R_c` from :math:`b_{3c}` and :math:`b_{1d}`, :math:`M` from (21), with
:math:`e_x = x_Q - x_Q^d`, :math:`e_v = v_Q - v_Q^d`. It reads the slack-layout state
(``x_Q``, ``v_Q``), available in the full state in both modes.
"""

from __future__ import annotations

import casadi as ca

from dynamics.params import VehicleParams
from dynamics.state import SLACK

from .core import E3, GeometricController, limit_position_error, rot, thrust_vector_law
from .errors_so3_s2 import psi_q, psi_R
from .gains import AttitudeGains, ControllerOptions, QuadPositionGains

__all__ = ["QuadPositionController"]


class QuadPositionController(GeometricController):
    """Track the nominal quadrotor position :math:`x_Q^d` (Lee et al. 2010).

    Parameters
    ----------
    params : VehicleParams
    reference : FlatReference
    position_gains : QuadPositionGains, optional
    attitude_gains : AttitudeGains, optional
    options : ControllerOptions, optional
    """

    MODEL = SLACK

    def __init__(self, params: VehicleParams, reference,
                 position_gains: QuadPositionGains | None = None,
                 attitude_gains: AttitudeGains | None = None,
                 options: ControllerOptions | None = None):
        super().__init__(params, reference, options or ControllerOptions())
        self.position_gains = position_gains or QuadPositionGains()
        self.attitude_gains = attitude_gains or AttitudeGains()

    def _key(self):
        return (self.position_gains, self.attitude_gains, self.options)

    def _exprs(self, xs, s, jet):
        nom = s["nom"]
        mQ, g = s["mQ"], s["g"]
        xL, xQ, vQ = xs[0:3], xs[6:9], xs[9:12]
        R, Om = rot(xs), xs[21:24]
        ex = xQ - nom["xQ"]
        ev = vQ - nom["vQ"]
        kx, kv = self.position_gains.k_x, self.position_gains.k_v
        F = -kx * limit_position_error(ex, self.options) - kv * ev + mQ * g * E3 + mQ * nom["aQ"]
        f, M, Rc, Om_c, dOm_c = thrust_vector_law(F, s["P"][0], R, Om, s["J"], self.attitude_gains,
                                           jet=jet, Om_nom=nom["Omega"],
                                           dOm_nom=nom["dOmega"],
                                           width=self.options.blend_width)
        d = xL - xQ
        q = d / ca.norm_2(d)
        return {"f": f, "M": M, "F": F, "Om_c": Om_c, "dOm_c": dOm_c,
                "Psi_R": psi_R(R, Rc), "Psi_q": psi_q(q, nom["q"]),
                "e_x": ex, "e_v": ev}
