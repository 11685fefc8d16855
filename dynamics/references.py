r"""Analytic flat-output references (load position and yaw with exact derivatives).

Every reference implements the *FlatReference* protocol used by the controllers,
the verifier and the notebooks:

- ``duration`` : float, s (``inf`` for periodic references without an end);
- ``flat_derivatives(t) -> (xL_derivs, psi_derivs)`` with shapes (N, 3, 7) and (N, 3):
  :math:`x_L^{(k)}(t)` for ``k = 0..6`` and :math:`(\psi, \dot\psi, \ddot\psi)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidInputError


def _sin_derivs(amplitude: float, w: float, phase: float, t: np.ndarray, n: int) -> np.ndarray:
    """:math:`d^k/dt^k\\, A \\sin(w t + \\phi) = A w^k \\sin(w t + \\phi + k\\pi/2)`, k < n."""
    k = np.arange(n)
    return amplitude * w ** k[None, :] * np.sin(w * t[:, None] + phase + k[None, :] * np.pi / 2)


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} must be finite, got {value!r}")
    return v


@dataclass(frozen=True)
class CircularLoadTrajectory:
    r"""The paper's load trajectory, eqs. (46)-(47).

    .. math::
        x_L(t) = (A_x \sin(2\pi t/T_0),\ A_y \cos(2\pi t/T_0),\ A_z),\qquad \psi \equiv 0

    Parameters
    ----------
    Ax, Ay, Az : float
        Amplitudes and height in m.
    T0 : float
        Period in s (> 0).
    duration : float
        How long the reference lasts, s (default one period).
    """

    Ax: float = 1.0
    Ay: float = 1.5
    Az: float = 0.0
    T0: float = 4.0
    duration: float = float("nan")

    def __post_init__(self):
        for name in ("Ax", "Ay", "Az"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        T0 = _finite("T0", self.T0)
        if T0 <= 0:
            raise InvalidInputError(f"T0 must be > 0, got {T0!r}")
        object.__setattr__(self, "T0", T0)
        d = float(self.duration)
        if math.isnan(d):
            d = T0
        if not d > 0:
            raise InvalidInputError(f"duration must be > 0, got {self.duration!r}")
        object.__setattr__(self, "duration", d)

    def flat_derivatives(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        w = 2.0 * np.pi / self.T0
        X = np.zeros((t.size, 3, 7))
        X[:, 0, :] = _sin_derivs(self.Ax, w, 0.0, t, 7)
        X[:, 1, :] = _sin_derivs(self.Ay, w, np.pi / 2, t, 7)
        X[:, 2, 0] = self.Az
        return X, np.zeros((t.size, 3))


@dataclass(frozen=True)
class SumOfSinesTrajectory:
    r"""A smooth load trajectory :math:`x_L(t) = c + \sum_j a_j \sin(w_j t + \phi_j)` per axis.

    With yaw :math:`\psi(t) = \psi_0 + \sum_j b_j \sin(\nu_j t + \chi_j)`.  Used as the
    "random smooth" reference of the tests (see :meth:`random`).

    Parameters
    ----------
    center : (3,) array
        Offset c, m.
    amplitudes, frequencies, phases : (3, K) arrays
        Per axis, K terms: m, rad/s, rad.
    yaw_terms : (3, Ky) array
        Rows: amplitudes (rad), frequencies (rad/s), phases (rad) of the yaw terms.
    yaw0 : float
        Constant yaw offset, rad.
    duration : float
        s.
    """

    center: np.ndarray
    amplitudes: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray
    yaw_terms: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))
    yaw0: float = 0.0
    duration: float = 5.0

    def __post_init__(self):
        for name in ("center", "amplitudes", "frequencies", "phases", "yaw_terms"):
            a = np.array(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(a)):
                raise InvalidInputError(f"{name} must be finite")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if self.amplitudes.shape != self.frequencies.shape or \
                self.amplitudes.shape != self.phases.shape or self.amplitudes.shape[0] != 3:
            raise InvalidInputError("amplitudes, frequencies and phases must all be (3, K)")

    @classmethod
    def random(cls, seed: int, *, n_terms: int = 3, max_amplitude: float = 0.4,
               max_frequency: float = 2.5, yaw: bool = True, duration: float = 5.0):
        """A reproducible random smooth trajectory (mild enough to keep the cable taut)."""
        rng = np.random.default_rng(seed)
        amp = rng.uniform(0.2, 1.0, (3, n_terms)) * max_amplitude / n_terms
        frq = rng.uniform(0.3, 1.0, (3, n_terms)) * max_frequency
        phs = rng.uniform(0, 2 * np.pi, (3, n_terms))
        yt = np.vstack([rng.uniform(0.1, 0.5, 2), rng.uniform(0.3, 1.5, 2),
                        rng.uniform(0, 2 * np.pi, 2)]) if yaw else np.zeros((3, 0))
        return cls(center=rng.uniform(-1, 1, 3), amplitudes=amp, frequencies=frq, phases=phs,
                   yaw_terms=yt, yaw0=float(rng.uniform(-1, 1)) if yaw else 0.0,
                   duration=duration)

    def flat_derivatives(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X = np.zeros((t.size, 3, 7))
        for ax in range(3):
            for a, w, ph in zip(self.amplitudes[ax], self.frequencies[ax], self.phases[ax]):
                X[:, ax, :] += _sin_derivs(a, w, ph, t, 7)
            X[:, ax, 0] += self.center[ax]
        P = np.zeros((t.size, 3))
        P[:, 0] = self.yaw0
        for b, nu, chi in self.yaw_terms.T:
            P += _sin_derivs(b, nu, chi, t, 3)
        return X, P


@dataclass(frozen=True)
class HoverReference:
    """The load held still at ``position`` (m) with constant yaw ``yaw`` (rad)."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    duration: float = 10.0

    def __post_init__(self):
        p = np.array(self.position, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise InvalidInputError("position must be finite")
        p.setflags(write=False)
        object.__setattr__(self, "position", p)

    def flat_derivatives(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X = np.zeros((t.size, 3, 7))
        X[:, :, 0] = self.position
        P = np.zeros((t.size, 3))
        P[:, 0] = self.yaw
        return X, P
