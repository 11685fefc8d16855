"""Pre-checks of a mission before any NLP (typed errors) and a lower bound on the duration."""

from __future__ import annotations

import math

import numpy as np

from dynamics.errors import InfeasibleError

from .constraints import ResolvedLimits

__all__ = ["_prechecks", "_min_duration_bound"]


def _prechecks(mission, lim: ResolvedLimits, pos, vel) -> None:
    veh = mission.vehicle
    hover = veh.hover_thrust
    if hover > lim.thrust_upper:
        raise InfeasibleError(
            f"hover thrust (m_Q + m_L) g = {hover:.4g} N exceeds the usable thrust "
            f"{lim.thrust_upper:.4g} N (thrust_max after control_reserve)",
            worst_violation={"constraint": "thrust_upper", "time": 0.0,
                             "amount": (hover - lim.thrust_upper) / lim.thrust_upper})
    if hover < lim.thrust_lower:
        raise InfeasibleError(
            f"hover thrust {hover:.4g} N is below the usable minimum thrust "
            f"{lim.thrust_lower:.4g} N (thrust_min after control_reserve)",
            worst_violation={"constraint": "thrust_lower", "time": 0.0,
                             "amount": (lim.thrust_lower - hover) / lim.thrust_upper})
    if veh.load_mass * veh.gravity < lim.tension_min:
        raise InfeasibleError(
            f"the hanging load's tension m_L g = {veh.load_mass * veh.gravity:.4g} N is below "
            f"tension_min = {lim.tension_min:.4g} N at rest",
            worst_violation={"constraint": "tension", "time": 0.0,
                             "amount": (lim.tension_min - veh.load_mass * veh.gravity)
                             / lim.tension_scale})
    for k in range(lim.n_obstacles):
        c, r = lim.obstacle_centers[k], lim.obstacle_clearance[k]
        for i in (0, pos.shape[0] - 1):
            if vel[i] is None:   # at rest the load hangs: cable from x_L to x_L + l e3
                a = pos[i][None]
                b = a + np.array([[0.0, 0.0, veh.cable_length]])
                from .constraints import segment_distance
                d = float(segment_distance(c, b, a)[0])
                if d < r:
                    which = "start" if i == 0 else "goal"
                    raise InfeasibleError(
                        f"the {which} (load, cable, quadrotor hanging) is within obstacle {k} "
                        f"(distance {d:.3g} m < radius + margin {r:.3g} m)",
                        worst_violation={"constraint": f"obstacle_{k}",
                                         "time": 0.0 if i == 0 else math.nan,
                                         "amount": (r - d) / r})


def _min_duration_bound(mission, lim, pos, vel) -> float:
    """Lower bound (s) on any rest-to-rest duration from the thrust limit.

    The centre of mass of quadrotor + load obeys :math:`(m_Q + m_L)(\\ddot x_c + g e_3) =
    f R e_3`, so along the unit start-to-goal direction ``u`` its acceleration is at most
    :math:`a_+ = f_{max}/m - g u_z` forwards and :math:`a_- = f_{max}/m + g u_z` backwards.
    A hanging start and goal have the CoM displaced by the load displacement ``D``; the
    fastest 1-D rest-to-rest motion with those bounds takes
    :math:`v (1/a_+ + 1/a_-)` with :math:`v = \\sqrt{2 D a_+ a_- / (a_+ + a_-)}`.
    """
    if vel[0] is not None or vel[-1] is not None:
        return 0.0
    d = pos[-1] - pos[0]
    D = float(np.linalg.norm(d))
    if D == 0.0:
        return 0.0
    u = d / D
    veh = mission.vehicle
    amax = lim.thrust_upper / veh.total_mass
    ap, am = amax - veh.gravity * u[2], amax + veh.gravity * u[2]
    v = math.sqrt(2 * D * ap * am / (ap + am))
    return v * (1 / ap + 1 / am)
