r"""Rotor allocation: a controller's (f, M) realised by four rotors with limited thrust.

:class:`RotorAllocated` wraps any controller with ``casadi_law()`` (the paper's geometric
controllers, Section IV): its command :math:`u = (f, M)` goes through the inverse mixer of
the rotor model (:mod:`dynamics.rotors`, spec "Rotor model"), each rotor is kept inside
``[lo, hi]`` with the priority collective thrust > roll/pitch (tilt) > yaw
(:func:`dynamics.rotors.allocate`), and the realised :math:`A f_i` is what the vehicle gets.
The wrapped law is again ONE casadi Function, so the simulator's fused fast path applies.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from dynamics.cache import BoundedCache
from dynamics.errors import InvalidInputError
from dynamics.rotors import RotorModel, allocate

__all__ = ["RotorAllocated", "ALLOCATED_LAWS"]

#: Allocated laws by (inner law, rotors, range); the inner law is kept in the entry so that
#: its id cannot be reused while the entry lives.
ALLOCATED_LAWS = BoundedCache(maxsize=16)


class RotorAllocated:
    """``controller`` with its commands realised by the rotors (saturation with priorities).

    Parameters
    ----------
    controller
        Any controller with ``casadi_law()``, ``reference_values(t)`` and ``monitor``.
    rotors : RotorModel
    lo, hi : float
        Rotor thrust range (N), ``0 <= lo < hi``.
    """

    def __init__(self, controller, rotors: RotorModel, lo: float, hi: float):
        if not isinstance(rotors, RotorModel):
            raise InvalidInputError(f"rotors must be a RotorModel, got {type(rotors).__name__}")
        lo, hi = float(lo), float(hi)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo < hi):
            raise InvalidInputError(f"rotor thrust range must satisfy 0 <= lo < hi, got "
                                    f"{lo!r}, {hi!r}")
        self.controller, self.rotors, self.lo, self.hi = controller, rotors, lo, hi
        self._law = None

    def casadi_law(self) -> ca.Function:
        """``law(t, x_full, taut, ref) -> u_realised[4]``: the controller's law, allocated."""
        if self._law is None:
            inner = self.controller.casadi_law()
            key = (id(inner), self.rotors, self.lo, self.hi)
            law, _inner = ALLOCATED_LAWS.get(key, lambda: (self._build(inner), inner))
            self._law = law
        return self._law

    def _build(self, inner: ca.Function) -> ca.Function:
        ins = [ca.SX.sym(inner.name_in(i), inner.sparsity_in(i)) for i in range(inner.n_in())]
        u_real, _ = allocate(inner(*ins), self.rotors.mixer, self.lo, self.hi)
        return ca.Function(inner.name() + "_rotors", ins, [u_real],
                           [inner.name_in(i) for i in range(inner.n_in())], ["u"],
                           {"cse": True})

    def reference_values(self, t):
        return self.controller.reference_values(t)

    def __call__(self, t: float, state) -> np.ndarray:
        full = np.asarray(getattr(state, "full", state), dtype=float)
        taut = 1.0 if getattr(state, "mode", "taut") == "taut" else 0.0
        ref = self.reference_values([t])[:, 0]
        return np.array(self.casadi_law()(t, full, taut, ref)).ravel()

    def monitor(self, t, full, taut) -> dict:
        return self.controller.monitor(t, full, taut)

    def rotor_thrusts(self, inputs) -> np.ndarray:
        """Rotor thrusts (N, 4) of realised inputs ``(N, 4)`` = (f, M)."""
        u = np.atleast_2d(np.asarray(inputs, dtype=float))
        return self.rotors.thrusts(u[:, 0], u[:, 1:4])

    def saturated(self, inputs, tol: float = 1e-9) -> np.ndarray:
        """(N,) bool: some rotor at its limit (within ``tol`` N) for realised inputs."""
        fi = self.rotor_thrusts(inputs)
        return np.any((fi <= self.lo + tol) | (fi >= self.hi - tol), axis=1)
