r"""The planner's constraints: limits resolved from mission + options, and the exact check.

The same constraint list is enforced by the NLP at the collocation samples
(:mod:`planner.nlp`) and checked densely after the solve here, on exact flatness-map
evaluations (paper Section III) of the spline:

===============  =====================================================  ==============
name             inequality                                             scale
===============  =====================================================  ==============
thrust_upper     f <= thrust_upper (after control_reserve)              thrust_upper
thrust_lower     f >= thrust_lower                                      thrust_upper
tension          T >= tension_min (or the default taut margin)          m_L g
body_rate        |Omega| <= max_body_rate                               max_body_rate
tilt             R_33 >= cos(max_tilt)                                  1
cable_angle      -q_z >= cos(max_cable_angle)                           1
load_speed       |v_L| <= max_load_speed                                max_load_speed
obstacle_k       dist(c_k, segment x_Q..x_L) >= r_k + margin            r_k + margin
===============  =====================================================  ==============

The margins reported are ``(limit side - value) / scale`` (>= 0 means satisfied).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ResolvedLimits", "resolve_limits", "segment_distance", "check_samples"]


@dataclass(frozen=True)
class ResolvedLimits:
    """Every bound the plan must satisfy, in SI units (``inf`` when not enforced)."""

    thrust_lower: float
    thrust_upper: float
    tension_min: float
    tension_scale: float
    max_body_rate: float
    cos_tilt: float            # -inf when not enforced
    cos_cable: float           # -inf when not enforced
    max_load_speed: float
    obstacle_centers: np.ndarray   # (K, 3)
    obstacle_clearance: np.ndarray  # (K,) radius + margin
    tilt_deg: float | None
    cable_deg: float | None

    @property
    def n_obstacles(self) -> int:
        return int(self.obstacle_clearance.size)

    def names(self) -> list[str]:
        """Names of the checked constraints, in the order of :func:`check_samples`."""
        out = ["thrust_upper", "thrust_lower", "tension"]
        if math.isfinite(self.max_body_rate):
            out.append("body_rate")
        if self.tilt_deg is not None:
            out.append("tilt")
        if self.cable_deg is not None:
            out.append("cable_angle")
        if math.isfinite(self.max_load_speed):
            out.append("load_speed")
        out += [f"obstacle_{k}" for k in range(self.n_obstacles)]
        return out


def resolve_limits(mission, options) -> ResolvedLimits:
    """Combine the mission's limits with the option defaults (documented in PlanOptions)."""
    lim = mission.limits
    veh = mission.vehicle
    weight = veh.load_mass * veh.gravity
    tmin = float(lim.tension_min)
    if tmin <= 0.0:
        tmin = options.default_tension_fraction * weight
    tilt = lim.max_tilt_deg if lim.max_tilt_deg is not None else options.default_max_tilt_deg
    cable = (lim.max_cable_angle_deg if lim.max_cable_angle_deg is not None
             else options.default_max_cable_angle_deg)
    obs = mission.obstacles
    centers = np.array([np.asarray(o.center, dtype=float) for o in obs]).reshape(-1, 3)
    clear = np.array([float(o.radius) + options.obstacle_margin for o in obs], dtype=float)
    return ResolvedLimits(
        thrust_lower=float(lim.thrust_lower), thrust_upper=float(lim.thrust_upper),
        tension_min=tmin, tension_scale=weight,
        max_body_rate=float(lim.max_body_rate) if lim.max_body_rate is not None else math.inf,
        cos_tilt=math.cos(math.radians(tilt)) if tilt is not None else -math.inf,
        cos_cable=math.cos(math.radians(cable)) if cable is not None else -math.inf,
        max_load_speed=(float(lim.max_load_speed) if lim.max_load_speed is not None
                        else math.inf),
        obstacle_centers=centers, obstacle_clearance=clear,
        tilt_deg=None if tilt is None else float(tilt),
        cable_deg=None if cable is None else float(cable))


def segment_distance(c, a, b) -> np.ndarray:
    """Euclidean distance from point ``c`` (3,) to the segments ``a[i]..b[i]`` ((N, 3) each)."""
    c = np.asarray(c, dtype=float)
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    s = np.einsum("ij,ij->i", c - a, ab) / np.where(L2 > 0, L2, 1.0)
    s = np.clip(s, 0.0, 1.0)
    p = a + s[:, None] * ab
    return np.linalg.norm(c - p, axis=1)


def check_samples(samples: dict, lim: ResolvedLimits) -> dict:
    """Relative margins of every constraint on flatness-map samples.

    Parameters
    ----------
    samples : dict
        Output of ``FlatnessMap.evaluate`` / ``FlatnessMap.at`` (must include ``t``).
    lim : ResolvedLimits

    Returns
    -------
    dict
        ``{name: (worst_margin, time_of_worst)}`` for every constraint of
        :meth:`ResolvedLimits.names`; a margin < 0 is a violation of that relative size.
    """
    t = np.asarray(samples["t"])
    f = samples["f"]
    margins = {
        "thrust_upper": (lim.thrust_upper - f) / lim.thrust_upper,
        "thrust_lower": (f - lim.thrust_lower) / lim.thrust_upper,
        "tension": (samples["tension"] - lim.tension_min) / lim.tension_scale,
    }
    if math.isfinite(lim.max_body_rate):
        margins["body_rate"] = (lim.max_body_rate - np.linalg.norm(samples["Omega"], axis=1)) \
            / lim.max_body_rate
    if lim.tilt_deg is not None:
        margins["tilt"] = samples["R"][:, 2, 2] - lim.cos_tilt
    if lim.cable_deg is not None:
        margins["cable_angle"] = -samples["q"][:, 2] - lim.cos_cable
    if math.isfinite(lim.max_load_speed):
        margins["load_speed"] = (lim.max_load_speed - np.linalg.norm(samples["vL"], axis=1)) \
            / lim.max_load_speed
    for k in range(lim.n_obstacles):
        d = segment_distance(lim.obstacle_centers[k], samples["xQ"], samples["xL"])
        margins[f"obstacle_{k}"] = (d - lim.obstacle_clearance[k]) / lim.obstacle_clearance[k]
    out = {}
    for name, m in margins.items():
        i = int(np.argmin(m))
        out[name] = (float(m[i]), float(t[i]))
    return out


def worst_of(margins: dict) -> dict:
    """The most violated (or least satisfied) constraint as the errors' ``worst_violation``."""
    name = min(margins, key=lambda k: margins[k][0])
    m, t = margins[name]
    return {"constraint": name, "time": t, "amount": max(0.0, -m)}
