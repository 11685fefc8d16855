r"""THE table of limits: every limit a plan satisfies, defined once.

Each :class:`LimitEntry` holds, for one family of constraints, its mission keys, how many
rows it has for a mission (0 = not enforced), the smooth NLP row (a casadi expression of the
flatness-map outputs, paper Section III, O(1) at its bound) with its bounds, and the exact
relative margin on samples (numpy; >= 0 means satisfied) used by the dense post-solve check,
by ``PlanResult.enforced_limits`` and by the reports. The flat planner (:mod:`planner.nlp`),
the collocation baseline, the dense check (:func:`planner.constraints.check_samples`) and the
summaries all read :data:`LIMITS`: adding a limit is one entry here (and its test).

===============  ==============================================  ===================
margin name      inequality                                      margin scale
===============  ==============================================  ===================
thrust_upper     f <= thrust_upper (after control_reserve)       thrust_upper
thrust_lower     f >= thrust_lower                               thrust_upper
tension          T >= tension_min (or the default taut margin)   m_L g
tilt             R_33 >= cos(max_tilt)                           1
cable_angle      -q_z >= cos(max_cable_angle)                    1
body_rate        |Omega| <= max_body_rate                        max_body_rate
load_speed       |v_L| <= max_load_speed                         max_load_speed
rotor_upper      f_i <= rotor_upper, i = 1..4 (A^-1 (f, M))      rotor_upper
rotor_lower      f_i >= rotor_lower                              rotor_upper
obstacle_k       dist(c_k, segment x_Q..x_L) >= r_k + margin      r_k + margin
===============  ==============================================  ===================

The quantities ``Q`` an NLP row reads are the flatness-map output names (``f``, ``M``,
``tension``, ``R`` (9, row-major), ``q``, ``Omega``, ``vL``, ``xL``, ``xQ``) and ``p`` the
vehicle vector (``dynamics.flatness.params_vector``); every row's numbers (bounds, scales,
obstacle centres, the inverse mixer) are parameters, so one compiled NLP serves every mission
of the same structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["LimitEntry", "LIMITS", "active_rows", "row_parameters", "nlp_rows",
           "margins", "enforced"]


@dataclass(frozen=True)
class LimitEntry:
    """One family of limits (see the module table).

    Attributes
    ----------
    name : str
        Family name (the NLP structure key).
    keys : tuple of str
        The mission ``[limits]`` keys that set it.
    size : callable
        ``size(lim) -> int``: rows for a :class:`~planner.constraints.ResolvedLimits`.
    n_par : callable
        ``n_par(size) -> int``: parameters of the NLP rows.
    row : callable
        ``row(Q, par, p, size) -> list of casadi SX`` (smooth, O(1) at the bound).
    bounds : callable
        ``bounds(lim, veh, opts, size) -> (lo, hi, par)`` numbers of the rows.
    margin : callable
        ``margin(S, lim) -> {margin name: (N,) ndarray}`` exact relative margins on samples
        (``S`` as ``FlatnessMap.evaluate`` returns them).
    """

    name: str
    keys: tuple[str, ...]
    size: Callable
    n_par: Callable
    row: Callable
    bounds: Callable
    margin: Callable


def _sumsqr(v):
    import casadi as ca

    return ca.sumsqr(v)


def _segment_dist2(c, xQ, xL):
    """Squared distance from ``c`` to the segment x_Q..x_L (casadi; C^1)."""
    from dynamics.geometry import segment_distance_sq_ca

    return segment_distance_sq_ca(c, xQ, xL - xQ)


def _rotor_thrusts_np(S, lim) -> np.ndarray:
    f = np.asarray(S["f"], dtype=float).reshape(-1)
    M = np.asarray(S["M"], dtype=float).reshape(-1, 3)
    return np.column_stack([f, M]) @ lim.rotor_mixer_inverse.T


def _norm(a) -> np.ndarray:
    return np.linalg.norm(np.asarray(a, dtype=float).reshape(-1, 3), axis=1)


def _hover(p):
    return (p[0] + p[1]) * p[3]


def _thrust_bounds(lim, veh, opts, size):
    b, fh = opts.backoff, veh.hover_thrust
    return ([(lim.thrust_lower + b * lim.thrust_upper) / fh],
            [lim.thrust_upper * (1 - b) / fh], [])


def _tension_bounds(lim, veh, opts, size):
    wL = veh.load_mass * veh.gravity
    return [(lim.tension_min + opts.backoff * wL) / wL], [math.inf], []


def _rotor_bounds(lim, veh, opts, size):
    b = opts.backoff if opts.rotor_backoff is None else opts.rotor_backoff
    up = lim.rotor_upper
    lo = (lim.rotor_lower + b * up) / up
    return [lo] * 4, [1.0 - b] * 4, list(lim.rotor_mixer_inverse.ravel(order="F")) + [up]


def _rotor_row(Q, par, p, size):
    import casadi as ca

    Ainv = ca.reshape(par[:16], 4, 4)
    fi = ca.mtimes(Ainv, ca.vertcat(Q["f"], Q["M"]))
    return [fi[i] / par[16] for i in range(4)]


def _rotor_margin(S, lim):
    fi = _rotor_thrusts_np(S, lim)
    up = lim.rotor_upper
    return {"rotor_upper": (up - fi.max(axis=1)) / up,
            "rotor_lower": (fi.min(axis=1) - lim.rotor_lower) / up}


def _obstacle_row(Q, par, p, size):
    out = []
    for k in range(size):
        c, clr = par[4 * k:4 * k + 3], par[4 * k + 3]
        out.append(_segment_dist2(c, Q["xQ"], Q["xL"]) / clr ** 2)
    return out


def _obstacle_bounds(lim, veh, opts, size):
    par = []
    for k in range(size):
        par += list(lim.obstacle_centers[k]) + [lim.obstacle_clearance[k]]
    return [(1 + opts.backoff) ** 2] * size, [math.inf] * size, par


def _obstacle_margin(S, lim):
    from .constraints import segment_distance

    out = {}
    for k in range(lim.n_obstacles):
        d = segment_distance(lim.obstacle_centers[k], S["xQ"], S["xL"])
        out[f"obstacle_{k}"] = (d - lim.obstacle_clearance[k]) / lim.obstacle_clearance[k]
    return out


def _one(lim) -> int:
    return 1


def _no_par(size) -> int:
    return 0


#: Every limit, in NLP row order.
LIMITS: tuple[LimitEntry, ...] = (
    LimitEntry(
        "thrust", ("thrust_min", "thrust_max", "control_reserve"), _one, _no_par,
        row=lambda Q, par, p, n: [Q["f"] / _hover(p)],
        bounds=_thrust_bounds,
        margin=lambda S, lim: {
            "thrust_upper": (lim.thrust_upper - S["f"]) / lim.thrust_upper,
            "thrust_lower": (S["f"] - lim.thrust_lower) / lim.thrust_upper}),
    LimitEntry(
        "tension", ("tension_min",), _one, _no_par,
        row=lambda Q, par, p, n: [Q["tension"] / (p[1] * p[3])],
        bounds=_tension_bounds,
        margin=lambda S, lim: {"tension": (S["tension"] - lim.tension_min) / lim.tension_scale}),
    LimitEntry(
        "tilt", ("max_tilt_deg",), _one, _no_par,
        row=lambda Q, par, p, n: [Q["R"][8]],
        bounds=lambda lim, veh, opts, n: ([lim.cos_tilt + opts.backoff], [math.inf], []),
        margin=lambda S, lim: ({"tilt": np.asarray(S["R"])[:, 2, 2] - lim.cos_tilt}
                               if lim.tilt_deg is not None else {})),
    LimitEntry(
        "cable_angle", ("max_cable_angle_deg",), _one, _no_par,
        row=lambda Q, par, p, n: [-Q["q"][2]],
        bounds=lambda lim, veh, opts, n: ([lim.cos_cable + opts.backoff], [math.inf], []),
        margin=lambda S, lim: ({"cable_angle": -np.asarray(S["q"])[:, 2] - lim.cos_cable}
                               if lim.cable_deg is not None else {})),
    LimitEntry(
        "body_rate", ("max_body_rate",),
        lambda lim: int(math.isfinite(lim.max_body_rate)), lambda n: 1,
        row=lambda Q, par, p, n: [_sumsqr(Q["Omega"]) / par[0] ** 2],
        bounds=lambda lim, veh, opts, n: ([-math.inf], [(1 - opts.rate_backoff) ** 2],
                                          [lim.max_body_rate]),
        margin=lambda S, lim: {"body_rate": (lim.max_body_rate - _norm(S["Omega"]))
                               / lim.max_body_rate}),
    LimitEntry(
        "load_speed", ("max_load_speed",),
        lambda lim: int(math.isfinite(lim.max_load_speed)), lambda n: 1,
        row=lambda Q, par, p, n: [_sumsqr(Q["vL"]) / par[0] ** 2],
        bounds=lambda lim, veh, opts, n: ([-math.inf], [(1 - opts.backoff) ** 2],
                                          [lim.max_load_speed]),
        margin=lambda S, lim: {"load_speed": (lim.max_load_speed - _norm(S["vL"]))
                               / lim.max_load_speed}),
    LimitEntry(
        "rotor", ("rotor_thrust_min", "rotor_thrust_max", "control_reserve"),
        lambda lim: 4 if lim.has_rotors else 0, lambda n: 17,
        row=_rotor_row, bounds=_rotor_bounds, margin=_rotor_margin),
    LimitEntry(
        "obstacle", (), lambda lim: lim.n_obstacles, lambda n: 4 * n,
        row=_obstacle_row, bounds=_obstacle_bounds, margin=_obstacle_margin),
)


def active_rows(lim) -> tuple[tuple[str, int], ...]:
    """``((family, rows), ...)`` of the limits enforced for ``lim`` (the NLP structure key).

    Thrust, tension, tilt and cable angle always have their row (an unenforced angle limit
    has the bound -inf), so that one structure serves missions with and without them.
    """
    out = []
    for e in LIMITS:
        n = e.size(lim)
        if n:
            out.append((e.name, n))
    return tuple(out)


def _entry(name: str) -> LimitEntry:
    for e in LIMITS:
        if e.name == name:
            return e
    raise KeyError(f"unknown limit family {name!r}; allowed: {', '.join(e.name for e in LIMITS)}")


def n_parameters(rows: tuple[tuple[str, int], ...]) -> int:
    """Length of the parameter vector of the rows ``rows`` (see :func:`active_rows`)."""
    return sum(_entry(name).n_par(n) for name, n in rows)


def nlp_rows(Q: dict, lp, p, rows: tuple[tuple[str, int], ...]) -> list:
    """The smooth NLP rows (casadi) of the families ``rows`` at one sample.

    ``Q``: flatness-map outputs (casadi), ``lp``: the parameter vector of
    :func:`row_parameters`, ``p``: the vehicle vector.
    """
    out, i = [], 0
    for name, n in rows:
        e = _entry(name)
        k = e.n_par(n)
        out += e.row(Q, lp[i:i + k], p, n)
        i += k
    return out


def row_parameters(lim, veh, opts, rows) -> tuple[list, list, np.ndarray]:
    """``(lo, hi, lp)``: bounds of one sample's rows and their parameter vector."""
    lo, hi, lp = [], [], []
    for name, n in rows:
        a, b, c = _entry(name).bounds(lim, veh, opts, n)
        lo += list(a)
        hi += list(b)
        lp += list(c)
    return lo, hi, np.asarray(lp, dtype=float)


def row_names(rows) -> list[str]:
    """Names of the per-sample NLP rows, in row order."""
    out = []
    for name, n in rows:
        if name == "rotor":
            out += [f"rotor_{i + 1}" for i in range(n)]
        elif name == "obstacle":
            out += [f"obstacle_{k}" for k in range(n)]
        else:
            out.append(name)
    return out


def margins(S: dict, lim) -> dict:
    """``{margin name: (N,) relative margin}`` of every enforced limit on samples ``S``."""
    out = {}
    for e in LIMITS:
        if e.size(lim) or e.name in ("tilt", "cable_angle"):
            out.update(e.margin(S, lim))
    return out


def enforced(lim) -> dict:
    """Every limit enforced (SI; angles in degrees), defaults and reserves included."""
    out = {"thrust_lower": lim.thrust_lower, "thrust_upper": lim.thrust_upper,
           "tension_min": lim.tension_min}
    if lim.tilt_deg is not None:
        out["max_tilt_deg"] = lim.tilt_deg
    if lim.cable_deg is not None:
        out["max_cable_angle_deg"] = lim.cable_deg
    if math.isfinite(lim.max_body_rate):
        out["max_body_rate"] = lim.max_body_rate
    if math.isfinite(lim.max_load_speed):
        out["max_load_speed"] = lim.max_load_speed
    if lim.has_rotors:
        out["rotor_lower"] = lim.rotor_lower
        out["rotor_upper"] = lim.rotor_upper
    return out
