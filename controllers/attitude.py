r"""Quadrotor attitude controlled flight mode, Proposition 1, eq. (21).

The desired attitude :math:`R_d(t)`, rate :math:`\Omega_d` and :math:`\dot\Omega_d` are the
nominal values of a flat reference (flatness map); the thrust is the nominal thrust
:math:`f_d(t)` (open loop: this mode controls the attitude only). The moment

.. math::
    M = -\frac{k_R}{\epsilon^2} e_R - \frac{k_\Omega}{\epsilon} e_\Omega
        + \Omega \times J_Q \Omega - J_Q(\hat\Omega R^T R_d \Omega_d - R^T R_d \dot\Omega_d)

gives almost-global exponential stability of :math:`(e_R, e_\Omega) = 0` (the attitude
dynamics (10) are decoupled from the load).
"""

from __future__ import annotations

import casadi as ca

from dynamics.params import VehicleParams

from .core import GeometricController, attitude_moment, rot
from .errors_so3_s2 import psi_q, psi_R
from .gains import AttitudeGains, ControllerOptions

__all__ = ["AttitudeController"]


class AttitudeController(GeometricController):
    """Track the nominal attitude of a flat reference with eq. (21).

    Parameters
    ----------
    params : VehicleParams
        Controller's vehicle model.
    reference : FlatReference
        Source of :math:`R_d, \\Omega_d, \\dot\\Omega_d, f_d` (via the flatness map).
    gains : AttitudeGains, optional
    options : ControllerOptions, optional
        Only ``saturate``/``thrust_min``/``thrust_max`` matter (the desired rates are given).
    """

    def __init__(self, params: VehicleParams, reference, gains: AttitudeGains | None = None,
                 options: ControllerOptions | None = None):
        super().__init__(params, reference, options or ControllerOptions(derivatives="nominal"))
        self.gains = gains or AttitudeGains()

    def _key(self):
        return (self.gains, self.options.saturate, self.options.thrust_min,
                self.options.thrust_max)

    def _mode_law(self, s):
        # desired values are given: no command derivatives to compute
        from .core import saturate_thrust, taut_view
        xs = taut_view(s["x"])
        nom = s["nom"]
        R, Om = rot(xs), xs[21:24]
        M = attitude_moment(R, Om, nom["R"], nom["Omega"], nom["dOmega"], self.gains, s["J"])
        f = nom["f"]
        u = ca.vertcat(saturate_thrust(f, self.options), M)
        ex = xs[0:3] - nom["xL"]
        ev = xs[3:6] - nom["vL"]
        return u, [psi_R(R, nom["R"]), psi_q(xs[6:9], nom["q"]), ex, ev, f, nom["Omega"],
                   nom["dOmega"]]
