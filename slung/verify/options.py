"""Options of the closed-loop verification (perturbations, tolerances, controller)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.gains import DERIVATIVE_MODES
from dynamics.errors import InvalidInputError

__all__ = ["VerifyOptions"]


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
        Clip the thrust to the limits (when limits are given).
    derivatives : {"nominal", "computed", "model"}
        Command-derivative choice of the controller (see :class:`ControllerOptions`).
    extra_time : float
        Keep flying after the reference's end (holding its final value), s (>= 0).
    jit : bool
        Compile the simulator's fused step functions to C (``simulate(..., jit=True)``):
        same results to round-off, several times faster steps once compiled (cached on
        disk); without a C compiler the casadi virtual machine is used.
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
    jit: bool = False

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
        if not isinstance(self.saturate, bool):
            raise InvalidInputError(f"VerifyOptions.saturate must be True or False, got "
                                    f"{self.saturate!r}")
        if self.derivatives not in DERIVATIVE_MODES:
            raise InvalidInputError(f"VerifyOptions.derivatives must be one of "
                                    f"{', '.join(DERIVATIVE_MODES)}, got {self.derivatives!r}")
        set_(self, "extra_time", _num("extra_time", self.extra_time, lo=0.0))
        if not isinstance(self.jit, bool):
            raise InvalidInputError(f"VerifyOptions.jit must be True or False, got {self.jit!r}")

    def replace(self, **changes) -> "VerifyOptions":
        """A validated copy with some fields changed."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        unknown = [k for k in changes if k not in d]
        if unknown:
            raise InvalidInputError(f"unknown VerifyOptions field {unknown[0]!r}; allowed: "
                                    f"{', '.join(d)}")
        d.update(changes)
        return VerifyOptions(**d)
