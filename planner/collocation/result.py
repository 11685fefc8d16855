"""The result of the full-state collocation planner, evaluated on its polynomials."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from dynamics.errors import InvalidInputError
from dynamics.models import params_vector

from .model import I_F, I_M, I_OM, I_VL, I_W, I_XL, _outputs_np
from .tables import _gauss_tables, _lagrange_basis

__all__ = ["CollocationResult"]


@dataclass(frozen=True, eq=False)
class CollocationResult:
    """A solved full-state collocation plan (same public surface as ``PlanResult``).

    Attributes
    ----------
    success : bool
        Ipopt converged and the dense constraint check passed.
    status : str
        Ipopt return status.
    message : str
        One line for humans.
    stats : dict
        ``iterations``, ``solve_time_s``, ``setup_time_s``, ``objective``, ``n_variables``,
        ``n_constraints``, ``max_violation`` (dense check, relative), ``worst_constraint``,
        invariant errors at the nodes, ``method = "collocation"``.
    duration : float
        Planned duration in s.
    mission : Mission
    mesh_t : ndarray (N+1,)
        Mesh node times (s).
    values : ndarray (N, d+1, 23)
        Per interval the state at ``tau = 0`` and at the ``d`` collocation points.
    degree : int
        Collocation degree ``d``.
    sample_dt : float
        Default step (s) of :meth:`samples`.
    limits_dict : dict
        The mission's limits as echoed in the sidecar.
    waypoint_times : tuple of float
        When the load passes each waypoint (s).
    """

    success: bool
    status: str
    message: str
    stats: dict
    duration: float
    mission: Any
    mesh_t: np.ndarray
    values: np.ndarray
    degree: int
    sample_dt: float = 0.01
    limits_dict: dict = field(default_factory=dict)
    waypoint_times: tuple = field(default_factory=tuple)

    # ------------------------------------------------------------ evaluation ------------
    def state(self, t) -> np.ndarray:
        """Collocated state ``y`` (N, 23) at times ``t`` (s, clipped to [0, duration])."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        tau, _, _ = _gauss_tables(self.degree)
        n_int = self.values.shape[0]
        k = np.clip(np.searchsorted(self.mesh_t, t, side="right") - 1, 0, n_int - 1)
        h = self.mesh_t[k + 1] - self.mesh_t[k]
        L = _lagrange_basis(tau, (t - self.mesh_t[k]) / h)
        return np.einsum("nr,nrx->nx", L, self.values[k])

    def sample(self, t) -> dict:
        """Every output column at times ``t`` (s), evaluated on the collocation polynomials.

        Returns
        -------
        dict
            ``'t'`` (N,), ``'xL' 'vL' 'aL' 'xQ' 'vQ' 'q' 'omega' 'Omega' 'M'`` (N, 3),
            ``'R'`` (N, 3, 3), ``'f' 'tension' 'psi'`` (N,); SI units.
        """
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        y = self.state(t)
        out = _outputs_np(y, params_vector(self.mission.vehicle))
        R = out["R"]
        b2 = R[:, :, 1]
        psi = np.unwrap(np.arctan2(-b2[:, 0], b2[:, 1]))
        return {"t": t, "xL": y[:, I_XL], "vL": y[:, I_VL], "aL": out["aL"],
                "xQ": out["xQ"], "vQ": out["vQ"],
                "q": out["q"], "omega": y[:, I_W], "R": R, "Omega": y[:, I_OM],
                "f": y[:, I_F], "M": y[:, I_M], "tension": out["tension"], "psi": psi}

    def samples(self, dt: Optional[float] = None) -> dict:
        """:meth:`sample` on the uniform grid ``t = 0..duration`` (step <= ``dt``)."""
        return self.sample(self.sample_times(dt))

    def sample_times(self, dt: Optional[float] = None) -> np.ndarray:
        """Uniform grid ``0..duration`` with step <= ``dt`` (default ``sample_dt``)."""
        dt = self.sample_dt if dt is None else dt
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (
                math.isfinite(dt) and dt > 0):
            raise InvalidInputError(f"dt must be a positive number of seconds, got {dt!r}")
        n = max(int(math.ceil(self.duration / dt - 1e-9)), 1)
        return np.linspace(0.0, self.duration, n + 1)

    def sidecar(self) -> dict:
        """Sidecar JSON dict (spec ``interfaces.md``) with ``"method": "collocation"``."""
        st = self.stats
        m = self.mission
        obj = m.objective
        return {"name": m.name,
                "vehicle": m.vehicle.to_dict(),
                "limits": dict(self.limits_dict),
                "duration": float(self.duration),
                "solver": {"status": self.status, "success": bool(self.success),
                           "iterations": int(st.get("iterations", 0)),
                           "solve_time_s": float(st.get("solve_time_s", 0.0)),
                           "setup_time_s": float(st.get("setup_time_s", 0.0)),
                           "objective": float(st.get("objective", float("nan"))),
                           "method": "collocation"},
                "method": "collocation",
                "objective": {"mode": obj.mode,
                              "duration": None if obj.duration is None else float(obj.duration)},
                "waypoints": [{"position": [float(v) for v in np.asarray(w.position).reshape(3)],
                               "time": float(t)}
                              for w, t in zip(m.waypoints, self.waypoint_times, strict=True)],
                "collocation": {"degree": self.degree, "scheme": "legendre",
                                "intervals": int(self.values.shape[0]),
                                "mesh_t": [float(v) for v in self.mesh_t]}}

    def to_csv(self, path, dt: Optional[float] = None):
        """Write ``path`` (CSV) and its sidecar JSON (``planner.csvio.write_trajectory_files``)."""
        from planner.csvio import write_trajectory_files

        return write_trajectory_files(path, self.samples(dt), self.sidecar())

