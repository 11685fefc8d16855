"""Result types of the hybrid simulator: :class:`HybridState`, :class:`Event`,
:class:`SimulationResult` (paper Section II-C; state layouts in :mod:`dynamics.state`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidInputError
from ..so3 import project_to_so3
from ..state import F_OMEGA, F_OMEGA_BODY, F_Q, F_R, F_VL, F_VQ, F_XL, F_XQ, TAUT

__all__ = ["HybridState", "Event", "SimulationResult", "STATUSES"]

#: Possible values of :attr:`SimulationResult.status`.
STATUSES = ("completed", "diverged", "non_finite")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class HybridState:
    """Snapshot of the hybrid state handed to controllers.

    Attributes
    ----------
    mode : str
        ``'taut'`` or ``'slack'``.
    full : ndarray (30,)
        Full layout ``[x_L, v_L, x_Q, v_Q, q, omega, R (row-major), Omega]`` (SI units).
    native : ndarray (24,)
        The mode's own state vector (taut or slack layout of :mod:`dynamics.state`).
    """

    mode: str
    full: np.ndarray
    native: np.ndarray

    @property
    def taut(self) -> bool:
        """True in the taut mode."""
        return self.mode == TAUT

    @property
    def x_L(self) -> np.ndarray:
        """Load position, m."""
        return self.full[F_XL]

    @property
    def v_L(self) -> np.ndarray:
        """Load velocity, m/s."""
        return self.full[F_VL]

    @property
    def x_Q(self) -> np.ndarray:
        """Quadrotor position, m."""
        return self.full[F_XQ]

    @property
    def v_Q(self) -> np.ndarray:
        """Quadrotor velocity, m/s."""
        return self.full[F_VQ]

    @property
    def q(self) -> np.ndarray:
        """Unit vector quadrotor -> load."""
        return self.full[F_Q]

    @property
    def omega(self) -> np.ndarray:
        """Cable angular velocity (world frame), rad/s."""
        return self.full[F_OMEGA]

    @property
    def R(self) -> np.ndarray:
        """Attitude, 3x3 body -> world."""
        return self.full[F_R].reshape(3, 3)

    @property
    def Omega(self) -> np.ndarray:
        """Body angular velocity, rad/s."""
        return self.full[F_OMEGA_BODY]


@dataclass(frozen=True, eq=False)
class Event:
    """A located mode switch.

    Attributes
    ----------
    time : float
        Event time, s.
    kind : str
        ``'slack'`` (taut -> slack, tension reached 0) or ``'taut'`` (slack -> taut, cable
        re-tightened; :func:`dynamics.models.retaut_reset` applied).
    full_before, full_after : ndarray (30,)
        Full state just before and just after the transition map.
    """

    time: float
    kind: str
    full_before: np.ndarray
    full_after: np.ndarray


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Time series of a hybrid simulation (frozen).

    Attributes
    ----------
    t : ndarray (N,)
        Sample times, s (every ``record_every`` steps, plus the last state reached).
    full : ndarray (N, 30)
        Full states.
    inputs : ndarray (N, 4)
        Input ``(f, M)`` applied from each sample time on (held over the step). The last row of
        a completed run is the controller's output at the final state (not applied); the last
        row of a run stopped by divergence is NaN (no input was computed there).
    tension : ndarray (N,)
        Cable tension ``T(x, u)`` in N (0 when slack).
    mode : ndarray (N,) of str
        ``'taut'`` or ``'slack'``.
    events : tuple of Event
        Located mode switches.
    status : str
        One of ``'completed'``, ``'diverged'``, ``'non_finite'``.
    message : str
        Human-readable outcome.
    stats : dict
        ``steps``, ``wall_time`` (s), ``events``, ``path`` (``'fast'``/``'generic'``), and on the
        fast path ``chunks``, ``chunks_interrupted``, ``build_time`` (s) and, with ``jit=True``,
        ``jit`` (what the compiler step did).
    """

    t: np.ndarray
    full: np.ndarray
    inputs: np.ndarray
    tension: np.ndarray
    mode: np.ndarray
    events: tuple
    status: str
    message: str
    stats: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """True when the simulation reached ``t_final``."""
        return self.status == "completed"

    @property
    def x_L(self) -> np.ndarray:
        """Load positions (N, 3), m."""
        return self.full[:, F_XL]

    @property
    def v_L(self) -> np.ndarray:
        """Load velocities (N, 3), m/s."""
        return self.full[:, F_VL]

    @property
    def x_Q(self) -> np.ndarray:
        """Quadrotor positions (N, 3), m."""
        return self.full[:, F_XQ]

    @property
    def v_Q(self) -> np.ndarray:
        """Quadrotor velocities (N, 3), m/s."""
        return self.full[:, F_VQ]

    @property
    def q(self) -> np.ndarray:
        """Cable directions (N, 3)."""
        return self.full[:, F_Q]

    @property
    def omega(self) -> np.ndarray:
        """Cable angular velocities (N, 3), rad/s."""
        return self.full[:, F_OMEGA]

    @property
    def R(self) -> np.ndarray:
        """Attitudes (N, 3, 3)."""
        return self.full[:, F_R].reshape(-1, 3, 3)

    @property
    def Omega(self) -> np.ndarray:
        """Body angular velocities (N, 3), rad/s."""
        return self.full[:, F_OMEGA_BODY]

    @property
    def thrust(self) -> np.ndarray:
        """Thrust f (N,), N."""
        return self.inputs[:, 0]

    @property
    def moment(self) -> np.ndarray:
        """Moments M (N, 3), N m."""
        return self.inputs[:, 1:4]

    @property
    def taut(self) -> np.ndarray:
        """Boolean mask of taut samples (N,)."""
        return self.mode == TAUT

    def sample(self, t) -> np.ndarray:
        """Full state at times ``t`` by linear interpolation between samples.

        ``R`` is re-projected onto SO(3) (SVD polar factor) and ``q`` re-normalised.

        Parameters
        ----------
        t : float or array_like (M,)
            Times within ``[t[0], t[-1]]``, s.

        Returns
        -------
        ndarray (30,) for a scalar ``t``, else (M, 30).
        """
        tt = np.asarray(t, dtype=float)
        scalar = tt.ndim == 0
        tt = np.atleast_1d(tt)
        if tt.ndim != 1 or not np.all(np.isfinite(tt)):
            raise InvalidInputError("sample: t must be a finite scalar or 1-D array")
        lo, hi = float(self.t[0]), float(self.t[-1])
        span = 1e-12 * max(1.0, abs(hi))
        if tt.size and (tt.min() < lo - span or tt.max() > hi + span):
            raise InvalidInputError(
                f"sample: times must lie in [{lo:g}, {hi:g}] s, got [{tt.min():g}, {tt.max():g}]")
        tt = np.clip(tt, lo, hi)
        if self.t.size == 1:
            out = np.repeat(self.full, tt.size, axis=0)
        else:
            i = np.clip(np.searchsorted(self.t, tt, side="right") - 1, 0, self.t.size - 2)
            t0, t1 = self.t[i], self.t[i + 1]
            w = np.where(t1 > t0, (tt - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0)[:, None]
            out = (1.0 - w) * self.full[i] + w * self.full[i + 1]
        out[:, F_R] = project_to_so3(out[:, F_R].reshape(-1, 3, 3)).reshape(-1, 9)
        out[:, F_Q] /= np.linalg.norm(out[:, F_Q], axis=1, keepdims=True)
        return out[0] if scalar else out
