"""The planner's result object (frozen)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .trajectory import FlatTrajectory

__all__ = ["PlanResult"]


@dataclass(frozen=True, eq=False)
class PlanResult:
    """A planned trajectory that passed the dense constraint check.

    Attributes
    ----------
    success : bool
        Always ``True`` for a returned result (failures raise typed errors).
    status : str
        Ipopt's return status (e.g. ``"Solve_Succeeded"``).
    message : str
        One-line summary.
    stats : dict
        ``iterations``, ``solve_time_s``, ``setup_time_s`` (building the NLP; 0 when cached),
        ``total_time_s``, ``objective``, ``refinements``, ``dense_check_margins``
        (worst relative margin of every constraint, >= -check_tol); free-duration
        ``min_time`` adds ``strategy`` (``"exact/ctrlN"`` or ``"lbfgs/ctrlN"``: Hessian and
        control points per segment of the returned plan) and ``attempts`` (each strategy
        tried with its Ipopt status).
    duration : float
        Duration in s.
    mission : planner.mission.Mission
    trajectory : FlatTrajectory
    waypoint_times : tuple of float
        When the load passes each waypoint (s).
    options : PlanOptions
    """

    success: bool
    status: str
    message: str
    stats: dict
    duration: float
    mission: Any
    trajectory: FlatTrajectory
    waypoint_times: tuple = field(default_factory=tuple)
    options: Any = None

    def sample(self, t) -> dict:
        """Exact flatness-map evaluation at times ``t`` (s).

        Returns a dict with the keys of ``FlatnessMap.evaluate`` plus ``t`` and ``psi``.
        """
        return self.trajectory.sample(t, self.mission.vehicle)

    def sample_times(self, dt: float | None = None) -> np.ndarray:
        """Uniform grid ``0..duration`` with step <= ``dt`` (default ``options.sample_dt``)."""
        if dt is None:
            dt = self.options.sample_dt if self.options is not None else 0.01
        if not (dt > 0 and math.isfinite(dt)):
            from dynamics.errors import InvalidInputError
            raise InvalidInputError(f"dt must be a positive number of seconds, got {dt!r}")
        n = max(int(math.ceil(self.duration / dt - 1e-9)), 1)
        return np.linspace(0.0, self.duration, n + 1)

    def samples(self, dt: float | None = None) -> dict:
        """:meth:`sample` on the uniform grid ``t = 0..duration`` (step <= ``dt``)."""
        return self.sample(self.sample_times(dt))

    # ------------------------------------------------------------ interop (planner.interop) -
    def rotorpy_trajectory(self, body: str = "quadrotor"):
        """rotorpy trajectory of the quadrotor (default) or the load, for this vehicle."""
        return self.trajectory.rotorpy_trajectory(body, self.mission.vehicle)

    def udaan_setpoint(self):
        """udaan setpoint of the load: ``get(t) -> (pos, vel, acc)``, ``get_jet(t, order)``."""
        return self.trajectory.udaan_setpoint()

    def to_scipy(self):
        """The load spline as ``scipy.interpolate.BSpline`` (t in s)."""
        return self.trajectory.to_scipy()

    def to_drake(self):
        """The load spline as ``pydrake.trajectories.BsplineTrajectory`` (needs drake)."""
        return self.trajectory.to_drake()

    def sidecar(self) -> dict:
        """The sidecar JSON dict of ``shared/spec/interfaces.md``, extended.

        Extra keys: ``objective`` (mode, duration, smoothness_order), ``waypoints``
        (position, time), ``trajectory`` (:meth:`FlatTrajectory.to_dict`), ``name``,
        ``obstacles`` (center, radius), ``enforced_limits`` (every limit the planner
        enforced, with its default safety limits) and ``solver.method``.
        """
        m = self.mission
        obj = m.objective
        return {
            "name": m.name,
            "vehicle": m.vehicle.to_dict(),
            "limits": m.limits.to_dict(),
            "duration": float(self.duration),
            "solver": {"status": self.status, "success": bool(self.success),
                       "iterations": int(self.stats.get("iterations", 0)),
                       "solve_time_s": float(self.stats.get("solve_time_s", 0.0)),
                       "objective": float(self.stats.get("objective", math.nan)),
                       "method": "flat_spline"},
            "objective": {"mode": obj.mode,
                          "duration": None if obj.duration is None else float(obj.duration),
                          "smoothness_order": int(obj.smoothness_order)},
            "waypoints": [{"position": [float(v) for v in np.asarray(w.position).reshape(3)],
                           "time": float(t)}
                          for w, t in zip(m.waypoints, self.waypoint_times, strict=True)],
            "obstacles": [{"center": [float(v) for v in np.asarray(o.center).reshape(3)],
                           "radius": float(o.radius)} for o in m.obstacles],
            "enforced_limits": self.enforced_limits(),
            "trajectory": self.trajectory.to_dict(),
        }

    def enforced_limits(self) -> dict:
        """Every limit the planner enforced (SI; angles in degrees), defaults included.

        ``thrust_lower``/``thrust_upper`` are the bounds after ``control_reserve``;
        ``tension_min`` is the mission's value or the default fraction of ``m_L g``;
        ``max_tilt_deg``/``max_cable_angle_deg`` the mission's or the default safety limits.
        """
        from .constraints import resolve_limits
        from .options import PlanOptions

        r = resolve_limits(self.mission, self.options or PlanOptions())
        out = {"thrust_lower": r.thrust_lower, "thrust_upper": r.thrust_upper,
               "tension_min": r.tension_min}
        if r.tilt_deg is not None:
            out["max_tilt_deg"] = r.tilt_deg
        if r.cable_deg is not None:
            out["max_cable_angle_deg"] = r.cable_deg
        if math.isfinite(r.max_body_rate):
            out["max_body_rate"] = r.max_body_rate
        if math.isfinite(r.max_load_speed):
            out["max_load_speed"] = r.max_load_speed
        return out
