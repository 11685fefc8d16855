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
from typing import Mapping

import numpy as np

from controllers.gains import ControllerOptions
from dynamics.errors import InvalidInputError, TrajectoryFileError
from dynamics.params import VehicleParams

from .options import VerifyOptions
from .report import VERIFY_STATUSES, VerificationReport

__all__ = ["VerifyOptions", "VerificationReport", "verify", "verify_file", "verify_result",
           "load_flight_file", "initial_state", "VERIFY_STATUSES"]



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
    print(f"slung: note: {path} has no exact spline (its rows are not checked against one); "
          f"verifying against a C^6 least-squares fit of its rows (max misfit "
          f"{misfit * 1e3:.3g} mm)", file=sys.stderr)
    return traj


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


def _rotor_range(limits) -> tuple[float, float] | None:
    """The physical rotor thrust range (N) of the limits, or ``None`` when not limited."""
    get = limits.get if isinstance(limits, Mapping) else (lambda k: getattr(limits, k, None))
    if limits is None or get("rotor_thrust_max") is None:
        return None
    lo = get("rotor_thrust_min")
    return (0.0 if lo is None else float(lo)), float(get("rotor_thrust_max"))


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
           controller_gains: Mapping | None = None, rotors=None,
           monitor: bool = True) -> VerificationReport:
    """Fly ``reference`` in closed loop and check the tracking against tolerances.

    Parameters
    ----------
    reference : FlatReference
        ``duration`` (s) and ``flat_derivatives(t)``.
    params : VehicleParams
        Nominal vehicle (the controller's model and the planned vehicle).
    options : VerifyOptions, optional
        ``options.engine`` chooses the simulator: ``"builtin"`` (default) or ``"mujoco"``.
    limits : Limits or mapping, optional
        ``thrust_min``/``thrust_max`` (N) for the saturation (``options.saturate``) and the
        saturation time.
    planned_samples : mapping, optional
        Planned samples (``'t'``, ``'xL'``) to compare with; the reference itself is the
        default (they agree for a planner's exact CSV).
    controller_gains : mapping, optional
        Keyword arguments for :class:`~controllers.hybrid.HybridController` (gain objects).
    rotors : RotorModel, optional
        MuJoCo engine: fly four rotor actuators through the inverse mixer (clipped to the rotor
        range, clipped time counted as saturated) instead of thrust + moment actuators.
    monitor : bool, optional
        Evaluate the controller's monitor along the flight (default). ``False`` skips it
        (about half the cost of a flight, used by ``slung sweep``): the monitor metrics
        (``Psi_*``, ``saturation_time``) are NaN and :attr:`VerificationReport.monitor` is
        empty; the status, message and load-error metrics are the same.

    Returns
    -------
    VerificationReport

    Raises
    ------
    InvalidInputError
        Bad reference, parameters or options; :class:`~slung.verify.mujoco_engine.
        EngineUnavailableError` when ``engine="mujoco"`` and mujoco cannot be imported.
    """
    flight = _prepare(reference, params, options, limits, controller_gains)
    return _fly(flight, options or VerifyOptions(), planned_samples, rotors, monitor)


class _Flight:
    """What both engines share: controller, plant, initial state, horizon, limits."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def _prepare(reference, params, options, limits, controller_gains) -> _Flight:
    from controllers.hybrid import HybridController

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
    rotor_range = _rotor_range(limits) if params.rotors is not None else None
    if rotor_range is not None and options.saturate:
        from controllers.allocation import RotorAllocated

        ctrl = RotorAllocated(ctrl, params.rotors, *rotor_range)
    plant = params.replace(load_mass=params.load_mass * (1.0 + options.load_mass_error),
                           cable_length=params.cable_length * (1.0 + options.cable_length_error),
                           inertia=np.asarray(params.inertia) * (1.0 + options.inertia_error))
    x0 = initial_state(reference, params, position_offset=options.position_offset,
                       attitude_offset_deg=options.attitude_offset_deg, seed=options.seed)
    return _Flight(params=params, ref=ref, lim=lim, t_final=t_final, ctrl=ctrl, plant=plant,
                   x0=x0)


def _fly(fl: _Flight, options: VerifyOptions, planned_samples, rotors,
         monitor: bool = True) -> VerificationReport:
    """Simulate with ``options.engine`` and report (one code path for the metrics)."""
    clipped = None
    if options.engine == "mujoco":
        from dynamics.state import full_from_taut

        from .mujoco_engine import simulate_mujoco
        sim, clipped = simulate_mujoco(
            fl.plant, full_from_taut(fl.x0, fl.plant.cable_length), fl.ctrl, fl.t_final,
            dt=options.dt, options=options.mujoco, rotors=rotors, thrust_range=fl.lim,
            saturate=options.saturate)
    else:
        from dynamics.simulate import simulate
        sim = simulate(fl.plant, fl.x0, "taut", fl.ctrl, fl.t_final, dt=options.dt,
                       jit=options.jit)
    return _report(fl, options, sim, planned_samples, clipped, monitor)


def _report(fl: _Flight, options: VerifyOptions, sim, planned_samples,
            clipped=None, monitor: bool = True) -> VerificationReport:
    from dynamics.flatness import FlatnessMap

    lim, t_final, ctrl = fl.lim, fl.t_final, fl.ctrl
    t = np.asarray(sim.t)
    if planned_samples is not None:
        tp = np.asarray(planned_samples["t"], dtype=float)
        xp = np.asarray(planned_samples["xL"], dtype=float)
        xd = np.column_stack([np.interp(np.minimum(t, tp[-1]), tp, xp[:, k]) for k in range(3)])
    else:
        xd = FlatnessMap(fl.params).at(fl.ref, t)["xL"]
    err = np.linalg.norm(sim.x_L - xd, axis=1)
    taut = sim.taut.astype(float)
    if monitor:
        mon = ctrl.monitor(t, sim.full, taut)
    else:
        nan = np.full(t.size, np.nan)
        mon = {"Psi_R": nan, "Psi_q": nan, "f_cmd": nan}
    finite = np.isfinite(err)
    w = np.diff(t)                    # sample i holds over [t_i, t_{i+1})
    w = np.append(w, 0.0)
    mask_t = sim.taut
    f_cmd = mon["f_cmd"]
    lo, hi = lim if lim is not None else (0.0, math.inf)
    sat_mask = (f_cmd < lo) | (f_cmd > hi)
    rotor_sat = ctrl.saturated(sim.inputs) if hasattr(ctrl, "saturated") else None
    if clipped is not None:           # rotor commands clipped to the rotor range (MuJoCo)
        sat_mask |= np.asarray(clipped, bool)
    sat_time = float(np.sum(w[sat_mask])) if monitor else float("nan")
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
        "saturation_time": sat_time,
        "rotor_saturation_time": (float(np.sum(w[rotor_sat])) if rotor_sat is not None
                                  else None),
        "events": len(sim.events),
    }
    wall = float(sim.stats.get("wall_time", float("nan")))
    stats = {"wall_time": wall, "steps": sim.stats.get("steps"), "events": len(sim.events),
             "real_time_factor": t_final / wall if wall > 0 else float("inf"),
             "sim_path": sim.stats.get("path"), "engine": options.engine,
             "jit": sim.stats.get("jit")}
    if "engine" in sim.stats:
        stats["engine_model"] = sim.stats["engine"]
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
                              load_error=err, reference_xL=xd,
                              monitor=mon if monitor else {}, options=options)


def _trajectory_from_sidecar(sidecar: Mapping, path: str):
    from planner.trajectory import FlatTrajectory

    entry = sidecar.get("trajectory") if isinstance(sidecar, Mapping) else None
    if entry is None:
        raise TrajectoryFileError(
            f"{path}: the sidecar has no 'trajectory' entry; verification needs the exact "
            "trajectory written by 'slung plan'")
    return FlatTrajectory.from_dict(entry)


def read_plan_file(csv_path, check_rows: bool = True) -> dict:
    """The inputs of :func:`verify` for a trajectory file: ``reference``, ``params``,
    ``limits``, ``planned_samples`` and the ``sidecar`` (see :func:`verify_file`).

    ``check_rows``: compare every CSV row with the sidecar's exact spline first
    (:func:`slung.io.row_check.check_rows`; a mismatch is a ``TrajectoryFileError``); a
    sidecar without a spline is not compared (the fit's note on stderr says so).
    """
    from slung.io.trajectory_files import read_trajectory_files

    tf = read_trajectory_files(csv_path, check_rows=check_rows)
    if isinstance(tf.sidecar, Mapping) and tf.sidecar.get("trajectory") is None:
        traj = _trajectory_from_samples(tf.samples, str(csv_path))
    else:
        traj = _trajectory_from_sidecar(tf.sidecar, str(csv_path))
    return {"reference": traj, "params": tf.vehicle, "limits": tf.sidecar.get("limits"),
            "planned_samples": tf.samples, "sidecar": tf.sidecar}


def sidecar_rotors(sidecar: Mapping):
    """The sidecar's rotor model (``vehicle.arm_length``, ``rotor_layout``,
    ``torque_coefficient``; ``limits.rotor_thrust_min/max``), or None without one."""
    from .mujoco_model import rotor_model_from

    return rotor_model_from(sidecar.get("vehicle"), sidecar.get("limits"))


def load_flight_file(csv_path, check_rows: bool = True) -> dict:
    """What :func:`verify_file` flies for a trajectory file: keyword arguments of :func:`verify`.

    Returns ``{"reference", "params", "limits", "planned_samples", "rotors"}``: the trajectory
    rebuilt
    exactly from the sidecar's ``"trajectory"`` entry (or the C^6 fit of the CSV rows, see
    :func:`verify_file`), the sidecar's vehicle and limits, and the CSV samples. Load it once
    to fly the same file many times (``slung sweep``):
    ``verify(**load_flight_file(path), options=opts)`` is ``verify_file(path, opts)`` with
    the builtin engine.
    """
    f = read_plan_file(csv_path, check_rows=check_rows)
    out = {k: f[k] for k in ("reference", "params", "limits", "planned_samples")}
    out["rotors"] = sidecar_rotors(f["sidecar"])     # used by the MuJoCo engine only
    return out


def verify_file(csv_path, options: VerifyOptions | None = None, *,
                check_rows: bool = True) -> VerificationReport:
    """Verify a trajectory file ``OUT.csv`` (+ ``OUT.json`` sidecar).

    The trajectory is rebuilt exactly from the sidecar's ``"trajectory"`` entry; without one
    (a CSV of another tool, or ``slung plan --method collocation``) it is a C^6
    least-squares fit of the CSV rows (:meth:`FlatTrajectory.fit_samples`, misfit at most
    :data:`FIT_TOLERANCE`, printed on stderr). The vehicle and limits come from the sidecar;
    with ``options.engine = "mujoco"`` so does the rotor model, when the sidecar has one.
    Before flying, every CSV row is compared with the exact spline (``check_rows``, see
    :func:`read_plan_file`): the file must be the plan that is flown.

    Raises
    ------
    TrajectoryFileError
        Missing or malformed files, CSV rows that differ from the sidecar's spline
        (:class:`slung.io.row_check.RowMismatchError`), or a CSV that no C^6 spline fits.
    """
    f = read_plan_file(csv_path, check_rows)
    mujoco = options is not None and getattr(options, "engine", None) == "mujoco"
    return verify(f["reference"], f["params"], options, limits=f["limits"],
                  planned_samples=f["planned_samples"],
                  rotors=sidecar_rotors(f["sidecar"]) if mujoco else None)


def verify_result(plan_result, options: VerifyOptions | None = None) -> VerificationReport:
    """Verify a :class:`planner.result.PlanResult` (its trajectory, vehicle and limits)."""
    from .mujoco_model import rotor_model_from

    mission = plan_result.mission
    mujoco = options is not None and getattr(options, "engine", None) == "mujoco"
    return verify(plan_result.trajectory, mission.vehicle, options, limits=mission.limits,
                  rotors=rotor_model_from(mission.vehicle, mission.limits) if mujoco else None)
