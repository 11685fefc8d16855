"""Initial guesses of the collocation planner: a built-in guess, or a solved plan."""

from __future__ import annotations

import math

import numpy as np

from .context import _Context
from .model import I_F, I_M, I_OM, I_Q, I_QUAT, I_VL, I_W, I_XL, NX, _rot_to_quat_np


def _min_jerk_inverse(a: float) -> float:
    """sigma in [0, 1] with 10 s^3 - 15 s^4 + 6 s^5 = a (bisection; monotone)."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if 10 * mid ** 3 - 15 * mid ** 4 + 6 * mid ** 5 < a:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _initial_guess(ctx: _Context):
    """Segment durations (s) and a state function ``t -> y (N, 23)``.

    Load moving along the waypoint polyline with a minimum-jerk arc-length profile over a
    duration from the thrust margin (or the fixed/waypoint times), cable hanging, hover thrust,
    zero moment, yaw interpolated between the waypoint yaws.
    """
    wps = ctx.mission.waypoints
    veh = ctx.mission.vehicle
    n_seg = len(wps) - 1
    seg_len = ctx.seg_len
    total_len = float(np.sum(seg_len))
    a_guess = 0.25 * min((ctx.lim.thrust_upper - ctx.f_hover) / veh.total_mass, veh.gravity)
    if not a_guess > 0:
        a_guess = 0.1 * veh.gravity
    if ctx.T_total is not None:
        T0 = ctx.T_total
    else:
        T0 = max(1.0, 2.6 * math.sqrt(max(total_len, 1e-3) / a_guess))
    times = [0.0] + [None if w.time is None else float(w.time) for w in wps[1:]]
    if ctx.T_total is not None:
        times[-1] = ctx.T_total
    if any(t is not None for t in times[1:]):
        if times[-1] is None:
            times[-1] = max(T0, 1.2 * max(t for t in times if t is not None))
        known = [i for i, t in enumerate(times) if t is not None]
        Tg = np.zeros(n_seg)
        for a, b in zip(known[:-1], known[1:], strict=True):
            w = np.sqrt(seg_len[a:b]) + 1e-3
            Tg[a:b] = (times[b] - times[a]) * w / w.sum()
    else:
        cum = np.concatenate([[0.0], np.cumsum(seg_len)]) / max(total_len, 1e-12)
        Tg = np.diff(T0 * np.array([_min_jerk_inverse(a) for a in cum]))
        Tg = np.maximum(Tg, 0.05 * T0 / n_seg)
    t_wp = np.concatenate([[0.0], np.cumsum(Tg)])
    T0 = float(t_wp[-1])
    P = ctx.P

    def guess(t):
        t = np.asarray(t, dtype=float)
        y = np.zeros((t.size, NX))
        seg = np.clip(np.searchsorted(t_wp, t, side="right") - 1, 0, n_seg - 1)
        u = np.clip((t - t_wp[seg]) / Tg[seg], 0.0, 1.0)
        y[:, I_XL] = _detour(P[seg] + u[:, None] * (P[seg + 1] - P[seg]),
                             P[seg + 1] - P[seg], ctx)
        y[:, I_VL] = (P[seg + 1] - P[seg]) / Tg[seg][:, None] * (6 * u * (1 - u))[:, None]
        y[:, I_Q] = [0.0, 0.0, -1.0]
        yaw_t = np.interp(t, t_wp, ctx.yaws)
        y[:, I_QUAT.start] = np.cos(yaw_t / 2)         # quaternion of the yaw (about e3)
        y[:, I_QUAT.stop - 1] = np.sin(yaw_t / 2)
        y[:, I_F] = ctx.f_hover
        return y

    return Tg, guess


def _guess_from_plan(plan) -> tuple:
    """Segment durations and state function from a solved plan (``sample(t)``, ``waypoint_times``).

    Any result with the ``PlanResult`` surface works (the flat planner's or a collocation
    result): the full state is read off its exact samples (``R`` converted to a quaternion).
    """
    wt = np.asarray(plan.waypoint_times, dtype=float)
    Tg = np.maximum(np.diff(wt), 1e-3)

    def guess(t):
        t = np.clip(np.asarray(t, dtype=float), 0.0, plan.duration)
        s = plan.sample(t)
        y = np.zeros((t.size, NX))
        y[:, I_XL], y[:, I_VL] = s["xL"], s["vL"]
        y[:, I_Q], y[:, I_W] = s["q"], s["omega"]
        y[:, I_QUAT] = _rot_to_quat_np(s["R"])
        y[:, I_OM], y[:, I_F], y[:, I_M] = s["Omega"], s["f"], s["M"]
        return y

    return Tg, guess


def _detour(x: np.ndarray, direction: np.ndarray, ctx: _Context) -> np.ndarray:
    """Initial-guess load positions pushed sideways around the obstacles.

    Where the hanging system (vertical cable from ``x`` to ``x + l e3``) would come within
    ``1.2 (radius + margin)`` of an obstacle centre, ``x`` moves horizontally, perpendicular to
    the segment direction, to that distance (to the side away from the centre; +left on a tie),
    so the guess does not sit on the symmetric saddle through the obstacle.
    """
    lim = ctx.lim
    if lim.n_obstacles == 0:
        return x
    x = x.copy()
    l = ctx.mission.vehicle.cable_length
    e3 = np.array([0.0, 0.0, 1.0])
    for k in range(lim.n_obstacles):
        c, r = lim.obstacle_centers[k], 1.2 * lim.obstacle_clearance[k]
        dh = direction.copy()
        dh[:, 2] = 0.0
        nh = np.linalg.norm(dh, axis=1, keepdims=True)
        dh = np.where(nh > 1e-9, dh / np.maximum(nh, 1e-12), np.array([[1.0, 0.0, 0.0]]))
        nvec = np.cross(e3, dh)
        h = x - c
        h[:, 2] = 0.0
        along = np.einsum("ij,ij->i", h, dh)
        side = np.einsum("ij,ij->i", h, nvec)
        vert = (c[2] >= x[:, 2] - r) & (c[2] <= x[:, 2] + l + r)
        need = vert & (along ** 2 + side ** 2 < r * r)
        sgn = np.where(side >= 0.0, 1.0, -1.0)
        delta = sgn * np.sqrt(np.maximum(r * r - along ** 2, 0.0)) - side
        x[need] += delta[need, None] * nvec[need]
    return x
