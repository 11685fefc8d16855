r"""The rotor model: four rotors, the mixer from rotor thrusts to (f, M) and its inverse.

Spec (``shared/spec/interfaces.md``, "Rotor model"): rotor :math:`i = 1..4` sits in the body
x-y plane at distance :math:`d` (``arm_length``) and angle
:math:`\theta_i = \theta_0 + (i - 1)\,90^\circ` from body x, counter-clockwise seen from above
(:math:`\theta_0 = 45^\circ` for ``"x"``, :math:`0` for ``"+"``); its thrust :math:`f_i \ge 0`
acts along body z and its drag torque about body z is :math:`s_i c f_i` (:math:`c` the
``torque_coefficient`` in m, :math:`s_i = +1` for odd :math:`i`, :math:`-1` for even). So

.. math::

    \begin{pmatrix} f \\ M \end{pmatrix} = A \begin{pmatrix} f_1 \\ \vdots \\ f_4 \end{pmatrix},
    \qquad A = \begin{pmatrix} 1 & \cdots & 1 \\ d \sin\theta_i & \cdots \\
    -d \cos\theta_i & \cdots \\ s_i c & \cdots \end{pmatrix},

the thrust f and moment M of eqs. (9)-(10) in the body frame. :func:`rotor_thrusts` (casadi)
and :meth:`RotorModel.thrusts` (numpy) give :math:`f_i = A^{-1} (f, M)`; everything that
reads rotor thrusts (planner limits, CSV columns, controller allocation) uses these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .errors import InvalidInputError

__all__ = ["RotorModel", "ROTOR_LAYOUTS", "ROTOR_KEYS", "rotor_thrusts", "rotor_columns",
           "allocate"]

#: Allowed ``vehicle.rotor_layout`` values -> angle of rotor 1 from body x (rad).
ROTOR_LAYOUTS = {"x": math.pi / 4.0, "+": 0.0}

#: The rotor keys of a mission's ``[vehicle]`` table.
ROTOR_KEYS = ("arm_length", "rotor_layout", "torque_coefficient")


@dataclass(frozen=True)
class RotorModel:
    """Geometry of the four rotors (spec "Rotor model").

    Parameters
    ----------
    arm_length : float
        Distance d (m) from the body centre to each rotor centre, > 0.
    layout : str
        ``"x"`` (default) or ``"+"``.
    torque_coefficient : float
        c (m): rotor drag (yaw) torque per newton of rotor thrust, > 0.
    """

    arm_length: float
    layout: str = "x"
    torque_coefficient: float = 0.016

    def __post_init__(self) -> None:
        for name in ("arm_length", "torque_coefficient"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise InvalidInputError(f"vehicle.{name} must be a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v) or v <= 0.0:
                raise InvalidInputError(f"vehicle.{name} must be a finite number > 0, got {v!r}")
            object.__setattr__(self, name, v)
        if self.layout not in ROTOR_LAYOUTS:
            raise InvalidInputError(f"vehicle.rotor_layout must be one of "
                                    f"{', '.join(repr(k) for k in ROTOR_LAYOUTS)}, "
                                    f"got {self.layout!r}")

    @classmethod
    def reference(cls) -> "RotorModel":
        """The reference vehicle's rotors: arm 0.17 m, "x", c = 0.016 m."""
        return cls(arm_length=0.17, layout="x", torque_coefficient=0.016)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> "RotorModel | None":
        """From a ``[vehicle]`` table: ``None`` when it has no ``arm_length``."""
        if "arm_length" not in data:
            extra = [k for k in ("rotor_layout", "torque_coefficient") if k in data]
            if extra:
                raise InvalidInputError(f"vehicle.{extra[0]} needs vehicle.arm_length "
                                        "(the rotor model)")
            return None
        return cls(arm_length=data["arm_length"], layout=data.get("rotor_layout", "x"),
                   torque_coefficient=data.get("torque_coefficient", 0.016))

    def to_dict(self) -> dict:
        """The sidecar / TOML keys of the rotor model."""
        return {"arm_length": self.arm_length, "rotor_layout": self.layout,
                "torque_coefficient": self.torque_coefficient}

    @property
    def angles(self) -> np.ndarray:
        """theta_i (rad), i = 1..4."""
        return ROTOR_LAYOUTS[self.layout] + np.arange(4) * (math.pi / 2.0)

    @property
    def mixer(self) -> np.ndarray:
        """A (4x4): (f, M_x, M_y, M_z) = A (f_1..f_4)."""
        th, d, c = self.angles, self.arm_length, self.torque_coefficient
        s = np.array([1.0, -1.0, 1.0, -1.0])
        return np.vstack([np.ones(4), d * np.sin(th), -d * np.cos(th), s * c])

    @property
    def mixer_inverse(self) -> np.ndarray:
        """A^-1 (4x4): rotor thrusts from (f, M)."""
        return np.linalg.inv(self.mixer)

    def thrusts(self, f, M) -> np.ndarray:
        """Rotor thrusts (N, 4) in N from thrust f (N,) and body moment M (N, 3)."""
        u = np.column_stack([np.atleast_1d(np.asarray(f, dtype=float)),
                             np.atleast_2d(np.asarray(M, dtype=float))])
        return u @ self.mixer_inverse.T

    def max_moments(self, lo: float, hi: float) -> np.ndarray:
        """Largest |M_x|, |M_y|, |M_z| (N m) reachable with rotor thrusts in [lo, hi] at
        collective thrust 2 (lo + hi) (the middle of the range): the authority."""
        A = self.mixer
        span = hi - lo
        return 0.5 * span * np.abs(A[1:]).sum(axis=1)


def rotor_columns(rotors: "RotorModel | None", f, M) -> dict:
    """``{"rotor_1": (N,), ..., "rotor_4": (N,)}`` thrusts (N) from f (N,), M (N, 3); ``{}``
    without a rotor model (the CSV's trailing columns, spec "Rotor model")."""
    if rotors is None:
        return {}
    fi = rotors.thrusts(f, M)
    return {f"rotor_{i + 1}": fi[:, i].copy() for i in range(4)}


def rotor_thrusts(f, M, Ainv):
    """Casadi: the four rotor thrusts ``Ainv @ (f, M)`` (``Ainv`` a 4x4 DM/SX/MX or ndarray)."""
    import casadi as ca

    return ca.mtimes(ca.DM(Ainv) if isinstance(Ainv, np.ndarray) else Ainv, ca.vertcat(f, M))


def allocate(u, A, lo: float, hi: float):
    r"""Rotor allocation with priorities: collective thrust, then roll/pitch, then yaw.

    Casadi expression (SX or MX) of the realisable input :math:`u = (f, M)` closest to the
    commanded one in priority order, with every rotor thrust inside ``[lo, hi]``:

    1. :math:`f` clipped to :math:`[4 lo, 4 hi]` (thrust magnitude first);
    2. roll/pitch moments scaled by the largest :math:`\alpha \in [0, 1]` that keeps
       :math:`f/4 + \alpha r_i` inside the range (the tilt response second);
    3. the yaw moment clipped to the interval that the remaining margins allow (last).

    Returns ``(u_realised (4,), f_i (4,))``. ``A`` is the mixer (4x4 ndarray).
    """
    import casadi as ca

    Ainv = np.linalg.inv(np.asarray(A, dtype=float))
    f = ca.fmin(ca.fmax(u[0], 4.0 * lo), 4.0 * hi)
    base = f * Ainv[:, 0]                                   # = f / 4 per rotor
    r = ca.mtimes(ca.DM(Ainv[:, 1:3]), u[1:3])              # roll/pitch part per rotor
    alpha = ca.DM(1.0)
    for i in range(4):
        # largest alpha in [0, 1] with lo <= base_i + alpha r_i <= hi
        room = ca.if_else(r[i] > 0, (hi - base[i]) / ca.fmax(r[i], 1e-300),
                          ca.if_else(r[i] < 0, (lo - base[i]) / ca.fmin(r[i], -1e-300), 1.0))
        alpha = ca.fmin(alpha, ca.fmax(room, 0.0))
    mid = base + alpha * r
    y = Ainv[:, 3]                                          # per unit M_z
    zlo, zhi = -ca.inf, ca.inf
    for i in range(4):
        a, b = (lo - mid[i]) / y[i], (hi - mid[i]) / y[i]
        zlo = ca.fmax(zlo, ca.fmin(a, b))
        zhi = ca.fmin(zhi, ca.fmax(a, b))
    Mz = ca.if_else(zlo <= zhi, ca.fmin(ca.fmax(u[3], zlo), zhi), 0.0)
    fi = ca.fmin(ca.fmax(mid + Mz * ca.DM(y), lo), hi)
    u_real = ca.mtimes(ca.DM(np.asarray(A, dtype=float)), fi)
    return u_real, fi
