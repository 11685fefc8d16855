r"""Closed-loop verification: fly a flat reference with the hybrid geometric controller.

:func:`verify` builds the initial state of the reference at ``t = 0`` from the flatness map
(optionally perturbed), simulates the hybrid system (:func:`dynamics.simulate.simulate`) with
:class:`~controllers.hybrid.HybridController` (Prop. 3 with the cable taut, Lee et al. 2010
while slack), and reports tracking metrics against tolerances. The simulated vehicle can
differ from the controller's model (``load_mass_error``, ``cable_length_error``): the controller
always uses the nominal parameters.

:func:`verify_file` does the same for a trajectory file (``OUT.csv`` + sidecar, the
trajectory rebuilt exactly from the sidecar's ``"trajectory"`` entry), :func:`verify_result`
for a planner result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from dynamics.errors import InvalidInputError, TrajectoryFileError
from dynamics.params import VehicleParams

from .gains import DERIVATIVE_MODES, ControllerOptions

__all__ = ["VerifyOptions", "VerificationReport", "verify", "verify_file", "verify_result",
           "initial_state", "VERIFY_STATUSES"]

#: Possible values of :attr:`VerificationReport.status`.
VERIFY_STATUSES = ("passed", "failed", "simulation_failed")


def _num(name: str, value: Any, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    rng = (f"{'(' if lo_open else '['}{'-inf' if lo is None else f'{lo:g}'}, "
           f"{'inf' if hi is None else f'{hi:g}'})")
    if isinstance(value, bool):
        raise InvalidInputError(f"VerifyOptions.{name} must be a number in {rng}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"VerifyOptions.{name} must be a number in {rng}, got {value!r}") from None
    bad = (not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo))
           or (hi is not None and v >= hi))
    if bad:
        raise InvalidInputError(f"VerifyOptions.{name} must be in {rng}, got {value!r}")
    return v


@dataclass(frozen=True)
class VerifyOptions:
    """Options of :func:`verify` (validated; errors name the field and its allowed range).

    Parameters
    ----------
    load_mass_error : float
        Fractional error of the simulated load mass, > -1: 0.2 flies a vehicle with
        ``1.2 m_L`` while the controller uses ``m_L``.
    cable_length_error : float
        Fractional error of the simulated cable length, in (-1, 1).
    position_offset : float or 3-sequence
        Initial load position offset, m. A number is a distance along a random direction
        (``seed``); a 3-vector is used as is.
    attitude_offset_deg : float
        Initial quadrotor attitude offset, deg in [0, 180): a rotation about a random axis
        (``seed``).
    seed : int
        Seed of the random perturbation directions (deterministic).
    max_error : float
        Tolerance on the maximum load position error after ``settle_time``, m (> 0).
    final_error : float or None
        Tolerance on the final load position error, m (> 0; None: not checked).
    settle_time : float
        Time after which ``max_error`` applies, s (>= 0; default 0: the whole flight).
    dt : float
        Simulation step, s, in (0, 0.01].
    saturate : bool
        Clip the thrust to the limits, or to ``f >= 0`` when no limits are given (default;
        ``False``: the raw thrust command, see :class:`ControllerOptions`).
    derivatives : {"nominal", "computed", "model"}
        Command-derivative choice of the controller (see :class:`ControllerOptions`).
    extra_time : float
        Keep flying after the reference's end (holding its final value), s (>= 0).
    """

    load_mass_error: float = 0.0
    cable_length_error: float = 0.0
    position_offset: Any = 0.0
    attitude_offset_deg: float = 0.0
    seed: int = 0
    max_error: float = 0.05
    final_error: float | None = None
    settle_time: float = 0.0
    dt: float = 1e-3
    saturate: bool = True
    derivatives: str = "computed"
    extra_time: float = 0.0

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "load_mass_error", _num("load_mass_error", self.load_mass_error, lo=-1.0,
                                           lo_open=True))
        set_(self, "cable_length_error", _num("cable_length_error", self.cable_length_error,
                                              lo=-1.0, hi=1.0, lo_open=True))
        po = self.position_offset
        if np.ndim(po) == 0:
            set_(self, "position_offset", _num("position_offset", po, lo=0.0))
        else:
            try:
                arr = np.array(po, dtype=float).reshape(3)
            except (TypeError, ValueError):
                raise InvalidInputError("VerifyOptions.position_offset must be a distance (m) "
                                        f"or a 3-vector, got {po!r}") from None
            if not np.all(np.isfinite(arr)):
                raise InvalidInputError("VerifyOptions.position_offset must be finite")
            set_(self, "position_offset", tuple(float(v) for v in arr))
        set_(self, "attitude_offset_deg", _num("attitude_offset_deg", self.attitude_offset_deg,
                                               lo=0.0, hi=180.0))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise InvalidInputError(f"VerifyOptions.seed must be an integer >= 0, got "
                                    f"{self.seed!r}")
        set_(self, "max_error", _num("max_error", self.max_error, lo=0.0, lo_open=True))
        set_(self, "final_error", _num("final_error", self.final_error, lo=0.0, lo_open=True,
                                       allow_none=True))
        set_(self, "settle_time", _num("settle_time", self.settle_time, lo=0.0))
        set_(self, "dt", _num("dt", self.dt, lo=0.0, hi=0.01 + 1e-15, lo_open=True))
        if not isinstance(self.saturate, bool):
            raise InvalidInputError(f"VerifyOptions.saturate must be True or False, got "
                                    f"{self.saturate!r}")
        if self.derivatives not in DERIVATIVE_MODES:
            raise InvalidInputError(f"VerifyOptions.derivatives must be one of "
                                    f"{', '.join(DERIVATIVE_MODES)}, got {self.derivatives!r}")
        set_(self, "extra_time", _num("extra_time", self.extra_time, lo=0.0))

    def replace(self, **changes) -> "VerifyOptions":
        """A validated copy with some fields changed."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        unknown = [k for k in changes if k not in d]
        if unknown:
            raise InvalidInputError(f"unknown VerifyOptions field {unknown[0]!r}; allowed: "
                                    f"{', '.join(d)}")
        d.update(changes)
        return VerifyOptions(**d)


#: Largest load-position misfit (m) accepted when a CSV without an exact spline is fitted:
#: 5 mm is a tenth of the 5 cm default tracking tolerance, so the fit cannot hide a failure
#: (the misfit is printed; a flat plan's own CSV fits to ~1e-9 m).
FIT_TOLERANCE = 5e-3


def _trajectory_from_samples(samples: Mapping, path: str):
    """C^6 least-squares fit of the CSV rows (sidecar without ``trajectory``, e.g. collocation)."""
    import sys

    from planner.trajectory import FlatTrajectory

    traj, misfit = FlatTrajectory.fit_samples(samples["t"], samples["xL"], samples["vL"],
                                              samples["aL"], samples["psi"])
    if misfit > FIT_TOLERANCE:
        raise TrajectoryFileError(
            f"{path}: no exact 'trajectory' in the sidecar and a C^6 spline fit of the CSV misses "
            f"x_L by {misfit * 1e3:.3g} mm (> {FIT_TOLERANCE * 1e3:g} mm); cannot verify it")
    print(f"slung: note: {path} has no exact spline; verifying against a C^6 least-squares fit "
          f"of its rows (max misfit {misfit * 1e3:.3g} mm)", file=sys.stderr)
    return traj


@dataclass(frozen=True, eq=False)
class VerificationReport:
    """Result of :func:`verify` (frozen).

    Attributes
    ----------
    success : bool
        Simulation completed and every tolerance holds.
    status : str
        ``"passed"``, ``"failed"`` (a tolerance is exceeded) or ``"simulation_failed"``.
    message : str
        One-line summary (names the violated tolerance).
    stats : dict
        ``wall_time`` (s), ``steps``, ``events``, ``real_time_factor`` (simulated s per wall
        s), ``sim_path``.
    metrics : dict
        ``load_error_rms``, ``load_error_max``, ``load_error_max_settled``,
        ``load_error_final`` (m); ``Psi_R_max``, ``Psi_R_final``, ``Psi_q_max``,
        ``Psi_q_final`` (against the controller's commands, taut samples for ``Psi_q``);
        ``min_tension``, ``peak_thrust`` (N); ``slack_time``, ``saturation_time`` (s);
        ``events`` (mode switches).
    simulation : SimulationResult
    t : ndarray (N,)
        Sample times, s.
    load_error : ndarray (N,)
        ``|x_L - x_L^d|`` along the flight, m.
    reference_xL : ndarray (N, 3)
        Reference load positions at the sample times, m.
    monitor : dict
        The controller's monitor arrays (``Psi_R``, ``Psi_q``, ``e_x``, ...).
    options : VerifyOptions
    """

    success: bool
    status: str
    message: str
    stats: dict
    metrics: dict
    simulation: Any
    t: np.ndarray
    load_error: np.ndarray
    reference_xL: np.ndarray
    monitor: dict = field(default_factory=dict)
    options: Any = None

    @property
    def passed(self) -> bool:
        """Alias of :attr:`success`."""
        return self.success

    def sample(self, t) -> dict:
        """Interpolated flight at times ``t`` (s): ``full`` state (30,) or (M, 30) from
        :meth:`SimulationResult.sample` and the load error (m)."""
        full = self.simulation.sample(t)
        err = np.interp(np.asarray(t, dtype=float), self.t, self.load_error)
        return {"full": full, "load_error": err}

    def to_text(self) -> str:
        """Multi-line human-readable report (the ``slung verify`` output)."""
        m = self.metrics
        o = self.options
        lines = [
            f"verification {self.status.upper()}: {self.message}",
            f"  perturbations  load mass {o.load_mass_error:+.0%}, cable length "
            f"{o.cable_length_error:+.0%}, position offset {_fmt_offset(o.position_offset)}, "
            f"attitude offset {o.attitude_offset_deg:g} deg (seed {o.seed})",
            f"  controller     hybrid (Prop. 3 taut / Lee 2010 slack), derivatives "
            f"{o.derivatives}, thrust saturation {'on' if o.saturate else 'off'}, "
            f"dt {o.dt * 1e3:g} ms",
            f"  load error     max {m['load_error_max'] * 1e3:.3f} mm, rms "
            f"{m['load_error_rms'] * 1e3:.3f} mm, final {m['load_error_final'] * 1e3:.3f} mm "
            f"(tolerance max {o.max_error * 1e3:g} mm after {o.settle_time:g} s"
            + (f", final {o.final_error * 1e3:g} mm" if o.final_error is not None else "") + ")",
            f"  attitude       Psi_R max {m['Psi_R_max']:.3g}, final {m['Psi_R_final']:.3g}; "
            f"Psi_q max {m['Psi_q_max']:.3g}, final {m['Psi_q_final']:.3g}",
            f"  tension        min {m['min_tension']:.4g} N; slack for {m['slack_time']:.3f} s "
            f"({m['events']} mode switches)",
            f"  thrust         peak {m['peak_thrust']:.4g} N; saturated for "
            f"{m['saturation_time']:.3f} s",
            f"  simulation     {self.simulation.message}; {self.stats['wall_time']:.2f} s wall "
            f"({self.stats['real_time_factor']:.0f}x real time)",
        ]
        return "\n".join(lines)

    def summary(self) -> str:
        """Alias of :meth:`to_text` (used by ``slung plan --verify``)."""
        return self.to_text()


def _fmt_offset(po) -> str:
    if isinstance(po, tuple):
        return "(" + ", ".join(f"{v:g}" for v in po) + ") m"
    return f"{po:g} m"


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def initial_state(reference, params: VehicleParams, *, position_offset=0.0,
                  attitude_offset_deg: float = 0.0, seed: int = 0) -> np.ndarray:
    """Taut initial state (24,) of a flat reference at ``t = 0`` (flatness map), perturbed.

    Parameters
    ----------
    reference : FlatReference
    params : VehicleParams
        Vehicle used by the flatness map (the nominal one).
    position_offset : float or (3,) array
        Load (and quadrotor) position offset, m: a distance along a random direction, or a
        vector.
    attitude_offset_deg : float
        Rotation of ``R(0)`` about a random body axis, deg.
    seed : int
        Seed of the random directions (position first, then attitude axis).

    The taut state stores ``q`` (not ``x_Q``), so it is valid for any cable length.
    """
    from dynamics.flatness import FlatnessMap
    from dynamics.so3 import expm_so3
    from dynamics.state import taut_state

    fm = FlatnessMap(params).at(reference, [0.0])
    rng = np.random.default_rng(seed)
    d_pos = _random_unit(rng)
    d_att = _random_unit(rng)
    po = position_offset
    off = np.asarray(po, dtype=float).reshape(3) if np.ndim(po) else float(po) * d_pos
    R0 = fm["R"][0] @ expm_so3(np.deg2rad(float(attitude_offset_deg)) * d_att)
    return taut_state(fm["xL"][0] + off, fm["vL"][0], fm["q"][0], fm["omega"][0], R0,
                      fm["Omega"][0])


def _limits_tuple(limits) -> tuple[float, float] | None:
    if limits is None:
        return None
    if isinstance(limits, Mapping):
        lo, hi = limits.get("thrust_min"), limits.get("thrust_max")
    else:
        lo, hi = getattr(limits, "thrust_min", None), getattr(limits, "thrust_max", None)
    if lo is None or hi is None:
        raise InvalidInputError("limits must provide thrust_min and thrust_max (N)")
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise InvalidInputError(f"limits: need 0 <= thrust_min < thrust_max, got {lo:g}, {hi:g}")
    return lo, hi


class _Extended:
    """The reference held at its final value after ``duration`` (for ``extra_time``)."""

    def __init__(self, reference, duration: float):
        self.reference = reference
        self.duration = duration
        self._T = float(reference.duration)

    def flat_derivatives(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X, P = self.reference.flat_derivatives(np.minimum(t, self._T))
        X, P = np.array(X, dtype=float), np.array(P, dtype=float)
        after = t > self._T
        if np.any(after):
            X[after, :, 1:] = 0.0
            P[after, 1:] = 0.0
        return X, P


def verify(reference, params: VehicleParams, options: VerifyOptions | None = None, *,
           limits=None, planned_samples: Mapping | None = None,
           controller_gains: Mapping | None = None) -> VerificationReport:
    """Fly ``reference`` in closed loop and check the tracking against tolerances.

    Parameters
    ----------
    reference : FlatReference
        ``duration`` (s) and ``flat_derivatives(t)``.
    params : VehicleParams
        Nominal vehicle (the controller's model and the planned vehicle).
    options : VerifyOptions, optional
    limits : Limits or mapping, optional
        ``thrust_min``/``thrust_max`` (N) for the saturation (``options.saturate``) and the
        saturation time.
    planned_samples : mapping, optional
        Planned samples (``'t'``, ``'xL'``) to compare with; the reference itself is the
        default (they agree for a planner's exact CSV).
    controller_gains : mapping, optional
        Keyword arguments for :class:`~controllers.hybrid.HybridController` (gain objects).

    Returns
    -------
    VerificationReport

    Raises
    ------
    InvalidInputError
        Bad reference, parameters or options.
    """
    from dynamics.flatness import FlatnessMap
    from dynamics.simulate import simulate

    from .hybrid import HybridController

    options = options or VerifyOptions()
    if not isinstance(options, VerifyOptions):
        raise InvalidInputError(f"options must be a VerifyOptions, got {type(options).__name__}")
    if not isinstance(params, VehicleParams):
        raise InvalidInputError(f"params must be a VehicleParams, got {type(params).__name__}")
    T = float(getattr(reference, "duration", float("nan")))
    if not (math.isfinite(T) and T > 0):
        raise InvalidInputError(f"reference.duration must be a finite number > 0 s, got {T!r}")
    lim = _limits_tuple(limits)
    t_final = T + options.extra_time
    ref = _Extended(reference, t_final) if options.extra_time > 0 else reference

    copts = ControllerOptions(derivatives=options.derivatives,
                              saturate=options.saturate,
                              thrust_min=lim[0] if lim else 0.0,
                              thrust_max=lim[1] if lim else math.inf)
    ctrl = HybridController(params, ref, options=copts, **dict(controller_gains or {}))
    plant = params.replace(load_mass=params.load_mass * (1.0 + options.load_mass_error),
                           cable_length=params.cable_length * (1.0 + options.cable_length_error))
    x0 = initial_state(reference, params, position_offset=options.position_offset,
                       attitude_offset_deg=options.attitude_offset_deg, seed=options.seed)
    sim = simulate(plant, x0, "taut", ctrl, t_final, dt=options.dt)
    t = np.asarray(sim.t)
    if planned_samples is not None:
        tp = np.asarray(planned_samples["t"], dtype=float)
        xp = np.asarray(planned_samples["xL"], dtype=float)
        xd = np.column_stack([np.interp(np.minimum(t, tp[-1]), tp, xp[:, k]) for k in range(3)])
    else:
        xd = FlatnessMap(params).at(ref, t)["xL"]
    err = np.linalg.norm(sim.x_L - xd, axis=1)
    taut = sim.taut.astype(float)
    mon = ctrl.monitor(t, sim.full, taut)
    finite = np.isfinite(err)
    w = np.diff(t)                    # sample i holds over [t_i, t_{i+1})
    w = np.append(w, 0.0)
    mask_t = sim.taut
    f_cmd = mon["f_cmd"]
    lo, hi = lim if lim is not None else (0.0, math.inf)
    sat_mask = (f_cmd < lo) | (f_cmd > hi)
    settled = t >= options.settle_time - 1e-12
    e_fin = np.where(finite, err, np.inf)

    def _mx(a, m=None):
        a = np.asarray(a, float)
        a = a[m] if m is not None else a
        return float(np.max(a)) if a.size else float("nan")

    metrics = {
        "load_error_rms": float(np.sqrt(np.sum(w * e_fin ** 2) / max(np.sum(w), 1e-300)))
        if np.all(finite) else float("inf"),
        "load_error_max": _mx(e_fin),
        "load_error_max_settled": _mx(e_fin, settled),
        "load_error_final": float(e_fin[-1]),
        "Psi_R_max": _mx(mon["Psi_R"]),
        "Psi_R_final": float(mon["Psi_R"][-1]),
        "Psi_q_max": _mx(mon["Psi_q"], mask_t),
        "Psi_q_final": float(mon["Psi_q"][-1]),
        "min_tension": float(np.min(sim.tension)),
        "peak_thrust": _mx(sim.inputs[:, 0]),
        "slack_time": float(np.sum(w[~mask_t])),
        "saturation_time": float(np.sum(w[sat_mask])),
        "events": len(sim.events),
    }
    wall = float(sim.stats.get("wall_time", float("nan")))
    stats = {"wall_time": wall, "steps": sim.stats.get("steps"), "events": len(sim.events),
             "real_time_factor": t_final / wall if wall > 0 else float("inf"),
             "sim_path": sim.stats.get("path")}
    if not sim.success:
        status, msg = "simulation_failed", f"simulation did not complete: {sim.message}"
    elif metrics["load_error_max_settled"] > options.max_error:
        status = "failed"
        i = int(np.argmax(np.where(settled, e_fin, -1.0)))
        msg = (f"max load position error {metrics['load_error_max_settled'] * 1e3:.2f} mm "
               f"at t = {t[i]:.3f} s exceeds max_error = {options.max_error * 1e3:g} mm")
    elif options.final_error is not None and metrics["load_error_final"] > options.final_error:
        status = "failed"
        msg = (f"final load position error {metrics['load_error_final'] * 1e3:.2f} mm exceeds "
               f"final_error = {options.final_error * 1e3:g} mm")
    else:
        status = "passed"
        msg = (f"max load position error {metrics['load_error_max_settled'] * 1e3:.2f} mm <= "
               f"{options.max_error * 1e3:g} mm over {t_final:.3f} s")
    return VerificationReport(success=status == "passed", status=status, message=msg,
                              stats=stats, metrics=metrics, simulation=sim, t=t,
                              load_error=err, reference_xL=xd, monitor=mon, options=options)


def _trajectory_from_sidecar(sidecar: Mapping, path: str):
    from planner.trajectory import FlatTrajectory

    entry = sidecar.get("trajectory") if isinstance(sidecar, Mapping) else None
    if entry is None:
        raise TrajectoryFileError(
            f"{path}: the sidecar has no 'trajectory' entry; verification needs the exact "
            "trajectory written by 'slung plan'")
    return FlatTrajectory.from_dict(entry)


def verify_file(csv_path, options: VerifyOptions | None = None) -> VerificationReport:
    """Verify a trajectory file ``OUT.csv`` (+ ``OUT.json`` sidecar).

    The trajectory is rebuilt exactly from the sidecar's ``"trajectory"`` entry; without one
    (a CSV of another tool, or ``slung plan --method collocation``) it is a C^6
    least-squares fit of the CSV rows (:meth:`FlatTrajectory.fit_samples`, misfit at most
    :data:`FIT_TOLERANCE`, printed on stderr). The vehicle and limits come from the sidecar.

    Raises
    ------
    TrajectoryFileError
        Missing or malformed files, or a CSV that no C^6 spline fits.
    """
    from planner.csvio import read_trajectory_files

    tf = read_trajectory_files(csv_path)
    if isinstance(tf.sidecar, Mapping) and tf.sidecar.get("trajectory") is None:
        traj = _trajectory_from_samples(tf.samples, str(csv_path))
    else:
        traj = _trajectory_from_sidecar(tf.sidecar, str(csv_path))
    return verify(traj, tf.vehicle, options, limits=tf.sidecar.get("limits"),
                  planned_samples=tf.samples)


def verify_result(plan_result, options: VerifyOptions | None = None) -> VerificationReport:
    """Verify a :class:`planner.result.PlanResult` (its trajectory, vehicle and limits)."""
    mission = plan_result.mission
    return verify(plan_result.trajectory, mission.vehicle, options, limits=mission.limits)
