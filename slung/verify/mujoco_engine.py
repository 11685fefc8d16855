r"""Fly a plan in MuJoCo: the same controller, a second, independent physics engine.

:func:`simulate_mujoco` is the MuJoCo counterpart of :func:`dynamics.simulate.simulate`: it
builds the vehicle's model (:func:`slung.verify.mujoco_model.build_mjcf`: quadrotor free body,
load sphere, the cable as a one-sided tendon limit, rotor or thrust + moment actuators) and
flies the controller's casadi law at the step ``dt`` (1 kHz by default). Each step it

1. reads MuJoCo's state into slung's full 30-vector (:mod:`dynamics.state`):
   ``x_Q, v_Q, R, Omega`` from the quadrotor's free joint (MuJoCo's free-joint angular velocity is
   already in the body frame), ``x_L, v_L`` from the load's, ``q = (x_L - x_Q)/|x_L - x_Q|`` and
   ``omega = q x (v_L - v_Q)/|x_L - x_Q|`` (``= q x dq/dt``);
2. sets the taut flag while the tendon is at its limit (length ``>= l - taut_tolerance``);
3. evaluates the law ``u = (f, M)`` with the reference jet at ``t`` (zero-order hold, as the
   builtin engine);
4. maps ``u`` onto the actuators: with a rotor model through the inverse mixer
   ``f_i = A^{-1} (f, M)``, clipped to the rotor range (a clipped step counts as saturated),
   else ``(f, M)`` directly (thrust clipped to ``[thrust_min, thrust_max]``);
5. records the tension, the force of the tendon-limit constraint (``efc_force``), and calls
   ``mj_step``.

The result is a :class:`dynamics.simulate.SimulationResult`, so the verification report
(:func:`slung.verify.closed_loop.verify`) is computed by the same code for both engines.

The cable: elasticity of a soft constraint
------------------------------------------
The builtin engine integrates the paper's hybrid model, an *inextensible* cable (a holonomic
constraint while taut, an inelastic impulse on re-tightening). MuJoCo's tendon limit is a *soft*
constraint solved at the acceleration level: while taut the cable behaves as a stiff spring
``K ~ m_eff / tau^2`` (``solref = (tau, zeta)``,
:func:`~slung.verify.mujoco_model.cable_effective_stiffness`) that stretches by about
``l |omega|^2 tau^2`` under the swing's centripetal load, and re-tightening is a short stiff
bounce rather than an impulse. That stretch is the residual between the two engines
(:mod:`slung.verify.compare` has the numbers: 0.04-0.15 mm on the built-in examples with the
default ``tau = 2 ms``, the stiffest MuJoCo allows at a 1 ms step; 4-15 mm with MuJoCo's own
default ``tau = 20 ms``).
"""

from __future__ import annotations

import math
import time as _time

import numpy as np

from dynamics.errors import InvalidInputError
from dynamics.params import VehicleParams
from dynamics.simulate import Event, SimulationResult
from dynamics.simulate.steps import _Buffered
from dynamics.state import F_R, F_XQ, N_FULL, N_INPUT, SLACK, TAUT, full_from_slack

from .mujoco_model import RotorModel, build_mjcf, cable_effective_stiffness
from .options import MujocoOptions

__all__ = ["EngineUnavailableError", "load_mujoco", "simulate_mujoco", "MujocoVehicle"]

class EngineUnavailableError(InvalidInputError):
    """The requested simulation engine cannot be imported (``slung verify`` exits 3)."""


def load_mujoco():
    """Import :mod:`mujoco`, or raise :class:`EngineUnavailableError` with a one-line reason."""
    try:
        import mujoco
    except Exception as exc:  # ImportError, or a broken binary (OSError) of the wheel
        raise EngineUnavailableError(
            f"engine 'mujoco' is unavailable: cannot import mujoco ({type(exc).__name__}: "
            f"{' '.join(str(exc).split())}); install it with 'pip install mujoco' or use "
            "--engine builtin") from None
    return mujoco


class MujocoVehicle:
    """A compiled MuJoCo model of ``plant`` with slung-state accessors.

    Parameters
    ----------
    plant : VehicleParams
        The simulated vehicle (perturbations applied).
    options : MujocoOptions
    dt : float
        MuJoCo time step, s.
    rotors : RotorModel, optional
        Rotor actuators (else thrust + moment actuators).
    thrust_range : (float, float), optional
        Collective thrust limits (thrust actuator ``ctrlrange`` without rotors), N.
    saturate : bool
        Clip the actuator commands to their ranges (the ``ctrlrange`` is then set).
    """

    def __init__(self, plant: VehicleParams, options: MujocoOptions, dt: float, *,
                 rotors: RotorModel | None = None,
                 thrust_range: tuple[float, float] | None = None, saturate: bool = True):
        mj = load_mujoco()
        self.mj = mj
        self.plant = plant
        self.options = options
        self.rotors = rotors
        self.saturate = bool(saturate)
        self.thrust_range = thrust_range
        if rotors is not None and not saturate:
            rotors = RotorModel(rotors.arm_length, rotors.torque_coefficient, rotors.layout)
        self.xml = build_mjcf(plant, options, timestep=dt, rotors=rotors,
                              thrust_range=thrust_range if saturate else None)
        try:
            self.model = mj.MjModel.from_xml_string(self.xml)
        except ValueError as exc:   # e.g. an inertia that violates the triangle inequality
            raise InvalidInputError(f"MuJoCo cannot build the vehicle model: "
                                    f"{' '.join(str(exc).split())}") from None
        self.data = mj.MjData(self.model)
        self.cable_id = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_TENDON, "cable")
        self._limit_type = int(mj.mjtConstraint.mjCNSTR_LIMIT_TENDON)
        self._badqacc = int(mj.mjtWarning.mjWARN_BADQACC)
        if rotors is not None:
            self._Ainv = self.rotors.inverse_mixer()
            self._A = self.rotors.mixer()
        self.stiffness = cable_effective_stiffness(plant, options, dt)

    # -- state ------------------------------------------------------------------------------
    def set_state(self, full: np.ndarray, stretch: float = 0.0) -> None:
        """Set positions and velocities from a full 30-state (``x_Q``, ``v_Q`` included);
        ``stretch`` (m) moves the quadrotor up the cable, away from the load."""
        mj, d = self.mj, self.data
        full = np.array(full, dtype=float)
        full[F_XQ] -= stretch * full[12:15]
        quat = np.zeros(4)
        mj.mju_mat2Quat(quat, np.ascontiguousarray(full[F_R]))
        d.qpos[:] = np.concatenate([full[6:9], quat, full[0:3], [1.0, 0.0, 0.0, 0.0]])
        d.qvel[:] = np.concatenate([full[9:12], full[27:30], full[3:6], np.zeros(3)])
        d.time = 0.0
        mj.mj_forward(self.model, d)

    def full_state(self) -> np.ndarray:
        """slung's full 30-state of MuJoCo's current state."""
        mj, d = self.mj, self.data
        R = np.zeros(9)
        mj.mju_quat2Mat(R, d.qpos[3:7])
        native = np.concatenate([d.qpos[7:10], d.qvel[6:9], d.qpos[0:3], d.qvel[0:3], R,
                                 d.qvel[3:6]])
        return full_from_slack(native)

    def cable_length(self) -> float:
        """Tendon length of the current state, m (``mj_fwdPosition`` first: after ``mj_step``
        MuJoCo's derived quantities still belong to the previous state)."""
        self.mj.mj_fwdPosition(self.model, self.data)
        return float(self.data.ten_length[self.cable_id])

    def tension(self) -> float:
        """Force of the cable's tendon-limit constraint, N (0 when the limit is inactive)."""
        d = self.data
        n = int(d.nefc)
        if n == 0:
            return 0.0
        rows = (np.asarray(d.efc_type[:n]) == self._limit_type) & \
            (np.asarray(d.efc_id[:n]) == self.cable_id)
        return float(np.sum(np.asarray(d.efc_force[:n])[rows]))

    # -- actuation --------------------------------------------------------------------------
    def actuate(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        """Set the controls for ``u = (f, M)``; returns the applied ``(f, M)`` and whether a
        rotor command was clipped to the rotor range."""
        if self.rotors is None:
            ctrl = np.array(u, dtype=float)
            if self.saturate and self.thrust_range is not None:
                ctrl[0] = min(max(ctrl[0], self.thrust_range[0]), self.thrust_range[1])
            self.data.ctrl[:] = ctrl
            return ctrl, False
        fi = self._Ainv @ np.asarray(u, dtype=float)
        lo, hi = self.rotors.thrust_min, self.rotors.thrust_max
        clipped = bool(np.any(fi < lo) or np.any(fi > hi))
        if self.saturate:
            fi = np.clip(fi, lo, hi)
        self.data.ctrl[:] = fi
        return self._A @ fi, clipped

    def describe(self) -> str:
        """One line: engine version, integrator, cable and actuator model."""
        o = self.options
        act = (f"4 rotors ({self.rotors.layout}, d = {self.rotors.arm_length:g} m, "
               f"c = {self.rotors.torque_coefficient:g} m, "
               f"[{self.rotors.thrust_min:g}, {self.rotors.thrust_max:g}] N)"
               if self.rotors is not None else "thrust + 3 moment actuators")
        return (f"MuJoCo {self.mj.__version__} ({o.integrator}); cable tendon limit solref "
                f"({o.cable_solref[0]:g}, {o.cable_solref[1]:g}) ~ "
                f"{self.stiffness['stiffness']:.3g} N/m; {act}")


def _check_finite(d) -> bool:
    return bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))


def simulate_mujoco(plant: VehicleParams, x0_full, controller, t_final: float, *,
                    dt: float = 1e-3, options: MujocoOptions | None = None,
                    rotors: RotorModel | None = None,
                    thrust_range: tuple[float, float] | None = None, saturate: bool = True,
                    divergence_limit: float = 1e3):
    """Fly ``controller`` (``casadi_law()``, ``reference_values(t)``) in MuJoCo.

    Parameters
    ----------
    plant : VehicleParams
        The simulated vehicle.
    x0_full : array_like (30,)
        Initial full state (``x_Q = x_L - l q`` with the plant's ``l``).
    controller : GeometricController
    t_final, dt : float
        Final time and step, s (the last step is shortened to end at ``t_final``).
    options : MujocoOptions
    rotors, thrust_range, saturate
        See :class:`MujocoVehicle`.
    divergence_limit : float
        Stop with status ``'diverged'`` when a position or velocity exceeds it.

    Returns
    -------
    (SimulationResult, ndarray of bool (N,))
        The flight (``stats['path'] = 'mujoco'``, ``stats['engine']`` describes the model) and
        the samples where a rotor command was clipped.
    """
    wall0 = _time.perf_counter()
    options = options or MujocoOptions()
    veh = MujocoVehicle(plant, options, dt, rotors=rotors, thrust_range=thrust_range,
                        saturate=saturate)
    mj, m, d = veh.mj, veh.model, veh.data
    n = max(1, int(math.ceil(t_final / dt - 1e-9)))
    times = np.minimum(np.arange(n + 1) * dt, t_final)
    times[-1] = t_final
    law = _Buffered(controller.casadi_law())
    ref_all = np.asarray(controller.reference_values(times), dtype=float)
    # start on the stretched cable (its static stretch at the hover tension): a tendon at
    # exactly l would leave the limit inactive, and the load falling, for the first step
    veh.set_state(x0_full, stretch=veh.stiffness["hover_stretch"])
    l_taut = plant.cable_length - options.taut_tolerance
    T = np.zeros(n + 1)
    U = np.full((n + 1, N_INPUT), np.nan)
    F = np.full((n + 1, N_FULL), np.nan)
    taut = np.zeros(n + 1, bool)
    sat = np.zeros(n + 1, bool)
    events = []
    status, message = "completed", ""
    k_end = n
    for k in range(n + 1):
        full = veh.full_state()
        F[k] = full
        taut[k] = veh.cable_length() >= l_taut
        if k > 0 and taut[k] != taut[k - 1]:
            events.append(Event(float(times[k]), TAUT if taut[k] else SLACK, full, full))
        u = law(times[k], full, 1.0 if taut[k] else 0.0, ref_all[:, k])[0]
        if not np.all(np.isfinite(u)):
            status, k_end = "non_finite", k
            message = f"controller returned a non-finite input at t = {times[k]:.6g} s"
            break
        U[k], sat[k] = veh.actuate(u)
        mj.mj_forward(m, d)                # constraint force at (x_k, u_k)
        T[k] = veh.tension()
        if k == n:
            break
        m.opt.timestep = times[k + 1] - times[k]
        mj.mj_step(m, d)
        if not _check_finite(d) or d.warning[veh._badqacc].number > 0:
            status, k_end = "non_finite", k + 1
            message = f"state became non-finite in the step starting at t = {times[k]:.6g} s"
            break
        if max(np.max(np.abs(d.qpos[[0, 1, 2, 7, 8, 9]])), np.max(np.abs(d.qvel))) \
                > divergence_limit:
            status, k_end = "diverged", k + 1
            message = (f"state exceeded divergence_limit = {divergence_limit:g} at "
                       f"t = {times[k + 1]:.6g} s")
            F[k + 1] = veh.full_state()
            taut[k + 1] = veh.cable_length() >= l_taut
            break
    if status == "completed":
        message = (f"completed in MuJoCo: {n} steps to t = {times[-1]:.6g} s, {len(events)} "
                   f"mode switch(es)")
    keep = slice(0, k_end + 1)
    mode = np.where(taut[keep], TAUT, SLACK).astype("<U5")
    mode.setflags(write=False)
    stats = {"path": "mujoco", "steps": int(min(k_end, n)), "events": len(events),
             "wall_time": _time.perf_counter() - wall0, "engine": veh.describe(),
             "cable_stiffness": veh.stiffness["stiffness"]}
    res = SimulationResult(t=_ro(times[keep]), full=_ro(F[keep]), inputs=_ro(U[keep]),
                           tension=_ro(T[keep]), mode=mode, events=tuple(events),
                           status=status, message=message, stats=stats)
    return res, sat[keep].copy()


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a
