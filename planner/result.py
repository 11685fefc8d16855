"""The planner's result object (frozen)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .result_base import PlanResultBase
from .trajectory import FlatTrajectory

__all__ = ["PlanResult"]


@dataclass(frozen=True, eq=False)
class PlanResult(PlanResultBase):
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
        (worst relative margin of every constraint, >= -check_tol), ``waypoint_miss_m``
        (largest distance of the load from a waypoint at its passage time, m; the boundary
        and waypoint rows hold to ``planner.nlp.PLAN_EQUALITY_TOL`` whatever the
        status); free-duration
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

    METHOD = "flat_spline"

    def sample(self, t) -> dict:
        """Exact flatness-map evaluation at times ``t`` (s).

        Returns a dict with the keys of ``FlatnessMap.evaluate`` plus ``t`` and ``psi``.
        """
        return self.trajectory.sample(t, self.mission.vehicle)

    def _default_dt(self) -> float:
        return self.options.sample_dt if self.options is not None else 0.01

    def _sidecar_method(self) -> dict:
        return {"trajectory": self.trajectory.to_dict()}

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

