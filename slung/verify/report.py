"""The report of one closed-loop verification flight (frozen)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["VerificationReport", "VERIFY_STATUSES"]

#: Possible values of :attr:`VerificationReport.status`.
VERIFY_STATUSES = ("passed", "failed", "simulation_failed")


_BUILTIN = "builtin hybrid simulator (RK4, inextensible cable, located mode switches)"


def _pct(fraction: float) -> str:
    return f"{fraction * 100:+.4g}%"


def _fmt_offset(po) -> str:
    if isinstance(po, tuple):
        return "(" + ", ".join(f"{v:g}" for v in po) + ") m"
    return f"{po:g} m"


@dataclass(frozen=True, eq=False)
class VerificationReport:
    """Result of :func:`verify` (frozen).

    Attributes
    ----------
    success : bool
        Simulation completed and every tolerance holds.
    status : str
        ``"passed"``, ``"failed"`` (a tolerance is exceeded) or ``"simulation_failed"``.
    message : str
        One-line summary (names the violated tolerance).
    stats : dict
        ``wall_time`` (s), ``steps``, ``events``, ``real_time_factor`` (simulated s per wall
        s), ``sim_path``, ``engine`` (``"builtin"`` or ``"mujoco"``) and, for MuJoCo,
        ``engine_model`` (one line: version, integrator, cable and actuator model).
    metrics : dict
        ``load_error_rms``, ``load_error_max``, ``load_error_max_settled``,
        ``load_error_final`` (m); ``Psi_R_max``, ``Psi_R_final``, ``Psi_q_max``,
        ``Psi_q_final`` (against the controller's commands, taut samples for ``Psi_q``);
        ``min_tension``, ``peak_thrust`` (N); ``slack_time``, ``saturation_time`` (s: the
        unsaturated thrust command outside the thrust limits or, with MuJoCo rotors, a rotor
        command clipped to the rotor range), ``rotor_saturation_time`` (s: a rotor at its
        limit after the allocation; ``None`` without a rotor model and rotor limits);
        ``events`` (mode switches).
    simulation : SimulationResult
    t : ndarray (N,)
        Sample times, s.
    load_error : ndarray (N,)
        ``|x_L - x_L^d|`` along the flight, m.
    reference_xL : ndarray (N, 3)
        Reference load positions at the sample times, m.
    monitor : dict
        The controller's monitor arrays (``Psi_R``, ``Psi_q``, ``e_x``, ...).
    options : VerifyOptions
    """

    success: bool
    status: str
    message: str
    stats: dict
    metrics: dict
    simulation: Any
    t: np.ndarray
    load_error: np.ndarray
    reference_xL: np.ndarray
    monitor: dict = field(default_factory=dict)
    options: Any = None

    @property
    def passed(self) -> bool:
        """Alias of :attr:`success`."""
        return self.success

    def sample(self, t) -> dict:
        """Interpolated flight at times ``t`` (s): ``full`` state (30,) or (M, 30) from
        :meth:`SimulationResult.sample` and the load error (m)."""
        full = self.simulation.sample(t)
        err = np.interp(np.asarray(t, dtype=float), self.t, self.load_error)
        return {"full": full, "load_error": err}

    def to_text(self) -> str:
        """Multi-line human-readable report (the ``slung verify`` output)."""
        m = self.metrics
        o = self.options
        lines = [
            f"verification {self.status.upper()}: {self.message}",
            f"  perturbations  load mass {_pct(o.load_mass_error)}, cable length "
            f"{_pct(o.cable_length_error)}, inertia {_pct(o.inertia_error)}, position offset "
            f"{_fmt_offset(o.position_offset)}, "
            f"attitude offset {o.attitude_offset_deg:g} deg (seed {o.seed})",
            f"  controller     hybrid (Prop. 3 taut / Lee 2010 slack), derivatives "
            f"{o.derivatives}, thrust saturation {'on' if o.saturate else 'off'}, "
            f"dt {o.dt * 1e3:g} ms" + (", compiled simulator (jit)" if o.jit else ""),
            f"  load error     max {m['load_error_max'] * 1e3:.3f} mm, rms "
            f"{m['load_error_rms'] * 1e3:.3f} mm, final {m['load_error_final'] * 1e3:.3f} mm "
            f"(tolerance max {o.max_error * 1e3:g} mm after {o.settle_time:g} s"
            + (f", final {o.final_error * 1e3:g} mm" if o.final_error is not None else "") + ")",
            f"  attitude       Psi_R max {m['Psi_R_max']:.3g}, final {m['Psi_R_final']:.3g}; "
            f"Psi_q max {m['Psi_q_max']:.3g}, final {m['Psi_q_final']:.3g}",
            f"  tension        min {m['min_tension']:.4g} N; slack for {m['slack_time']:.3f} s "
            f"({m['events']} mode switches)",
            f"  thrust         peak {m['peak_thrust']:.4g} N; saturated for "
            f"{m['saturation_time']:.3f} s",
            *([f"  rotors         allocated with per-rotor limits; a rotor saturated for "
               f"{m['rotor_saturation_time']:.3f} s"]
              if m.get('rotor_saturation_time') is not None else []),
            f"  simulation     {self.simulation.message}; {self.stats['wall_time']:.2f} s wall "
            f"({self.stats['real_time_factor']:.0f}x real time)",
            f"  engine         {self.stats.get('engine_model') or _BUILTIN}",
        ]
        return "\n".join(lines)

    def summary(self) -> str:
        """Alias of :meth:`to_text` (used by ``slung plan --verify``)."""
        return self.to_text()
