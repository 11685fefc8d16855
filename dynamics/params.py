"""Physical parameters of the quadrotor / cable / load system (paper Table I)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .errors import InvalidInputError
from .rotors import ROTOR_KEYS, RotorModel

#: Keys accepted in a mission's ``[vehicle]`` table (the last three: the optional rotor model).
VEHICLE_KEYS = ("quad_mass", "load_mass", "cable_length", "inertia", "gravity") + ROTOR_KEYS


def _finite_positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InvalidInputError(f"vehicle.{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInputError(f"vehicle.{name} must be finite, got {v!r}")
    if v <= 0.0:
        raise InvalidInputError(f"vehicle.{name} must be > 0, got {v!r}")
    return v


def _inertia_matrix(value: Any) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"vehicle.inertia must be 3 numbers (diagonal) or a 3x3 nested list, got {value!r}"
        ) from None
    if arr.shape == (3,):
        arr = np.diag(arr)
    if arr.shape != (3, 3):
        raise InvalidInputError(
            "vehicle.inertia must be 3 numbers (diagonal) or a 3x3 nested list, "
            f"got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"vehicle.inertia must be finite, got {arr.tolist()!r}")
    if not np.allclose(arr, arr.T, rtol=1e-9, atol=1e-12):
        raise InvalidInputError(f"vehicle.inertia must be symmetric, got {arr.tolist()!r}")
    eig = np.linalg.eigvalsh(arr)
    if eig.min() <= 0.0:
        raise InvalidInputError(
            f"vehicle.inertia must be positive definite (smallest eigenvalue {eig.min():.3g}), "
            f"got {arr.tolist()!r}"
        )
    return arr


@dataclass(frozen=True)
class VehicleParams:
    """Quadrotor with a cable-suspended point-mass load.

    Parameters
    ----------
    quad_mass : float
        Quadrotor mass :math:`m_Q` in kg, > 0.
    load_mass : float
        Load mass :math:`m_L` in kg, > 0.
    cable_length : float
        Cable length :math:`l` in m, > 0.
    inertia : array_like
        Quadrotor inertia :math:`J_Q` in kg m^2 about the body axes: 3 numbers
        (diagonal) or a 3x3 symmetric positive-definite matrix.
    gravity : float, optional
        Gravitational acceleration :math:`g` in m/s^2, > 0 (default 9.81).
    rotors : RotorModel, optional
        The rotor geometry (spec "Rotor model"); ``None`` when the mission gives none.

    Raises
    ------
    InvalidInputError
        A ``ValueError`` naming the field and the bad value.

    Examples
    --------
    >>> VehicleParams.reference().quad_mass
    0.5
    """

    quad_mass: float
    load_mass: float
    cable_length: float
    inertia: np.ndarray = field(default_factory=lambda: np.diag([2.32e-3, 2.32e-3, 4e-3]))
    gravity: float = 9.81
    rotors: RotorModel | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "quad_mass", _finite_positive("quad_mass", self.quad_mass))
        object.__setattr__(self, "load_mass", _finite_positive("load_mass", self.load_mass))
        object.__setattr__(self, "cable_length",
                           _finite_positive("cable_length", self.cable_length))
        object.__setattr__(self, "gravity", _finite_positive("gravity", self.gravity))
        J = _inertia_matrix(self.inertia)
        J.setflags(write=False)
        object.__setattr__(self, "inertia", J)
        if self.rotors is not None and not isinstance(self.rotors, RotorModel):
            raise InvalidInputError(f"vehicle rotors must be a RotorModel or None, got "
                                    f"{type(self.rotors).__name__}")

    # dataclass equality on ndarray fields is ambiguous: define it explicitly
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, VehicleParams):
            return NotImplemented
        return (self.quad_mass == other.quad_mass and self.load_mass == other.load_mass
                and self.cable_length == other.cable_length and self.gravity == other.gravity
                and bool(np.array_equal(self.inertia, other.inertia))
                and self.rotors == other.rotors)

    def __hash__(self) -> int:
        return hash((self.quad_mass, self.load_mass, self.cable_length, self.gravity,
                     tuple(self.inertia.ravel()), self.rotors))

    @property
    def total_mass(self) -> float:
        """:math:`m_Q + m_L` in kg."""
        return self.quad_mass + self.load_mass

    @property
    def hover_thrust(self) -> float:
        """Thrust needed to hover with the load hanging, :math:`(m_Q + m_L) g` in N."""
        return self.total_mass * self.gravity

    @classmethod
    def reference(cls) -> "VehicleParams":
        """The paper authors' vehicle: m_Q = 0.5 kg, m_L = 0.087 kg, l = 1 m."""
        return cls(quad_mass=0.5, load_mass=0.087, cable_length=1.0,
                   inertia=np.diag([2.32e-3, 2.32e-3, 4e-3]), gravity=9.81)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> "VehicleParams":
        """Build from a mission's ``[vehicle]`` table (unknown keys are rejected)."""
        if not isinstance(data, Mapping):
            raise InvalidInputError(f"[vehicle] must be a table, got {type(data).__name__}")
        unknown = [k for k in data if k not in VEHICLE_KEYS]
        if unknown:
            raise InvalidInputError(
                f"unknown key vehicle.{unknown[0]}; allowed keys: {', '.join(VEHICLE_KEYS)}"
            )
        missing = [k for k in ("quad_mass", "load_mass", "cable_length", "inertia")
                   if k not in data]
        if missing:
            raise InvalidInputError(f"missing required key vehicle.{missing[0]}")
        base = ("quad_mass", "load_mass", "cable_length", "inertia", "gravity")
        return cls(**{k: data[k] for k in base if k in data},
                   rotors=RotorModel.from_mapping(data))

    def to_dict(self) -> dict:
        """JSON-ready dict as written in the sidecar (inertia always 3x3)."""
        return {"quad_mass": self.quad_mass, "load_mass": self.load_mass,
                "cable_length": self.cable_length,
                "inertia": [[float(v) for v in row] for row in self.inertia],
                "gravity": self.gravity,
                **(self.rotors.to_dict() if self.rotors is not None else {})}

    def replace(self, **changes: Any) -> "VehicleParams":
        """A copy with some fields changed (validated again)."""
        d = {"quad_mass": self.quad_mass, "load_mass": self.load_mass,
             "cable_length": self.cable_length, "inertia": self.inertia,
             "gravity": self.gravity, "rotors": self.rotors}
        d.update(changes)
        return VehicleParams(**d)
