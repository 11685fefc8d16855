r"""The planner's limits resolved from mission + options, and the exact dense check.

The limits themselves (which rows, their NLP form, their exact margins) are the table
:data:`planner.limits.LIMITS`; this module combines the mission's numbers with the option
defaults (:func:`resolve_limits`) and evaluates the table's margins on exact flatness-map
samples (paper Section III) after a solve (:func:`check_samples`).
The margins reported are ``(limit side - value) / scale`` (>= 0 means satisfied).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ResolvedLimits", "resolve_limits", "segment_distance", "check_samples",
           "dense_check", "violation_times"]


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
    rotor_lower: float = -math.inf        # N per rotor after control_reserve
    rotor_upper: float = math.inf
    rotor_mixer_inverse: np.ndarray | None = None   # A^-1 (4x4), dynamics.rotors

    @property
    def n_obstacles(self) -> int:
        return int(self.obstacle_clearance.size)

    @property
    def has_rotors(self) -> bool:
        """True when every rotor thrust is limited (rotor model and rotor_thrust_max)."""
        return self.rotor_mixer_inverse is not None

    def names(self) -> list[str]:
        """Names of the checked constraints (keys of :func:`check_samples`)."""
        from .limits import margins

        n = 2
        dummy = {"t": np.zeros(n), "f": np.ones(n), "tension": np.ones(n),
                 "R": np.tile(np.eye(3), (n, 1, 1)), "q": np.tile([0.0, 0.0, -1.0], (n, 1)),
                 "Omega": np.zeros((n, 3)), "vL": np.zeros((n, 3)), "M": np.zeros((n, 3)),
                 "xL": np.zeros((n, 3)), "xQ": np.tile([0.0, 0.0, 1.0], (n, 1))}
        return list(margins(dummy, self))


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
        cable_deg=None if cable is None else float(cable),
        **_rotor_limits(mission))


def _rotor_limits(mission) -> dict:
    lim, veh = mission.limits, mission.vehicle
    if not lim.has_rotor_limits or veh.rotors is None:
        return {}
    return {"rotor_lower": float(lim.rotor_lower), "rotor_upper": float(lim.rotor_upper),
            "rotor_mixer_inverse": veh.rotors.mixer_inverse}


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
        :data:`planner.limits.LIMITS` enforced for ``lim``; a margin < 0 is a violation of
        that relative size.
    """
    from .limits import margins as table_margins

    return _worst(np.asarray(samples["t"]), table_margins(samples, lim))


def _worst(t, margins: dict) -> dict:
    """``{name: (least margin, its time)}`` of the margin arrays ``margins`` over times ``t``."""
    out = {}
    for name, m in margins.items():
        i = int(np.argmin(m))
        out[name] = (float(m[i]), float(t[i]))
    return out


class _FastReference:
    """A FlatTrajectory seen through its de Boor evaluation (FlatReference protocol)."""

    def __init__(self, traj):
        self.duration = traj.duration
        self.flat_derivatives = traj.flat_derivatives_fast


#: Points per chunk of :func:`dense_check` (memory ~ 5 kB per point).
DENSE_CHUNK = 8192


def _dense_margins(fmap, traj, lim: ResolvedLimits, dt: float, chunk: int):
    """``(t, {name: (n,) margins})`` chunk by chunk on the uniform grid of step <= ``dt``."""
    from dynamics.flatness import chunk_slices

    from .limits import margins as table_margins

    T = traj.duration
    n = max(int(math.ceil(T / dt)), 2)
    t = np.linspace(0.0, T, n + 1)
    ref = _FastReference(traj)
    for sl in chunk_slices(t.size, chunk):
        S = fmap.at(ref, t[sl])
        yield np.asarray(S["t"]), table_margins(S, lim)


def dense_check(fmap, traj, lim: ResolvedLimits, dt: float, chunk: int = DENSE_CHUNK) -> dict:
    """:func:`check_samples` on the uniform grid of step <= ``dt`` over the whole duration.

    Evaluated chunk by chunk (bounded memory at any duration: a 3600 s plan at 2 ms is
    1.8 million points) through the flatness map ``fmap``; margins as :func:`check_samples`,
    the worst over all chunks.
    """
    worst: dict = {}
    for t, ms in _dense_margins(fmap, traj, lim, dt, chunk):
        for name, v in _worst(t, ms).items():
            if name not in worst or v[0] < worst[name][0]:
                worst[name] = v
    return worst


def violation_times(fmap, traj, lim: ResolvedLimits, dt: float, level: float = 0.0,
                    chunk: int = DENSE_CHUNK) -> np.ndarray:
    """Times (s) of the dense grid of :func:`dense_check` where some margin is below
    ``level`` (sorted; empty when none is)."""
    out = []
    for t, ms in _dense_margins(fmap, traj, lim, dt, chunk):
        low = np.zeros(t.size, dtype=bool)
        for m in ms.values():
            low |= np.asarray(m) < level
        out.append(t[low])
    return np.concatenate(out) if out else np.zeros(0)


def worst_of(margins: dict) -> dict:
    """The most violated (or least satisfied) constraint as the errors' ``worst_violation``."""
    name = min(margins, key=lambda k: margins[k][0])
    m, t = margins[name]
    return {"constraint": name, "time": t, "amount": max(0.0, -m)}
