"""Options of the closed-loop verification (perturbations, tolerances, controller)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.gains import DERIVATIVE_MODES
from dynamics.errors import InvalidInputError

__all__ = ["VerifyOptions", "MujocoOptions", "ENGINES", "MUJOCO_INTEGRATORS"]

#: Allowed values of :attr:`VerifyOptions.engine`.
ENGINES = ("builtin", "mujoco")
#: Allowed values of :attr:`MujocoOptions.integrator`.
MUJOCO_INTEGRATORS = ("RK4", "Euler", "implicitfast")


def _num(name: str, value: Any, *, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, allow_none: bool = False,
         owner: str = "VerifyOptions") -> float | None:
    if value is None and allow_none:
        return None
    rng = (f"{'(' if lo_open else '['}{'-inf' if lo is None else f'{lo:g}'}, "
           f"{'inf' if hi is None else f'{hi:g}'})")
    if isinstance(value, bool):
        raise InvalidInputError(f"{owner}.{name} must be a number in {rng}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"{owner}.{name} must be a number in {rng}, got {value!r}") from None
    bad = (not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo))
           or (hi is not None and v >= hi))
    if bad:
        raise InvalidInputError(f"{owner}.{name} must be in {rng}, got {value!r}")
    return v


def _vector(owner: str, name: str, value: Any, n: int) -> tuple:
    try:
        arr = np.array(value, dtype=float).reshape(n)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{owner}.{name} must be {n} numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{owner}.{name} must be finite, got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class MujocoOptions:
    """Settings of the MuJoCo model (``engine="mujoco"``; see :mod:`slung.verify.mujoco_model`).

    Parameters
    ----------
    cable_solref : 2 numbers
        ``solreflimit`` of the cable tendon: ``(timeconst s, dampratio)`` (both > 0;
        MuJoCo clamps ``timeconst`` to at least 2 time steps) or ``(-stiffness, -damping)``
        (both < 0, MuJoCo's direct form). Default ``(0.002, 1.0)``: the stiffest critically
        damped cable at 1 ms, ``K ~ m_eff / tau^2 = 1.85e4 N/m`` for the reference vehicle
        (:func:`~slung.verify.mujoco_model.cable_effective_stiffness`; the residual against
        the inextensible builtin cable scales with ``tau^2``, see :mod:`slung.verify.compare`).
    cable_solimp : 5 numbers
        ``solimplimit``: ``(dmin, dmax, width m, midpoint, power)`` with
        ``0 < dmin <= dmax < 1``, ``width > 0``. Default ``(0.95, 0.99, 0.001, 0.5, 2)``.
    integrator : {"RK4", "Euler", "implicitfast"}
        MuJoCo's integrator (default RK4, like the builtin engine).
    load_radius : float
        Radius of the load sphere, m (> 0; default 0.02; only its inertia, which nothing
        excites, depends on it).
    taut_tolerance : float
        The controller's taut flag is set while the tendon is longer than
        ``l - taut_tolerance``, m (>= 0; default 1e-6).
    """

    cable_solref: Any = (0.002, 1.0)
    cable_solimp: Any = (0.95, 0.99, 0.001, 0.5, 2.0)
    integrator: str = "RK4"
    load_radius: float = 0.02
    taut_tolerance: float = 1e-6

    def __post_init__(self):
        set_ = object.__setattr__
        ref = _vector("MujocoOptions", "cable_solref", self.cable_solref, 2)
        if not (all(v > 0 for v in ref) or all(v < 0 for v in ref)):
            raise InvalidInputError("MujocoOptions.cable_solref must be (timeconst, dampratio) "
                                    "> 0 or (-stiffness, -damping) < 0, got "
                                    f"{self.cable_solref!r}")
        set_(self, "cable_solref", ref)
        imp = _vector("MujocoOptions", "cable_solimp", self.cable_solimp, 5)
        if not (0 < imp[0] <= imp[1] < 1 and imp[2] > 0 and 0 < imp[3] < 1 and imp[4] >= 1):
            raise InvalidInputError("MujocoOptions.cable_solimp must be (dmin, dmax, width, "
                                    "midpoint, power) with 0 < dmin <= dmax < 1, width > 0, "
                                    f"0 < midpoint < 1, power >= 1; got {self.cable_solimp!r}")
        set_(self, "cable_solimp", imp)
        if self.integrator not in MUJOCO_INTEGRATORS:
            raise InvalidInputError(f"MujocoOptions.integrator must be one of "
                                    f"{', '.join(MUJOCO_INTEGRATORS)}, got {self.integrator!r}")
        set_(self, "load_radius", _num("load_radius", self.load_radius, lo=0.0, lo_open=True,
                                       owner="MujocoOptions"))
        set_(self, "taut_tolerance", _num("taut_tolerance", self.taut_tolerance, lo=0.0,
                                          owner="MujocoOptions"))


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
    inertia_error : float
        Fractional error of the simulated quadrotor inertia, > -1: 0.1 flies ``1.1 J_Q``
        while the controller uses ``J_Q``.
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
    engine : {"builtin", "mujoco"}
        The simulator: slung's hybrid simulator (:func:`dynamics.simulate.simulate`, default)
        or MuJoCo (:mod:`slung.verify.mujoco_engine`; needs the ``mujoco`` package).
    mujoco : MujocoOptions
        The MuJoCo model's settings (used with ``engine="mujoco"``).
    jit : bool
        Builtin engine: compile the fused controller + integrator to C (default ``True``;
        gcc -O1, cached on disk, ~3 s the first time for a new vehicle; measured ~155x real
        time at 1 kHz for the default law against 17x without; falls back to the casadi VM,
        with the reason in the report's stats, when no C compiler works).
    """

    load_mass_error: float = 0.0
    cable_length_error: float = 0.0
    inertia_error: float = 0.0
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
    engine: str = "builtin"
    mujoco: MujocoOptions = field(default_factory=MujocoOptions)
    jit: bool = True

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "load_mass_error", _num("load_mass_error", self.load_mass_error, lo=-1.0,
                                           lo_open=True))
        set_(self, "cable_length_error", _num("cable_length_error", self.cable_length_error,
                                              lo=-1.0, hi=1.0, lo_open=True))
        set_(self, "inertia_error", _num("inertia_error", self.inertia_error, lo=-1.0,
                                         lo_open=True))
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
        if not isinstance(self.jit, bool):
            raise InvalidInputError(f"VerifyOptions.jit must be True or False, got {self.jit!r}")
        if not isinstance(self.saturate, bool):
            raise InvalidInputError(f"VerifyOptions.saturate must be True or False, got "
                                    f"{self.saturate!r}")
        if self.derivatives not in DERIVATIVE_MODES:
            raise InvalidInputError(f"VerifyOptions.derivatives must be one of "
                                    f"{', '.join(DERIVATIVE_MODES)}, got {self.derivatives!r}")
        set_(self, "extra_time", _num("extra_time", self.extra_time, lo=0.0))
        if self.engine not in ENGINES:
            raise InvalidInputError(f"VerifyOptions.engine must be one of {', '.join(ENGINES)}, "
                                    f"got {self.engine!r}")
        if isinstance(self.mujoco, dict):
            set_(self, "mujoco", MujocoOptions(**self.mujoco))
        elif not isinstance(self.mujoco, MujocoOptions):
            raise InvalidInputError(f"VerifyOptions.mujoco must be a MujocoOptions, got "
                                    f"{type(self.mujoco).__name__}")

    def replace(self, **changes) -> "VerifyOptions":
        """A validated copy with some fields changed."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        unknown = [k for k in changes if k not in d]
        if unknown:
            raise InvalidInputError(f"unknown VerifyOptions field {unknown[0]!r}; allowed: "
                                    f"{', '.join(d)}")
        d.update(changes)
        return VerifyOptions(**d)
