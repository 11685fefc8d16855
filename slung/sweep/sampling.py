"""The perturbations of a Monte-Carlo sweep: bounds, and one seeded sample per flight.

Flight ``i`` of a sweep with base seed ``S`` draws from its own generator,
``numpy.random.default_rng(SeedSequence(S).spawn(n)[i])`` (= ``SeedSequence(S, spawn_key=(i,))``,
so it does not depend on the number of flights, on the batching or on the workers), in this
order: the load-mass, cable-length and inertia fractions (uniform in ``[-e, e]``), the
position-offset distance (uniform in ``[0, d]``), the attitude-offset angle (uniform in
``[0, a]``) and the flight's verification seed (``--seed`` of ``slung verify``: the random
directions of the offsets). Every value is drawn whatever the bounds, so a bound set to zero
leaves the other draws unchanged. A flight is thus exactly
``slung verify PLAN.csv --seed SEED --load-mass-error X ...`` (:func:`verify_arguments`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from dynamics.errors import InvalidInputError

__all__ = ["Perturbations", "FlightSpec", "flight_spec", "sample_flights", "PERTURBATION_FIELDS",
           "SEED_LIMIT"]

#: The perturbation fields of a flight, in draw order (also the ``slung verify`` options).
PERTURBATION_FIELDS = ("load_mass_error", "cable_length_error", "inertia_error",
                       "position_offset", "attitude_offset_deg")

#: Flight verification seeds are drawn in ``[0, SEED_LIMIT)``.
SEED_LIMIT = 2 ** 31


def _bound(name: str, value: Any, hi: float | None) -> float:
    if isinstance(value, bool):
        raise InvalidInputError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (hi is not None and v >= hi):
        rng = f"[0, {hi:g})" if hi is not None else ">= 0"
        raise InvalidInputError(f"{name} must be in {rng}, got {value!r}")
    return v


@dataclass(frozen=True)
class Perturbations:
    """Bounds of the sampled perturbations (validated).

    Parameters
    ----------
    load_mass_error, cable_length_error, inertia_error : float
        Fractions in ``[0, 1)``: each flight flies ``(1 + u) m_L`` (``l``, ``J_Q``) with ``u``
        uniform in ``[-e, e]``.
    position_offset : float
        m, >= 0: initial load offset, distance uniform in ``[0, d]`` (random direction).
    attitude_offset_deg : float
        deg in ``[0, 180)``: initial attitude offset, angle uniform in ``[0, a]`` (random axis).
    """

    load_mass_error: float = 0.0
    cable_length_error: float = 0.0
    inertia_error: float = 0.0
    position_offset: float = 0.0
    attitude_offset_deg: float = 0.0

    def __post_init__(self):
        for name, hi in (("load_mass_error", 1.0), ("cable_length_error", 1.0),
                         ("inertia_error", 1.0), ("position_offset", None),
                         ("attitude_offset_deg", 180.0)):
            object.__setattr__(self, name, _bound(name, getattr(self, name), hi))

    def to_dict(self) -> dict:
        return asdict(self)

    def active(self) -> tuple[str, ...]:
        """The fields with a non-zero bound."""
        return tuple(f for f in PERTURBATION_FIELDS if getattr(self, f) > 0)


@dataclass(frozen=True)
class FlightSpec:
    """One flight of a sweep: its index, verification seed and sampled perturbations."""

    index: int
    seed: int
    load_mass_error: float
    cable_length_error: float
    inertia_error: float
    position_offset: float
    attitude_offset_deg: float

    def to_dict(self) -> dict:
        return asdict(self)

    def verify_fields(self) -> dict:
        """The :class:`~slung.verify.VerifyOptions` fields of this flight."""
        d = {f: getattr(self, f) for f in PERTURBATION_FIELDS}
        d["seed"] = self.seed
        return d


def _scaled(bound: float, u: float) -> float:
    return float(bound * u) if bound > 0 else 0.0   # never -0.0


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def flight_spec(seed: int, index: int, bounds: Perturbations) -> FlightSpec:
    """Flight ``index`` of a sweep with base seed ``seed`` (see the module docstring)."""
    seed = _check_seed(seed)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(index),)))
    u = rng.uniform(-1.0, 1.0, size=3)
    r = rng.uniform(0.0, 1.0, size=2)
    flight_seed = int(rng.integers(0, SEED_LIMIT))
    return FlightSpec(index=int(index), seed=flight_seed,
                      load_mass_error=_scaled(bounds.load_mass_error, u[0]),
                      cable_length_error=_scaled(bounds.cable_length_error, u[1]),
                      inertia_error=_scaled(bounds.inertia_error, u[2]),
                      position_offset=_scaled(bounds.position_offset, r[0]),
                      attitude_offset_deg=_scaled(bounds.attitude_offset_deg, r[1]))


def sample_flights(n: int, seed: int, bounds: Perturbations) -> list[FlightSpec]:
    """The ``n`` flights of a sweep, in index order."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidInputError(f"the number of flights must be an integer >= 1, got {n!r}")
    return [flight_spec(seed, i, bounds) for i in range(int(n))]
