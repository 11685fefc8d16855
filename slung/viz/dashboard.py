r"""Plots of planned and simulated flights of a quadrotor with a cable-suspended load.

Every function returns a :class:`matplotlib.figure.Figure` built without pyplot (so nothing
depends on, or changes, the interactive backend) and never calls ``show()``.  Save with
``fig.savefig(path)``; in a notebook, a returned figure is displayed inline.

Inputs are the *samples* dictionaries used throughout slung (``PlanResult.samples(dt)``,
``FlatnessMap.at``, ``slung.io.trajectory_files.read_trajectory_files(...).samples``): arrays keyed
``t`` (N,), ``xL``, ``vL``, ``xQ``, ``q``, ``Omega`` (N, 3), ``R`` (N, 3, 3), ``f``,
``tension`` (N,), SI units, conventions of ``shared/spec/interfaces.md``.

Signals shown (angles in degrees):

- thrust ``f`` (N) with ``thrust_min``/``thrust_max`` and the planned (reserved) bounds
  ``thrust_min + r (thrust_max - thrust_min)``, ``thrust_max - r (...)``, r = control_reserve;
- cable tension ``T`` (N) with ``tension_min``;
- tilt :math:`\angle(R e_3, e_3)` and cable angle :math:`\angle(-q, e_3)` with their limits;
- body rate :math:`\|\Omega\|` (rad/s) and load speed :math:`\|v_L\|` (m/s) with their limits.
"""

from __future__ import annotations

from dataclasses import is_dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from dynamics.errors import InvalidInputError

__all__ = ["normalize_limits", "derived_signals", "draw_vehicle", "paths_3d", "time_series",
           "plan_figure"]

LOAD_COLOR = "tab:blue"
QUAD_COLOR = "tab:red"
CABLE_COLOR = "0.35"
LIMIT_COLOR = "crimson"
RESERVE_COLOR = "darkorange"

#: Suffixes :func:`animate` can write.
ANIMATION_FORMATS = (".gif", ".mp4")


# --------------------------------------------------------------------------- helpers
def normalize_limits(limits: Any) -> dict:
    """Limits as a plain dict (from a ``planner.mission.Limits``, a sidecar dict or ``None``).

    Adds ``thrust_lower``/``thrust_upper`` (the reserved bounds, N) when both thrust limits are
    known; ``control_reserve`` defaults to 0.1 as in the mission spec.
    """
    if limits is None:
        return {}
    if is_dataclass(limits):
        d = {k: getattr(limits, k) for k in ("thrust_min", "thrust_max", "tension_min",
                                             "control_reserve", "max_body_rate", "max_tilt_deg",
                                             "max_cable_angle_deg", "max_load_speed",
                                             "rotor_thrust_min", "rotor_thrust_max")
             if getattr(limits, k, None) is not None}
    elif isinstance(limits, Mapping):
        d = {k: v for k, v in limits.items() if v is not None}
    else:
        raise InvalidInputError(f"limits must be a Limits, a dict or None, got "
                                f"{type(limits).__name__}")
    if "thrust_min" in d and "thrust_max" in d:
        r = float(d.get("control_reserve", 0.1))
        span = float(d["thrust_max"]) - float(d["thrust_min"])
        d.setdefault("thrust_lower", float(d["thrust_min"]) + r * span)
        d.setdefault("thrust_upper", float(d["thrust_max"]) - r * span)
    if "rotor_thrust_max" in d:
        r = float(d.get("control_reserve", 0.1))
        lo = float(d.get("rotor_thrust_min", 0.0))
        span = float(d["rotor_thrust_max"]) - lo
        d.setdefault("rotor_lower", lo + r * span)
        d.setdefault("rotor_upper", float(d["rotor_thrust_max"]) - r * span)
    return d


def _arr(samples: Mapping, key: str, shape_tail: tuple) -> np.ndarray:
    if key not in samples:
        raise InvalidInputError(f"samples lack '{key}'; have: {', '.join(sorted(samples))}")
    a = np.asarray(samples[key], dtype=float)
    if a.shape[1:] != shape_tail:
        raise InvalidInputError(f"samples['{key}'] must have shape (N, {shape_tail}) "
                                f"got {a.shape}")
    return a


def derived_signals(samples: Mapping) -> dict:
    """Scalar signals plotted by :func:`time_series` (all (N,) arrays).

    Returns ``t`` (s), ``f`` (N), ``tension`` (N), ``tilt_deg`` (angle of ``R e3`` from
    ``e3``), ``cable_angle_deg`` (angle of ``-q`` from ``e3``), ``body_rate`` (rad/s),
    ``load_speed`` (m/s).
    """
    t = np.asarray(samples["t"], dtype=float).ravel()
    R = _arr(samples, "R", (3, 3))
    q = _arr(samples, "q", (3,))
    out = {
        "t": t,
        "f": np.asarray(samples["f"], dtype=float).ravel(),
        "tension": np.asarray(samples["tension"], dtype=float).ravel(),
        "tilt_deg": np.degrees(np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0))),
        "cable_angle_deg": np.degrees(np.arccos(np.clip(-q[:, 2], -1.0, 1.0))),
        "body_rate": np.linalg.norm(_arr(samples, "Omega", (3,)), axis=1),
        "load_speed": np.linalg.norm(_arr(samples, "vL", (3,)), axis=1),
    }
    for k, v in out.items():
        if v.shape != t.shape:
            raise InvalidInputError(f"samples['{k}'] has {v.shape[0]} rows, 't' has {t.size}")
    return out


def _set_equal_3d(ax, points: np.ndarray, pad: float = 0.1, min_span: float = 0.5) -> None:
    """Equal scaling on the three axes around ``points`` (M, 3)."""
    lo = np.nanmin(points, axis=0)
    hi = np.nanmax(points, axis=0)
    span = np.maximum(hi - lo, min_span) * (1 + 2 * pad)
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
    ax.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
    ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
    ax.set_box_aspect(tuple(span / span.max()))


def _obstacle_list(obstacles) -> list[tuple[np.ndarray, float]]:
    out = []
    for ob in obstacles or ():
        if isinstance(ob, Mapping):
            c, r = ob["center"], ob["radius"]
        else:
            c, r = ob.center, ob.radius
        out.append((np.asarray(c, dtype=float).reshape(3), float(r)))
    return out


def _waypoint_array(waypoints) -> np.ndarray:
    rows = []
    for w in waypoints or ():
        if isinstance(w, Mapping):
            w = w["position"]
        elif hasattr(w, "position"):
            w = w.position
        rows.append(np.asarray(w, dtype=float).reshape(3))
    return np.array(rows).reshape(-1, 3)


def _draw_sphere(ax, center, radius, color="0.5", alpha=0.25):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 13))
    x = center[0] + radius * np.cos(u) * np.sin(v)
    y = center[1] + radius * np.sin(u) * np.sin(v)
    z = center[2] + radius * np.cos(v)
    return ax.plot_surface(x, y, z, color=color, alpha=alpha, linewidth=0, shade=True)


def _new_figure(figsize) -> Figure:
    return Figure(figsize=figsize, layout="constrained")


# --------------------------------------------------------------------------- 3D
def draw_vehicle(ax3d, xQ, R, xL=None, arm_length: float = 0.15, *, rotor_radius=None,
                 color: str = QUAD_COLOR, cable_color: str = CABLE_COLOR,
                 load_color: str = LOAD_COLOR, axes: bool = True, alpha: float = 1.0) -> list:
    """Draw one quadrotor (and its cable and load) on a 3D axes.

    The quadrotor is drawn in the "+" configuration: arms along the body axes
    :math:`\\pm b_1, \\pm b_2` (columns of ``R``, body to world) of length ``arm_length`` (m),
    a rotor circle in the :math:`b_1 b_2` plane at each arm tip, and (``axes=True``) the thrust
    axis :math:`b_3`.  With ``xL`` the cable (a line from ``xQ`` to ``xL``) and the load (a
    marker at ``xL``) are drawn too.

    Parameters
    ----------
    ax3d : mpl_toolkits.mplot3d.Axes3D
    xQ : (3,) array
        Quadrotor position, m.
    R : (3, 3) array
        Attitude, body to world.
    xL : (3,) array, optional
        Load position, m.
    arm_length : float
        m.
    rotor_radius : float, optional
        m, default ``0.45 arm_length``.

    Returns
    -------
    list
        The artists created (so an animation can remove them).
    """
    xQ = np.asarray(xQ, dtype=float).reshape(3)
    R = np.asarray(R, dtype=float).reshape(3, 3)
    rr = 0.45 * arm_length if rotor_radius is None else float(rotor_radius)
    b1, b2, b3 = R[:, 0], R[:, 1], R[:, 2]
    arts = []
    for d in (b1, b2):
        seg = np.stack([xQ - arm_length * d, xQ + arm_length * d])
        arts += ax3d.plot(seg[:, 0], seg[:, 1], seg[:, 2], color=color, lw=1.5, alpha=alpha)
    ang = np.linspace(0, 2 * np.pi, 25)
    for d in (b1, -b1, b2, -b2):
        c = xQ + arm_length * d
        ring = c[None, :] + rr * (np.cos(ang)[:, None] * b1 + np.sin(ang)[:, None] * b2)
        arts += ax3d.plot(ring[:, 0], ring[:, 1], ring[:, 2], color=color, lw=0.8, alpha=alpha)
    if axes:
        tip = xQ + 1.2 * arm_length * b3
        arts += ax3d.plot([xQ[0], tip[0]], [xQ[1], tip[1]], [xQ[2], tip[2]], color="k",
                          lw=0.8, alpha=alpha)
    if xL is not None:
        xL = np.asarray(xL, dtype=float).reshape(3)
        arts += ax3d.plot([xQ[0], xL[0]], [xQ[1], xL[1]], [xQ[2], xL[2]], color=cable_color,
                          lw=0.8, alpha=alpha)
        arts += ax3d.plot([xL[0]], [xL[1]], [xL[2]], "o", color=load_color, ms=5, alpha=alpha)
    return arts


def paths_3d(samples: Mapping, *, n_vehicles: int = 8, obstacles=None, ax=None,
             arm_length: float = 0.15, title: str | None = None, waypoints=None,
             endpoints: bool = True) -> Figure:
    """Load (blue) and quadrotor (red) paths in 3D, the vehicle drawn ``n_vehicles`` times.

    Parameters
    ----------
    samples : mapping
        Needs ``xL``, ``xQ`` (N, 3) and ``R`` (N, 3, 3).
    n_vehicles : int
        Snapshots of quadrotor, cable and load at evenly spaced sample indices (0: none).
    obstacles : sequence, optional
        Spheres (``planner.mission.Obstacle`` or dicts with ``center``, ``radius``), drawn
        translucent.
    ax : Axes3D, optional
        Draw into this axes (its figure is returned); default: a new figure.
    waypoints : sequence, optional
        Load waypoints to mark: positions (3,), ``planner.mission.Waypoint`` objects or dicts
        with ``position`` (m).
    endpoints : bool
        Mark the first ("start") and last ("goal") load positions.

    Returns
    -------
    Figure
    """
    xL = _arr(samples, "xL", (3,))
    xQ = _arr(samples, "xQ", (3,))
    R = _arr(samples, "R", (3, 3))
    if ax is None:
        fig = _new_figure((6.5, 5.5))
        ax = fig.add_subplot(projection="3d")
    else:
        fig = ax.figure
    ax.plot(xL[:, 0], xL[:, 1], xL[:, 2], color=LOAD_COLOR, lw=1.5, label="load $x_L$")
    ax.plot(xQ[:, 0], xQ[:, 1], xQ[:, 2], color=QUAD_COLOR, lw=1.2, label="quadrotor $x_Q$")
    pts = [xL, xQ]
    if n_vehicles > 0 and len(xL):
        for i in np.unique(np.linspace(0, len(xL) - 1, int(n_vehicles)).round().astype(int)):
            draw_vehicle(ax, xQ[i], R[i], xL[i], arm_length=arm_length)
    for c, r in _obstacle_list(obstacles):
        _draw_sphere(ax, c, r)
        pts.append(np.stack([c - r, c + r]))
    wp = _waypoint_array(waypoints)
    if len(wp):
        ax.plot(wp[:, 0], wp[:, 1], wp[:, 2], "x", color="k", ms=7, mew=1.5, ls="none",
                label="waypoints")
        pts.append(wp)
    if endpoints:
        ax.plot([xL[0, 0]], [xL[0, 1]], [xL[0, 2]], "s", color="green", ms=6, label="start")
        ax.plot([xL[-1, 0]], [xL[-1, 1]], [xL[-1, 2]], "*", color="green", ms=9, label="goal")
    _set_equal_3d(ax, np.concatenate(pts))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize="small")
    if title:
        ax.set_title(title)
    return fig


# --------------------------------------------------------------------------- time series
def _hline(ax, y, color, ls, label):
    if y is not None:
        ax.axhline(float(y), color=color, ls=ls, lw=1.0, label=label)


def _draw_time_series(axs: Sequence, samples: Mapping, limits: dict) -> None:
    s = derived_signals(samples)
    t = s["t"]
    a = axs[0]
    a.plot(t, s["f"], color="k", label="thrust $f$")
    _hline(a, limits.get("thrust_max"), LIMIT_COLOR, "--", "thrust_min/max")
    _hline(a, limits.get("thrust_min"), LIMIT_COLOR, "--", None)
    _hline(a, limits.get("thrust_upper"), RESERVE_COLOR, ":", "reserved bounds")
    _hline(a, limits.get("thrust_lower"), RESERVE_COLOR, ":", None)
    if "rotor_1" in samples:          # rotor model: each rotor's thrust A^-1 (f, M)
        for i in range(1, 5):
            a.plot(t, np.asarray(samples[f"rotor_{i}"], dtype=float), lw=0.8, alpha=0.8,
                   label="rotors $f_1..f_4$" if i == 1 else None)
        _hline(a, limits.get("rotor_thrust_max"), LIMIT_COLOR, "-.", "rotor min/max")
        _hline(a, limits.get("rotor_thrust_min"), LIMIT_COLOR, "-.", None)
        _hline(a, limits.get("rotor_upper"), RESERVE_COLOR, "-.", "rotor reserved")
        _hline(a, limits.get("rotor_lower"), RESERVE_COLOR, "-.", None)
    a.set_ylabel("thrust (N)")
    a = axs[1]
    a.plot(t, s["tension"], color=LOAD_COLOR, label="tension $T$")
    _hline(a, limits.get("tension_min"), LIMIT_COLOR, "--", "tension_min")
    a.set_ylabel("tension (N)")
    a = axs[2]
    a.plot(t, s["tilt_deg"], color=QUAD_COLOR, label="tilt $\\angle(Re_3, e_3)$")
    a.plot(t, s["cable_angle_deg"], color=LOAD_COLOR, label="cable $\\angle(-q, e_3)$")
    _hline(a, limits.get("max_tilt_deg"), QUAD_COLOR, "--", "max_tilt_deg")
    _hline(a, limits.get("max_cable_angle_deg"), LOAD_COLOR, "--", "max_cable_angle_deg")
    a.set_ylabel("angle (deg)")
    a = axs[3]
    a.plot(t, s["body_rate"], color="purple", label="$\\|\\Omega\\|$")
    _hline(a, limits.get("max_body_rate"), LIMIT_COLOR, "--", "max_body_rate")
    a.set_ylabel("body rate (rad/s)")
    a = axs[4]
    a.plot(t, s["load_speed"], color=LOAD_COLOR, label="$\\|v_L\\|$")
    _hline(a, limits.get("max_load_speed"), LIMIT_COLOR, "--", "max_load_speed")
    a.set_ylabel("load speed (m/s)")
    a.set_xlabel("t (s)")
    for a in axs:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize="x-small")
    for a in axs[:-1]:
        a.tick_params(labelbottom=False)


def time_series(samples: Mapping, limits=None, *, title: str | None = None) -> Figure:
    """Five stacked panels against time: thrust, tension, tilt and cable angle, body rate,
    load speed, each with its limit when ``limits`` sets it.

    Parameters
    ----------
    samples : mapping
        ``t``, ``f``, ``tension``, ``R``, ``q``, ``Omega``, ``vL``.
    limits : Limits or dict, optional
        A ``planner.mission.Limits`` or the sidecar's ``limits`` dict (see
        :func:`normalize_limits`).

    Returns
    -------
    Figure
        Five axes sharing the time axis.
    """
    lim = normalize_limits(limits)
    fig = _new_figure((7.5, 9.0))
    axs = fig.subplots(5, 1, sharex=True)
    _draw_time_series(axs, samples, lim)
    if title:
        fig.suptitle(title)
    return fig


def _plan_title(sidecar: Mapping) -> str:
    solver = sidecar.get("solver") or {}
    name = sidecar.get("mission") or sidecar.get("name")
    if isinstance(name, Mapping):
        name = name.get("name")
    parts = [str(name)] if name else []
    if "duration" in sidecar:
        parts.append(f"duration {float(sidecar['duration']):.3f} s")
    status = solver.get("status")
    if status is not None or "success" in solver:
        ok = solver.get("success")
        parts.append(f"status {status}" + ("" if ok is None else (" (success)" if ok
                                                                    else " (FAILED)")))
    mode = (sidecar.get("objective") or {}).get("mode") if isinstance(
        sidecar.get("objective"), Mapping) else None
    if mode:
        parts.append(mode)
    return ", ".join(parts) if parts else "planned trajectory"


def plan_figure(samples: Mapping, sidecar: Mapping | None = None, *, n_vehicles: int = 8,
                obstacles=None) -> Figure:
    """The dashboard of ``slung plan --plot`` and ``slung plot``.

    Left: :func:`paths_3d` (load and quadrotor paths, vehicle snapshots, obstacles).  Right:
    the five panels of :func:`time_series` with the sidecar's limits.  The title gives the
    mission name (when the sidecar has one), the duration and the solver status.

    Parameters
    ----------
    samples : mapping
        Trajectory samples (see module docstring).
    sidecar : mapping, optional
        The sidecar JSON dict (``limits``, ``duration``, ``solver``; optional ``name``,
        ``objective.mode``, ``waypoints`` and ``obstacles``, drawn when present).
    obstacles : sequence, optional
        Overrides ``sidecar["obstacles"]``.

    Returns
    -------
    Figure
        Six axes: one 3D, five time series.
    """
    sidecar = dict(sidecar or {})
    lim = normalize_limits(sidecar.get("limits"))
    obs = obstacles if obstacles is not None else sidecar.get("obstacles")
    fig = _new_figure((14.0, 8.5))
    # an empty middle column keeps the 3D z label clear of the time-series labels
    gs = fig.add_gridspec(5, 3, width_ratios=(1.25, 0.06, 1.0))
    ax3 = fig.add_subplot(gs[:, 0], projection="3d")
    paths_3d(samples, n_vehicles=n_vehicles, obstacles=obs, ax=ax3,
             waypoints=sidecar.get("waypoints"))
    axs = [fig.add_subplot(gs[i, 2]) for i in range(5)]
    for a in axs[1:]:
        a.sharex(axs[0])
    _draw_time_series(axs, samples, lim)
    fig.suptitle(_plan_title(sidecar))
    return fig
