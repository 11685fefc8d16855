"""Validated options of the full-state collocation planner (:func:`plan_collocation`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Optional

from dynamics.errors import InvalidInputError

from ..options import _LINEAR_SOLVERS, _check, validated_replace

__all__ = ["CollocationOptions"]

_SCHEMES = ("legendre",)


@dataclass(frozen=True)
class CollocationOptions:
    """Options of :func:`planner.collocation.plan_collocation` (validated on construction).

    Parameters
    ----------
    intervals_per_segment : int
        Uniform mesh intervals per waypoint segment, default 12.
    degree : int
        Degree of the Legendre-Gauss collocation polynomials (1..6), default 3.
    regularization : float
        Weight ``w`` of the input-rate regulariser in ``min_time`` (see
        :mod:`planner.collocation`), default 1e-4.
    sample_dt : float
        Step (s) of :meth:`~planner.collocation.CollocationResult.samples` when called
        without ``dt``, default 0.01.
    dense_dt : float
        Step (s) of the post-solve constraint check, default 0.005.
    check_tol : float
        Relative tolerance of that check, default 1e-3 (as the flat planner).
    backoff : float
        Relative tightening of every inequality at the collocation points, default 2e-3.
    tol : float
        Ipopt ``tol``, default 1e-6.
    max_iter : int
        Ipopt ``max_iter``, default 1000.
    max_cpu_time, max_wall_time : float or None
        Ipopt time limits (s) for the whole call: the time of earlier refinement levels and
        of assembling the current level's expressions is deducted from each Ipopt run's limit
        (CPU time from ``max_cpu_time``, wall time from ``max_wall_time``; casadi's
        ``nlpsol`` derivative generation, which happens after the limit is fixed, is not);
        ``None`` = no limit.
    print_level : int
        Ipopt ``print_level`` (0..12), default 0.
    linear_solver : str
        Ipopt linear solver; allowed: ``"mumps"``.
    expand : bool
        Expand the MX problem graph to SX before solving (faster evaluation), default True.
    scheme : str
        Collocation points; allowed: ``"legendre"`` (see :mod:`planner.collocation` for why:
        Gauss-Legendre conserves the quadratic invariants).
    max_refinements : int
        How many times the mesh may be doubled after a failed dense check (0..4), default 2.
    """

    intervals_per_segment: int = 12
    degree: int = 3
    regularization: float = 1e-4
    sample_dt: float = 0.01
    dense_dt: float = 0.005
    check_tol: float = 1e-3
    backoff: float = 2e-3
    tol: float = 1e-6
    max_iter: int = 1000
    max_cpu_time: Optional[float] = None
    max_wall_time: Optional[float] = None
    print_level: int = 0
    linear_solver: str = "mumps"
    expand: bool = True
    scheme: str = "legendre"
    max_refinements: int = 2

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("linear_solver", "scheme"):
                continue
            if f.name == "expand":
                _check(isinstance(v, bool), f"option expand must be True or False, got {v!r}")
                continue
            if v is None and f.name in ("max_cpu_time", "max_wall_time"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InvalidInputError(f"option {f.name} must be a finite number, got {v!r}")
        for name in ("intervals_per_segment", "degree", "max_iter", "print_level",
                     "max_refinements"):
            v = getattr(self, name)
            _check(float(v).is_integer(), f"option {name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        _check(4 <= self.intervals_per_segment <= 400,
               f"option intervals_per_segment must be in 4..400, got {self.intervals_per_segment}")
        _check(1 <= self.degree <= 6, f"option degree must be in 1..6, got {self.degree}")
        _check(0 <= self.regularization <= 1,
               f"option regularization must be in [0, 1], got {self.regularization}")
        _check(0 < self.sample_dt <= 1.0,
               f"option sample_dt must be in (0, 1] s, got {self.sample_dt}")
        _check(0 < self.dense_dt <= 0.01,
               f"option dense_dt must be in (0, 0.01] s, got {self.dense_dt}")
        _check(0 < self.check_tol < 0.1,
               f"option check_tol must be in (0, 0.1), got {self.check_tol}")
        _check(0 <= self.backoff < 0.05,
               f"option backoff must be in [0, 0.05), got {self.backoff}")
        _check(0 < self.tol < 1e-2, f"option tol must be in (0, 1e-2), got {self.tol}")
        _check(1 <= self.max_iter <= 100000,
               f"option max_iter must be in 1..100000, got {self.max_iter}")
        _check(0 <= self.print_level <= 12,
               f"option print_level must be in 0..12, got {self.print_level}")
        for name in ("max_cpu_time", "max_wall_time"):
            v = getattr(self, name)
            _check(v is None or v > 0, f"option {name} must be > 0 s or None, got {v!r}")
        _check(0 <= self.max_refinements <= 4,
               f"option max_refinements must be in 0..4, got {self.max_refinements}")
        _check(self.linear_solver in _LINEAR_SOLVERS,
               f"option linear_solver must be one of {', '.join(_LINEAR_SOLVERS)}, "
               f"got {self.linear_solver!r}")
        _check(self.scheme in _SCHEMES,
               f"option scheme must be one of {', '.join(_SCHEMES)}, got {self.scheme!r}")

    def replace(self, **changes) -> "CollocationOptions":
        """A validated copy with some options changed (unknown names raise)."""
        return validated_replace(self, changes)

