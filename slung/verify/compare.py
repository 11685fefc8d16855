r"""Fly one plan in both engines (builtin and MuJoCo) and compare the load paths.

:func:`compare_engines` flies the same controller (same gains, command derivatives, initial
state and perturbations: one :func:`~slung.verify.closed_loop._prepare`) in the builtin hybrid
simulator and in MuJoCo, reports both verifications and the largest distance between the two
load paths (``slung verify --engine both``). With a rotor model only MuJoCo flies rotors (the
inverse mixer, commands clipped to the rotor range); the builtin engine applies ``(f, M)`` as
commanded (collective thrust limits only), so rotor clipping shows up as a difference too.

On benign plans with exact parameters the paths agree to a fraction of a millimetre with the
default MuJoCo cable (``solref = (0.002, 1)``). The residual is the cable's elasticity in
MuJoCo: the builtin cable is inextensible (a holonomic constraint while taut), MuJoCo's tendon
limit is a soft constraint solved at the acceleration level, which does not see the swing's
centripetal acceleration ``l |omega|^2`` along the cable; the constraint's reference spring
(stiffness ``K = m_eff d k ~ m_eff / tau^2``, ``tau`` the ``solref`` time constant,
:func:`slung.verify.mujoco_model.cable_effective_stiffness`) holds it, so the cable stretches by
``~ l |omega|^2 tau^2`` and the load rides that much lower on the swing. The residual scales with
``tau^2`` (i.e. ``1/K``). Measured on the built-in examples (exact parameters, RK4, 1 ms): max load
error against the plan, builtin / MuJoCo (default cable); the largest
``|x_L^builtin - x_L^mujoco|`` for three cable stiffnesses (``K`` for the reference vehicle,
``m_eff = m_Q m_L/(m_Q + m_L) = 0.074 kg``); and the largest stretch with the default cable:

============  =============  ==============  ================  ===============  =========
example       error builtin  error MuJoCo    diff, tau = 2 ms  5 ms             20 ms
                             (tau = 2 ms)    K = 1.85e4 N/m    K = 2.96e3 N/m   K = 185
============  =============  ==============  ================  ===============  =========
rest_to_rest  1.146 mm       1.122 mm        0.039 mm (29 um)  0.30 mm          4.1 mm
waypoints_3d  1.227 mm       1.213 mm        0.128 mm (63 um)  0.89 mm          11.1 mm
fixed_time    0.188 mm       0.188 mm        0.002 mm (4 um)   0.010 mm         0.12 mm
obstacle      1.829 mm       1.819 mm        0.116 mm (86 um)  0.86 mm          13.4 mm
aggressive    2.695 mm       2.700 mm        0.149 mm (92 um)  1.05 mm          14.7 mm
============  =============  ==============  ================  ===============  =========

``tau = 20 ms`` is MuJoCo's own default ``solref`` (all five still pass the 5 cm tolerance);
``tau = 2 ms`` is the stiffest MuJoCo accepts at a 1 ms step (``refsafe``: ``tau >= 2 dt``).
MuJoCo's first-order integrators add their own error: ``Euler``/``implicitfast`` give 3.3 mm
(rest_to_rest) and 15 mm (aggressive) at 1 ms, hence RK4 by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from dynamics.state import F_XL, F_XQ

from .closed_loop import _fly, _prepare, read_plan_file, sidecar_rotors
from .options import VerifyOptions
from .report import VerificationReport

__all__ = ["EngineComparison", "compare_engines", "compare_file", "load_path_difference"]


def load_path_difference(a, b) -> dict:
    """Largest ``|x_L^a - x_L^b|`` of two :class:`~dynamics.simulate.SimulationResult` over
    ``a``'s samples inside both flights: ``max`` (m), ``time`` (s), ``quad_max`` (m, the same
    for ``x_Q``)."""
    t = np.asarray(a.t, dtype=float)
    inside = t <= float(b.t[-1]) + 1e-12
    if not np.any(inside):
        return {"max": float("nan"), "time": float("nan"), "quad_max": float("nan")}

    def dist(sl):
        other = np.column_stack([np.interp(t, b.t, b.full[:, sl][:, j]) for j in range(3)])
        return np.linalg.norm(np.asarray(a.full[:, sl]) - other, axis=1)

    dl, dq = dist(F_XL), dist(F_XQ)
    i = int(np.argmax(np.where(inside, dl, -1.0)))
    return {"max": float(dl[i]), "time": float(t[i]), "quad_max": float(np.max(dq[inside]))}


@dataclass(frozen=True, eq=False)
class EngineComparison:
    """Both verifications of one plan and the distance between their load paths.

    Attributes
    ----------
    builtin, mujoco : VerificationReport
    load_path_max : float
        Largest ``|x_L^builtin(t) - x_L^mujoco(t)|``, m.
    load_path_time : float
        Where it occurs, s.
    quad_path_max : float
        The same for the quadrotor, m.
    """

    builtin: VerificationReport
    mujoco: VerificationReport
    load_path_max: float
    load_path_time: float
    quad_path_max: float

    @property
    def success(self) -> bool:
        """Both verifications passed."""
        return self.builtin.success and self.mujoco.success

    def to_text(self) -> str:
        """Both reports and the comparison line (the ``--engine both`` output)."""
        return "\n".join([
            "[builtin] " + self.builtin.to_text(),
            "[mujoco] " + self.mujoco.to_text(),
            f"engines agree: largest load path difference {self.load_path_max * 1e3:.3f} mm "
            f"at t = {self.load_path_time:.3f} s (quadrotor {self.quad_path_max * 1e3:.3f} mm); "
            f"max load error builtin {self.builtin.metrics['load_error_max'] * 1e3:.3f} mm, "
            f"mujoco {self.mujoco.metrics['load_error_max'] * 1e3:.3f} mm",
        ])


def compare_engines(reference, params, options: VerifyOptions | None = None, *, limits=None,
                    planned_samples: Mapping | None = None,
                    controller_gains: Mapping | None = None, rotors=None) -> EngineComparison:
    """Fly ``reference`` in both engines (arguments as :func:`~slung.verify.verify`;
    ``options.engine`` is ignored) and compare the load paths."""
    options = options or VerifyOptions()
    fl = _prepare(reference, params, options, limits, controller_gains)
    rb = _fly(fl, options.replace(engine="builtin"), planned_samples, None)
    rm = _fly(fl, options.replace(engine="mujoco"), planned_samples, rotors)
    d = load_path_difference(rb.simulation, rm.simulation)
    return EngineComparison(builtin=rb, mujoco=rm, load_path_max=d["max"],
                            load_path_time=d["time"], quad_path_max=d["quad_max"])


def compare_file(csv_path, options: VerifyOptions | None = None, *,
                 check_rows: bool = True) -> EngineComparison:
    """:func:`compare_engines` for a trajectory file (as :func:`~slung.verify.verify_file`,
    rows checked against the sidecar's spline first)."""
    f = read_plan_file(csv_path, check_rows)
    return compare_engines(f["reference"], f["params"], options, limits=f["limits"],
                           planned_samples=f["planned_samples"],
                           rotors=sidecar_rotors(f["sidecar"]))
