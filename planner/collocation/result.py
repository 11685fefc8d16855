"""The result of the full-state collocation planner, evaluated on its polynomials."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dynamics.models import params_vector
from dynamics.rotors import rotor_columns
from planner.result_base import PlanResultBase

from .model import I_F, I_M, I_OM, I_VL, I_W, I_XL, _outputs_np
from .tables import _gauss_tables, _lagrange_basis

__all__ = ["CollocationResult"]


@dataclass(frozen=True, eq=False)
class CollocationResult(PlanResultBase):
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
    plan_options: Any = None      # PlanOptions whose limit defaults the plan enforced

    METHOD = "collocation"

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
                "f": y[:, I_F], "M": y[:, I_M], "tension": out["tension"], "psi": psi,
                **rotor_columns(self.mission.vehicle.rotors, y[:, I_F], y[:, I_M])}

    def _default_dt(self) -> float:
        return self.sample_dt

    def _plan_options(self):
        return self.plan_options

    def _sidecar_method(self) -> dict:
        st = self.stats
        return {"method": "collocation",
                "solver_setup_time_s": float(st.get("setup_time_s", 0.0)),
                "collocation": {"degree": self.degree, "scheme": "legendre",
                                "intervals": int(self.values.shape[0]),
                                "mesh_t": [float(v) for v in self.mesh_t]}}


