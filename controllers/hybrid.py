r"""Hybrid controller: load position control (Prop. 3) with a taut cable, quadrotor position
control (Lee et al. 2010) with a slack cable (Remark 5).

The law switches on the simulator's mode flag ``taut`` (1.0/0.0): with the cable taut it is
:class:`~controllers.load_position.LoadPositionController`; with the cable slack it is
:class:`~controllers.quad_position.QuadPositionController` tracking the nominal quadrotor
trajectory :math:`x_Q^d = x_L^d - l q^d` of the same reference. Both are branches of ONE SX
Function (``if_else`` on ``taut``).
"""

from __future__ import annotations

import casadi as ca

from dynamics.params import VehicleParams

from .core import GeometricController
from .gains import (
    AttitudeGains,
    ControllerOptions,
    LoadAttitudeGains,
    LoadPositionGains,
    QuadPositionGains,
)
from .load_position import LoadPositionController
from .quad_position import QuadPositionController

__all__ = ["HybridController"]


class HybridController(GeometricController):
    """Load position control when taut, quadrotor position control when slack.

    Parameters
    ----------
    params : VehicleParams
        The controller's (nominal) vehicle model.
    reference : FlatReference
    position_gains : LoadPositionGains, optional
    load_gains : LoadAttitudeGains, optional
    attitude_gains : AttitudeGains, optional
    quad_gains : QuadPositionGains, optional
        Gains of the slack-mode quadrotor position controller.
    options : ControllerOptions, optional
        Shared by both branches.

    Notes
    -----
    The monitor reports ``Psi_R`` against the active branch's ``R_c``, and ``Psi_q``,
    ``e_x``, ``e_v`` of the load-position branch (the load errors) in both modes.
    """

    def __init__(self, params: VehicleParams, reference,
                 position_gains: LoadPositionGains | None = None,
                 load_gains: LoadAttitudeGains | None = None,
                 attitude_gains: AttitudeGains | None = None,
                 quad_gains: QuadPositionGains | None = None,
                 options: ControllerOptions | None = None):
        super().__init__(params, reference, options or ControllerOptions())
        self.taut_controller = LoadPositionController(
            params, reference, position_gains, load_gains, attitude_gains, self.options)
        self.slack_controller = QuadPositionController(
            params, reference, quad_gains, attitude_gains, self.options)

    def _key(self):
        return self.taut_controller._key() + self.slack_controller._key()

    def _mode_law(self, s):
        u_t, m_t = self.taut_controller._mode_law(s)
        u_s, m_s = self.slack_controller._mode_law(s)
        taut = s["taut"] > 0.5
        u = ca.if_else(taut, u_t, u_s)
        # Psi_R, f_cmd, Omega_c, dOmega_c of the active branch; load errors of the taut one
        mon = [ca.if_else(taut, a, b) if k in (0, 4, 5, 6) else a
               for k, (a, b) in enumerate(zip(m_t, m_s, strict=True))]
        return u, mon
