r"""Plots of planned and simulated flights of a quadrotor with a cable-suspended load.

Every function returns a :class:`matplotlib.figure.Figure` built without pyplot (so nothing
depends on, or changes, the interactive backend) and never calls ``show()``.  Save with
``fig.savefig(path)``; in a notebook, a returned figure is displayed inline.

Inputs are the *samples* dictionaries used throughout slung (``PlanResult.samples(dt)``,
``FlatnessMap.at``, ``planner.csvio.read_trajectory_files(...).samples``): arrays keyed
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

import os
import shutil
import tempfile
from dataclasses import is_dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from dynamics.errors import InvalidInputError

__all__ = [
    "normalize_limits", "derived_signals", "draw_vehicle", "paths_3d", "time_series",
    "plan_figure", "samples_from_simulation", "tracking_errors", "error_plots", "animate",
    "replace_atomically",
]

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
                                             "max_cable_angle_deg", "max_load_speed")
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


# --------------------------------------------------------------------------- tracking errors
def samples_from_simulation(result, t_max: float | None = None) -> dict:
    """A samples dict (as the planner's) from a ``dynamics.simulate.SimulationResult``.

    ``t``, ``xL``, ``vL``, ``xQ``, ``vQ``, ``q``, ``omega``, ``R`` (N, 3, 3), ``Omega`` from
    ``result.full`` (layout [x_L, v_L, x_Q, v_Q, q, omega, R row-major, Omega]), ``f`` and
    ``M`` from ``result.inputs`` and ``tension`` (N), so :func:`paths_3d`, :func:`time_series`
    and :func:`animate` draw simulated flights too.  ``t_max`` (s) keeps ``t <= t_max``.
    """
    t = np.asarray(result.t, dtype=float).ravel()
    X = np.asarray(result.full, dtype=float)
    if X.ndim != 2 or X.shape != (t.size, 30):
        raise InvalidInputError(f"result.full must have shape ({t.size}, 30), got {X.shape}")
    keep = slice(None) if t_max is None else t <= float(t_max) + 1e-12
    U = np.asarray(result.inputs, dtype=float)
    out = {"t": t, "xL": X[:, 0:3], "vL": X[:, 3:6], "xQ": X[:, 6:9], "vQ": X[:, 9:12],
           "q": X[:, 12:15], "omega": X[:, 15:18], "R": X[:, 18:27].reshape(-1, 3, 3),
           "Omega": X[:, 27:30], "f": U[:, 0], "M": U[:, 1:4],
           "tension": np.asarray(result.tension, dtype=float).ravel()}
    return {k: v[keep] for k, v in out.items()}


def _project_so3(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.ones((M.shape[0], 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[:, None, :]) @ Vt


def _reference_at(reference_samples: Mapping, t: np.ndarray) -> dict:
    """Reference xL, q, R at times ``t`` (linear interpolation when the grids differ; q is
    renormalised and R projected back onto SO(3))."""
    tr = np.asarray(reference_samples["t"], dtype=float).ravel()
    xL = _arr(reference_samples, "xL", (3,))
    q = _arr(reference_samples, "q", (3,))
    R = _arr(reference_samples, "R", (3, 3))
    if tr.shape == t.shape and np.allclose(tr, t, rtol=0, atol=1e-12):
        return {"xL": xL, "q": q, "R": R}
    if t.min() < tr[0] - 1e-9 or t.max() > tr[-1] + 1e-9:
        raise InvalidInputError(f"reference samples cover [{tr[0]:g}, {tr[-1]:g}] s, the "
                                f"simulation [{t.min():g}, {t.max():g}] s")

    def interp(a):
        flat = a.reshape(len(tr), -1)
        return np.stack([np.interp(t, tr, flat[:, j]) for j in range(flat.shape[1])],
                        axis=1).reshape((len(t),) + a.shape[1:])

    qi = interp(q)
    qi /= np.linalg.norm(qi, axis=1, keepdims=True)
    return {"xL": interp(xL), "q": qi, "R": _project_so3(interp(R))}


def tracking_errors(result, reference_samples: Mapping) -> dict:
    r"""Tracking errors of a simulation against reference samples.

    Parameters
    ----------
    result : SimulationResult
        ``t`` (N,) and ``full`` (N, 30) = [x_L, v_L, x_Q, v_Q, q, omega, R (row-major), Omega].
    reference_samples : mapping
        ``t``, ``xL``, ``q``, ``R`` of the desired trajectory (e.g. ``FlatnessMap.at`` at the
        simulation times, or on any grid covering them: it is then interpolated).

    Returns
    -------
    dict
        ``t`` (s), ``ex`` (N, 3) = x_L - x_Ld (eq. 19, m), ``ex_norm`` (m),
        ``psi_R`` = 1/2 tr(I - R_d^T R) and ``psi_q`` = 1 - q_d . q (Section IV, both in [0, 2]).
    """
    t = np.asarray(result.t, dtype=float).ravel()
    X = np.asarray(result.full, dtype=float)
    if X.ndim != 2 or X.shape[1] != 30 or X.shape[0] != t.size:
        raise InvalidInputError(f"result.full must have shape ({t.size}, 30), got {X.shape}")
    ref = _reference_at(reference_samples, t)
    xL = X[:, 0:3]
    q = X[:, 12:15]
    R = X[:, 18:27].reshape(-1, 3, 3)
    ex = xL - ref["xL"]
    psi_R = 0.5 * (3.0 - np.einsum("nij,nij->n", ref["R"], R))
    psi_q = 1.0 - np.einsum("ni,ni->n", ref["q"], q)
    return {"t": t, "ex": ex, "ex_norm": np.linalg.norm(ex, axis=1), "psi_R": psi_R,
            "psi_q": psi_q}


def error_plots(result, reference_samples: Mapping, *, title: str | None = None,
                components: bool = True, commanded: Mapping | None = None) -> Figure:
    """Load position error (paper Fig. 5) and the configuration errors Psi_R, Psi_q (Fig. 6).

    Parameters
    ----------
    result : SimulationResult
    reference_samples : mapping
        See :func:`tracking_errors`.
    components : bool
        Also plot the x, y, z components of the position error.
    commanded : mapping, optional
        Errors against the controller's *commands* R_c, q_c (what the paper's Fig. 6 shows),
        e.g. the ``Psi_R``, ``Psi_q`` outputs of a controller's monitor: keys ``t`` (s),
        ``Psi_R``, ``Psi_q`` (N,).  Drawn solid; the errors against the reference's R_d, q_d
        are then drawn dashed.

    Returns
    -------
    Figure
        Three axes: position error (m), Psi_R, Psi_q against time (s).
    """
    e = tracking_errors(result, reference_samples)
    fig = _new_figure((7.5, 7.0))
    axs = fig.subplots(3, 1, sharex=True)
    a = axs[0]
    if components:
        colors = ("tab:blue", "tab:orange", "tab:green")
        for j, (lab, c) in enumerate(zip("xyz", colors, strict=True)):
            a.plot(e["t"], e["ex"][:, j], color=c, lw=0.9, label=f"$e_{{x,{lab}}}$")
    a.plot(e["t"], e["ex_norm"], color="k", lw=1.4, label="$\\|x_L - x_{L,d}\\|$")
    a.set_ylabel("load position error (m)")
    ls = "-"
    if commanded is not None:
        tc = np.asarray(commanded["t"], dtype=float).ravel()
        axs[1].plot(tc, np.asarray(commanded["Psi_R"], dtype=float).ravel(), color=QUAD_COLOR,
                    label="$\\Psi_R(R, R_c)$")
        axs[2].plot(tc, np.asarray(commanded["Psi_q"], dtype=float).ravel(), color=LOAD_COLOR,
                    label="$\\Psi_q(q, q_c)$")
        ls = "--"
    axs[1].plot(e["t"], e["psi_R"], color=QUAD_COLOR, ls=ls, label="$\\Psi_R(R, R_d)$")
    axs[1].set_ylabel("$\\Psi_R$")
    axs[2].plot(e["t"], e["psi_q"], color=LOAD_COLOR, ls=ls, label="$\\Psi_q(q, q_d)$")
    axs[2].set_ylabel("$\\Psi_q$")
    axs[2].set_xlabel("t (s)")
    for a in axs:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


# --------------------------------------------------------------------------- animation
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def replace_atomically(tmp: str, path: str) -> None:
    """Rename the finished temporary file ``tmp`` onto ``path``.

    ``tempfile.mkstemp`` creates files readable by the owner only; the result gets the
    permissions of a normally created file (0666 minus the umask) first.
    """
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)


def _atomic_target(path: str) -> tuple[str, str]:
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise InvalidInputError(f"output directory does not exist: {d}")
    suffix = os.path.splitext(path)[1].lower()
    fd, tmp = tempfile.mkstemp(prefix=".slung-", suffix=suffix, dir=d)
    os.close(fd)
    return path, tmp


def animate(samples: Mapping, path, fps: int = 25, *, speed: float = 1.0, obstacles=None,
            arm_length: float = 0.15, dpi: int = 80, trail: bool = True,
            figsize=(6.0, 5.0), max_frames: int = 2000, title: str | None = None) -> str:
    """Animate the flight and write it to ``path`` (GIF via Pillow, MP4 via ffmpeg).

    Frame ``k`` shows the sample nearest to ``t0 + k speed / fps``; the last frame is the final
    sample.  The file is written atomically (temporary file in the same directory, renamed).

    Parameters
    ----------
    samples : mapping
        ``t``, ``xL``, ``xQ``, ``R`` (see module docstring).
    path : str or PathLike
        Output file, ``.gif`` or ``.mp4`` (the latter needs ``ffmpeg`` on PATH).
    fps : int
        Frames per second of the output (1..120).
    speed : float
        Playback speed (1 = real time, 2 = twice as fast), > 0.
    max_frames : int
        Upper bound on the frame count (error when exceeded: lower fps or raise speed).

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    InvalidInputError
        Unknown suffix, ffmpeg missing for ``.mp4``, bad fps/speed, malformed samples.
    """
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in ANIMATION_FORMATS:
        raise InvalidInputError(f"animation output must end in one of "
                                f"{', '.join(ANIMATION_FORMATS)}, got {path!r}")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise InvalidInputError("writing .mp4 needs ffmpeg, which is not on PATH; "
                                "write a .gif instead")
    if isinstance(fps, bool) or int(fps) != fps or not 1 <= fps <= 120:
        raise InvalidInputError(f"fps must be an integer in 1..120, got {fps!r}")
    if not (np.isfinite(speed) and speed > 0):
        raise InvalidInputError(f"speed must be > 0, got {speed!r}")
    t = np.asarray(samples["t"], dtype=float).ravel()
    xL = _arr(samples, "xL", (3,))
    xQ = _arr(samples, "xQ", (3,))
    R = _arr(samples, "R", (3, 3))
    if t.size < 2 or not (len(xL) == len(xQ) == len(R) == t.size):
        raise InvalidInputError("animation needs at least 2 samples with matching rows")
    n_frames = int(np.floor((t[-1] - t[0]) * fps / speed)) + 1
    if n_frames > max_frames:
        raise InvalidInputError(f"{n_frames} frames exceed max_frames={max_frames}; lower fps "
                                f"or raise speed")
    tf = np.minimum(t[0] + np.arange(n_frames) * speed / fps, t[-1])
    idx = np.clip(np.searchsorted(t, tf), 0, t.size - 1)
    left = np.clip(idx - 1, 0, t.size - 1)
    idx = np.where(np.abs(t[left] - tf) <= np.abs(t[idx] - tf), left, idx)
    if idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)

    fig = Figure(figsize=figsize, dpi=dpi)
    ax = fig.add_subplot(projection="3d")
    pts = [xL, xQ + arm_length, xQ - arm_length]
    for c, r in _obstacle_list(obstacles):
        _draw_sphere(ax, c, r)
        pts.append(np.stack([c - r, c + r]))
    ax.plot(xL[:, 0], xL[:, 1], xL[:, 2], color=LOAD_COLOR, lw=0.6, alpha=0.3)
    ax.plot(xQ[:, 0], xQ[:, 1], xQ[:, 2], color=QUAD_COLOR, lw=0.6, alpha=0.3)
    _set_equal_3d(ax, np.concatenate(pts))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    trail_L, = ax.plot([], [], [], color=LOAD_COLOR, lw=1.5)
    trail_Q, = ax.plot([], [], [], color=QUAD_COLOR, lw=1.2)
    text = ax.text2D(0.02, 0.95, "", transform=ax.transAxes)
    if title:
        ax.set_title(title)
    current: list = []

    def update(k):
        i = int(idx[k])
        for a in current:
            a.remove()
        current.clear()
        current.extend(draw_vehicle(ax, xQ[i], R[i], xL[i], arm_length=arm_length))
        if trail:
            trail_L.set_data_3d(xL[: i + 1, 0], xL[: i + 1, 1], xL[: i + 1, 2])
            trail_Q.set_data_3d(xQ[: i + 1, 0], xQ[: i + 1, 1], xQ[: i + 1, 2])
        text.set_text(f"t = {t[i]:.2f} s")
        return current + [trail_L, trail_Q, text]

    anim = FuncAnimation(fig, update, frames=len(idx), blit=False)
    writer = PillowWriter(fps=int(fps)) if suffix == ".gif" else FFMpegWriter(fps=int(fps))
    path, tmp = _atomic_target(path)
    try:
        anim.save(tmp, writer=writer, dpi=dpi)
        replace_atomically(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
