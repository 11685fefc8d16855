r"""The MuJoCo model of a slung-load vehicle (MJCF text) and its rotor mixer.

:func:`build_mjcf` writes the model that :mod:`slung.verify.mujoco_engine` flies:

- ``quad``: a free body with the quadrotor's mass ``m_Q`` and full inertia ``J_Q`` about its
  centre of mass, which is the body origin (the paper's body frame: thrust along body z);
- ``load``: a free body, a small sphere of mass ``m_L`` (radius :attr:`MujocoOptions.load_radius`;
  its rotation is never excited, so it behaves as the paper's point mass);
- ``cable``: a spatial tendon between a site at each body origin, ``limited="true"``,
  ``range = [0, l]``: MuJoCo's tendon-limit constraint is one-sided, it only acts while the
  tendon is longer than ``l`` (and then only pulls), so the cable is slack below ``l`` and an
  inextensible rope above it up to the softness of the constraint (``solreflimit`` /
  ``solimplimit`` = :attr:`MujocoOptions.cable_solref`, :attr:`MujocoOptions.cable_solimp`);
- actuators, with the vehicle's **rotor model** (interfaces spec, "Rotor model") four rotors:
  a site per rotor at ``d (cos theta_i, sin theta_i, 0)`` (body frame), a ``general`` actuator on
  it with ``gear = (0, 0, 1, 0, 0, s_i c)`` -- thrust along body z and drag torque ``s_i c f_i``
  about body z; the lever arm gives the roll/pitch moments -- and ``ctrlrange`` = the rotor limits
  ``[rotor_thrust_min, rotor_thrust_max]``. Without a rotor model: one thrust actuator
  (``gear = (0,0,1,0,0,0)`` at the centre site, ``ctrlrange = [thrust_min, thrust_max]``) and three
  body-frame moment actuators (``gear`` = unit torques about body x, y, z), i.e. ``(f, M)``
  applied directly.

Contacts are disabled (nothing to collide with); gravity is ``-g e3``; the time step is
the verification step ``dt`` (1 ms by default).

This module does not import mujoco: it writes text and computes the mixer with numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from dynamics.errors import InvalidInputError
from dynamics.params import VehicleParams

from .options import MujocoOptions

__all__ = ["RotorModel", "rotor_model_from", "build_mjcf", "cable_effective_stiffness"]

ROTOR_LAYOUTS = {"x": 45.0, "+": 0.0}


def _get(obj: Any, key: str):
    if obj is None:
        return None
    if isinstance(obj, Mapping):
        return obj.get(key)
    return getattr(obj, key, None)


@dataclass(frozen=True)
class RotorModel:
    """Four rotors in the body x-y plane (interfaces spec, "Rotor model").

    Parameters
    ----------
    arm_length : float
        ``d``, m (> 0): rotor centre to body centre.
    torque_coefficient : float
        ``c``, m (> 0): drag torque about body z per newton of rotor thrust.
    layout : {"x", "+"}
        ``theta_0`` = 45 deg ("x") or 0 ("+"); ``theta_i = theta_0 + (i-1) 90 deg``.
    thrust_min, thrust_max : float
        Physical rotor thrust range, N (``0 <= min < max``; ``max`` may be ``inf``).
    """

    arm_length: float
    torque_coefficient: float
    layout: str = "x"
    thrust_min: float = 0.0
    thrust_max: float = math.inf

    def __post_init__(self):
        for name in ("arm_length", "torque_coefficient"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) \
                    or not (math.isfinite(float(v)) and float(v) > 0):
                raise InvalidInputError(f"rotor model: vehicle.{name} must be a number > 0, "
                                        f"got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.layout not in ROTOR_LAYOUTS:
            raise InvalidInputError(f"rotor model: vehicle.rotor_layout must be one of "
                                    f"{', '.join(ROTOR_LAYOUTS)}, got {self.layout!r}")
        lo, hi = float(self.thrust_min), float(self.thrust_max)
        if not (math.isfinite(lo) and lo >= 0 and hi > lo):
            raise InvalidInputError(f"rotor model: need 0 <= rotor_thrust_min < "
                                    f"rotor_thrust_max, got {self.thrust_min!r}, "
                                    f"{self.thrust_max!r}")
        object.__setattr__(self, "thrust_min", lo)
        object.__setattr__(self, "thrust_max", hi)

    @property
    def geometry(self):
        """The rotor geometry as the planner and the controllers see it (one mixer for all:
        :class:`dynamics.rotors.RotorModel`)."""
        from dynamics.rotors import RotorModel as Geometry

        return Geometry(arm_length=self.arm_length, layout=self.layout,
                        torque_coefficient=self.torque_coefficient)

    @property
    def angles(self) -> np.ndarray:
        """``theta_i`` (rad), i = 1..4."""
        return self.geometry.angles

    @property
    def spin(self) -> np.ndarray:
        """``s_i``: +1 for odd i, -1 for even i (the sign of the drag torque row of A)."""
        return np.sign(self.geometry.mixer[3])

    @property
    def positions(self) -> np.ndarray:
        """Rotor centres in the body frame (4, 3), m."""
        th = self.angles
        return self.arm_length * np.column_stack([np.cos(th), np.sin(th), np.zeros(4)])

    def mixer(self) -> np.ndarray:
        """``A`` (4x4): ``(f, M) = A (f_1..f_4)`` (:attr:`dynamics.rotors.RotorModel.mixer`)."""
        return self.geometry.mixer

    def inverse_mixer(self) -> np.ndarray:
        """``A^-1``: rotor thrusts from a planned or commanded ``(f, M)``."""
        return self.geometry.mixer_inverse


def rotor_model_from(vehicle: Any, limits: Any = None) -> RotorModel | None:
    """The rotor model of a sidecar's ``vehicle`` / ``limits`` (mappings or objects with the
    spec's attribute names), or ``None`` when the vehicle has no ``arm_length``.

    Raises
    ------
    InvalidInputError
        ``arm_length`` without ``torque_coefficient``, or invalid values.
    """
    d = _get(vehicle, "arm_length")
    if d is None:
        return None
    c = _get(vehicle, "torque_coefficient")
    if c is None:
        raise InvalidInputError("rotor model: vehicle.arm_length is given but "
                                "vehicle.torque_coefficient is missing")
    layout = _get(vehicle, "rotor_layout") or "x"
    lo = _get(limits, "rotor_thrust_min")
    hi = _get(limits, "rotor_thrust_max")
    return RotorModel(arm_length=d, torque_coefficient=c, layout=layout,
                      thrust_min=0.0 if lo is None else lo,
                      thrust_max=math.inf if hi is None else hi)


def _f(v: float) -> str:
    return repr(float(v))


def _vec(a) -> str:
    return " ".join(_f(v) for v in np.ravel(a))


def cable_effective_stiffness(plant: VehicleParams, opts: MujocoOptions,
                              timestep: float = 1e-3) -> dict:
    r"""The spring that MuJoCo's soft tendon limit makes of the cable.

    MuJoCo solves the limit at the acceleration level: with the impedance ``d`` (``dmax`` of
    ``solimp`` once the stretch exceeds its width) the constraint-space acceleration is
    ``(1 - d) a_0 + d a_ref`` with the reference ``a_ref = -b r' - k r`` on the stretch ``r``,
    ``k = d / (dmax^2 tau^2 zeta^2)`` for ``solref = (tau, zeta)`` (``tau`` clamped to
    ``2 timestep``, MuJoCo's ``refsafe``) or ``k = stiffness / dmax^2`` for
    ``solref = (-stiffness, -damping)``. Two loads stretch the cable:

    - what the acceleration-level constraint does not see, chiefly the swing's centripetal
      acceleration ``l |omega|^2`` along the cable, is held by the reference spring alone:
      a stiffness ``K = m_eff d k`` (N/m, ``m_eff = m_Q m_L / (m_Q + m_L)``), natural frequency
      ``sqrt(d k)``, stretch ``~ l |omega|^2 / (d k) ~ l |omega|^2 tau^2 zeta^2``;
    - the fraction ``1 - d`` of the tension is left to the same spring: a static stretch
      ``(1 - d) T / (d k m_eff)``.

    Returns a dict: ``stiffness`` (N/m, ``K``), ``frequency`` (rad/s), ``hover_stretch`` (m, the
    static stretch at the hover tension ``m_L g``).
    """
    dmax = float(opts.cable_solimp[1])
    a, b = (float(v) for v in opts.cable_solref)
    if a > 0:
        tau = max(a, 2.0 * timestep)
        k = dmax / (dmax ** 2 * tau ** 2 * b ** 2)
    else:
        k = -a / dmax ** 2
    m_eff = plant.quad_mass * plant.load_mass / (plant.quad_mass + plant.load_mass)
    K = m_eff * dmax * k
    return {"stiffness": K, "frequency": math.sqrt(dmax * k),
            "hover_stretch": (1.0 - dmax) * plant.load_mass * plant.gravity / K}


def build_mjcf(plant: VehicleParams, opts: MujocoOptions, *, timestep: float = 1e-3,
               rotors: RotorModel | None = None,
               thrust_range: tuple[float, float] | None = None) -> str:
    """MJCF text of the vehicle ``plant`` (the simulated one, perturbations applied).

    Parameters
    ----------
    plant : VehicleParams
    opts : MujocoOptions
    timestep : float
        MuJoCo's ``timestep``, s.
    rotors : RotorModel, optional
        Four rotor actuators; without it a thrust + three moment actuators.
    thrust_range : (float, float), optional
        ``ctrlrange`` of the thrust actuator (no rotor model), N; ``None``: unlimited.
        Rotor actuators are limited to the rotor range when ``opts``/the caller asks for it
        (``rotors`` with ``thrust_max = inf`` leaves them unlimited above).
    """
    J = np.asarray(plant.inertia, dtype=float)
    full_inertia = _vec([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])
    r = opts.load_radius
    I_load = 0.4 * plant.load_mass * r ** 2
    l = plant.cable_length
    integrator = {"euler": "Euler", "implicitfast": "implicitfast", "rk4": "RK4"}[
        opts.integrator.lower()]
    sites = ['      <site name="centre" pos="0 0 0" size="0.01"/>']
    acts = []
    if rotors is not None:
        hi = rotors.thrust_max
        rng = (f' ctrllimited="true" ctrlrange="{_f(rotors.thrust_min)} {_f(hi)}"'
               if math.isfinite(hi) else "")
        for i, (p, s) in enumerate(zip(rotors.positions, rotors.spin, strict=True), start=1):
            sites.append(f'      <site name="rotor_{i}" pos="{_vec(p)}" size="0.01"/>')
            gear = _vec([0, 0, 1, 0, 0, s * rotors.torque_coefficient])
            acts.append(f'    <general name="rotor_{i}" site="rotor_{i}" gear="{gear}"{rng}/>')
    else:
        rng = "" if thrust_range is None else (
            f' ctrllimited="true" ctrlrange="{_f(thrust_range[0])} {_f(thrust_range[1])}"')
        acts.append(f'    <general name="thrust" site="centre" gear="0 0 1 0 0 0"{rng}/>')
        for ax, g in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1")):
            acts.append(f'    <general name="moment_{ax}" site="centre" gear="0 0 0 {g}"/>')
    arm = rotors.arm_length if rotors is not None else 0.12
    return "\n".join([
        '<mujoco model="slung">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(timestep)}" gravity="0 0 {_f(-plant.gravity)}" '
        f'integrator="{integrator}">',
        '    <flag contact="disable"/>',
        '  </option>',
        '  <worldbody>',
        '    <body name="quad">',
        '      <freejoint name="quad"/>',
        f'      <inertial pos="0 0 0" mass="{_f(plant.quad_mass)}" '
        f'fullinertia="{full_inertia}"/>',
        f'      <geom type="box" size="{_f(arm)} {_f(arm)} 0.01" mass="0" rgba=".3 .3 .8 .6"/>',
        *sites,
        '    </body>',
        '    <body name="load">',
        '      <freejoint name="load"/>',
        f'      <inertial pos="0 0 0" mass="{_f(plant.load_mass)}" '
        f'diaginertia="{_vec([I_load] * 3)}"/>',
        f'      <geom type="sphere" size="{_f(r)}" mass="0" rgba=".8 .3 .3 1"/>',
        '      <site name="hook" pos="0 0 0" size="0.005"/>',
        '    </body>',
        '  </worldbody>',
        '  <tendon>',
        f'    <spatial name="cable" limited="true" range="0 {_f(l)}" '
        f'solreflimit="{_vec(opts.cable_solref)}" solimplimit="{_vec(opts.cable_solimp)}" '
        'width="0.003">',
        '      <site site="centre"/>',
        '      <site site="hook"/>',
        '    </spatial>',
        '  </tendon>',
        '  <actuator>',
        *acts,
        '  </actuator>',
        '</mujoco>',
        ""])
