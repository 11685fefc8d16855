"""Mission data shared by every refinement level of the collocation planner."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from dynamics.errors import InvalidInputError
from dynamics.models import params_vector

from ..solve import _yaw_values
from .model import I_F, I_M, I_OM, I_VL, I_W, I_XL, NX
from .options import CollocationOptions


@dataclass
class _Context:
    """Mission data shared by every refinement level (built by :func:`_context`).

    Attributes
    ----------
    mission, opts, lim
        The mission, the options and the resolved limits.
    p : ndarray (10,)
        Vehicle parameter vector (:func:`dynamics.models.params_vector`).
    P : ndarray (K, 3)
        Waypoint positions; ``seg_len`` (K-1,) the segment lengths.
    yaws : list of float
        Yaw at every waypoint.
    f_hover : float
        Hover thrust ``(m_Q + m_L) g``.
    S, Sv : ndarray
        Scales of the state (23) and of the input rates (4).
    mode : str
        ``"min_time"`` or ``"fixed_time"``; ``T_total`` the fixed duration or None.
    """

    mission: Any
    opts: CollocationOptions
    lim: Any
    p: np.ndarray
    P: np.ndarray
    seg_len: np.ndarray
    yaws: list
    f_hover: float
    S: np.ndarray
    Sv: np.ndarray
    mode: str
    T_total: Optional[float]


def _context(mission, opts: CollocationOptions, lim) -> _Context:
    """Validate the mission's shape and gather what every level needs.

    Parameters
    ----------
    mission : planner.mission.Mission
    opts : CollocationOptions
    lim : planner.constraints.ResolvedLimits

    Returns
    -------
    _Context
        Parameter vector, waypoint positions and segment lengths, the waypoint yaws (the flat
        planner's rule, :func:`planner.solve._yaw_values`), the hover thrust, the state and
        input-rate scales ``S``, ``Sv`` (module doc of :mod:`planner.collocation`) and the
        objective mode (``min_time`` with a goal time becomes ``fixed_time``).
    """
    veh = mission.vehicle
    l, g = veh.cable_length, veh.gravity
    f_hover = veh.hover_thrust
    tau0 = math.sqrt(l / g)
    J_max = float(np.max(np.abs(veh.inertia)))
    wps = mission.waypoints
    if len(wps) < 2:
        raise InvalidInputError(f"a mission needs at least 2 waypoints, got {len(wps)}")
    P = np.array([np.asarray(w.position, dtype=float).reshape(3) for w in wps])
    yaws = [float(v) for v in _yaw_values(mission)]
    S = np.ones(NX)
    S[I_XL] = max(1.0, float(np.max(np.abs(P))))
    S[I_VL] = 2.0
    S[I_W] = 2.0
    S[I_OM] = 5.0
    S[I_F] = f_hover
    S[I_M] = 10.0 * J_max * g / l
    Sv = np.array([f_hover / tau0] + [10.0 * J_max * g / l / tau0] * 3)
    mode = mission.objective.mode
    if mode not in ("min_time", "fixed_time"):
        raise InvalidInputError(f"objective.mode must be min_time or fixed_time, got {mode!r}")
    T_total = float(mission.objective.duration) if mode == "fixed_time" else None
    if mode == "min_time" and wps[-1].time is not None:
        mode, T_total = "fixed_time", float(wps[-1].time)   # the goal's time fixes T
    return _Context(mission=mission, opts=opts, lim=lim, p=params_vector(veh), P=P,
                    seg_len=np.linalg.norm(np.diff(P, axis=0), axis=1), yaws=yaws,
                    f_hover=f_hover, S=S, Sv=Sv, mode=mode, T_total=T_total)
