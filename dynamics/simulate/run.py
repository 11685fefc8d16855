"""The simulation loops (generic and fused fast path) and the public :func:`simulate`.

Integration is fixed-step classical RK4 with the input held over each step (zero-order hold,
evaluated at the step start, as a digital controller), followed by the projection onto the
manifold (:mod:`dynamics.simulate.steps`); mode switches are located inside the step
(:mod:`dynamics.simulate.core`). See :mod:`dynamics.simulate` for the whole picture.
"""

from __future__ import annotations

import math
import time as _time
from typing import Callable

import numpy as np

from ..errors import InvalidInputError, SimulationError
from ..params import VehicleParams
from ..state import N_FULL, N_INPUT, SLACK, TAUT
from .core import _Core
from .fused import FUSED_CACHE, _FastLaw
from .result import HybridState, SimulationResult, _readonly
from .steps import _full_from_native_batch
from .validation import _check_options, _initial_native

__all__ = ["simulate", "CHUNK_STEPS", "SINGLE_AFTER_INTERRUPT"]

#: Steps per ``mapaccum`` chunk on the fast path.
CHUNK_STEPS = 200
#: After a chunk is interrupted (event, divergence...), the fast path takes this many single
#: fused steps before the next chunk, so clustered events cost O(1) chunks, not one per step.
SINGLE_AFTER_INTERRUPT = 20
_PROGRESS_EVERY = 0.5   # s of simulated time between progress callbacks


# ============================================================================ simulate
def simulate(params: VehicleParams, x0, mode0: str, controller: Callable, t_final: float, *,
             dt: float = 1e-3, record_every: int = 1, progress: Callable | None = None,
             divergence_limit: float = 1e3, fast: bool | None = None,
             jit: bool = False, allow_negative_thrust: bool = False) -> SimulationResult:
    """Simulate the hybrid quadrotor-load system in closed loop (paper Section II-C).

    Parameters
    ----------
    params : VehicleParams
        The vehicle.
    x0 : array_like (24,) or (30,)
        Initial state: the native layout of ``mode0`` (taut ``[x_L, v_L, q, omega, R, Omega]``,
        eqs. 5-10, or slack ``[x_L, v_L, x_Q, v_Q, R, Omega]``, eqs. 12-14) or the full 30-layout
        (the fields of ``mode0``'s layout are used). ``R`` must be a rotation to 1e-6 (it is
        re-projected), ``q`` a unit vector to 1e-6 (re-normalised; the component of ``omega``
        along ``q`` is removed), and in the slack mode ``|x_L - x_Q| <= l``.
    mode0 : {'taut', 'slack'}
        Initial mode.
    controller : callable
        ``u = controller(t, state)`` with ``state`` a :class:`HybridState`; returns
        ``(f [N], M_x, M_y, M_z [N m])``. Evaluated at the start of each step, held over it.
        If it also has ``casadi_law()`` -> casadi Function ``u = law(t, x_full[30], taut, ref)``
        (``taut`` = 1.0 taut / 0.0 slack; optionally a fifth input filled with
        ``controller.law_parameters()``) and ``reference_values(t (N,)) -> (n_ref, N)``, the fast
        path is used: the references are evaluated at all step start times at once, and
        controller + RK4 step + projection are fused into one casadi Function evaluated
        ``CHUNK_STEPS`` steps at a time with ``mapaccum``; a chunk where a guard, a non-finite
        value or the divergence limit is hit is replayed from the last good step with the
        single-step (event-locating) path. Both paths give the same result to round-off.
    t_final : float
        Final time, s (> 0). The simulation starts at t = 0.
    dt : float, optional
        Step, s (> 0, default 1 ms). The last step is shortened to end at ``t_final``.
    record_every : int, optional
        Record one sample every this many steps (>= 1); the last state is always recorded.
    progress : callable, optional
        ``progress(t_sim, t_final)`` called about every 0.5 s of simulated time and at the end.
    divergence_limit : float, optional
        Stop with status ``'diverged'`` when ``max |x_i|`` of the native state exceeds it.
    fast : bool or None, optional
        ``None`` (default): fast path when the controller supports it; ``False``: always the
        generic path; ``True``: require the fast path.
    jit : bool, optional
        Fast path only: compile the fused functions to C with gcc (``-O0``), cached on disk in
        :func:`jit_cache_dir` by the hash of the generated source; the compile time (about 1 s
        per 10^4 casadi instructions, first run only) is included in ``stats['build_time']``
        and ``stats['jit']`` says what happened. Worth it for large laws (the geometric
        controllers: ~7x faster steps); if no compiler is found or compilation fails the casadi
        virtual machine is used and ``stats['jit']`` gives the reason. Results are identical to
        round-off.
    allow_negative_thrust : bool, optional
        ``False`` (default): a thrust command ``f < 0`` (a rotor cannot push) raises
        :class:`SimulationError`, whether the input is applied at a step start or is the final
        (recorded) one. ``True``: negative thrust is simulated as commanded.

    Returns
    -------
    SimulationResult

    Raises
    ------
    InvalidInputError
        Bad arguments (the message names the argument and the allowed values).
    SimulationError
        The controller fails, returns something other than 4 numbers, or commands a negative
        thrust without ``allow_negative_thrust=True`` (the message gives the time and ``f``).
    """
    wall0 = _time.perf_counter()
    if not isinstance(params, VehicleParams):
        raise InvalidInputError(f"params must be a VehicleParams, got {type(params).__name__}")
    x = _initial_native(params, x0, mode0)
    opt = _check_options(controller, t_final, dt, record_every, divergence_limit, progress, fast,
                         jit, allow_negative_thrust)
    n_steps = max(1, int(math.ceil(opt.t_final / opt.dt - 1e-9)))
    times = np.minimum(np.arange(n_steps + 1) * opt.dt, opt.t_final)
    times[-1] = opt.t_final
    hs = np.diff(times)

    rec = _Recorder(opt.record_every)
    sim = _Run(params, controller, times, hs, opt.divergence_limit, progress, rec, opt.jit,
               opt.allow_negative_thrust)
    if opt.use_fast:
        sim.run_fast(x, mode0)
    else:
        sim.run_generic(x, mode0)
    stats = dict(sim.stats)
    stats.update(steps=sim.steps_done, events=len(sim.events),
                 wall_time=_time.perf_counter() - wall0)
    t_arr, full_arr, u_arr, T_arr, m_arr = rec.arrays()
    return SimulationResult(t=_readonly(t_arr), full=_readonly(full_arr), inputs=_readonly(u_arr),
                            tension=_readonly(T_arr), mode=m_arr, events=tuple(sim.events),
                            status=sim.status, message=sim.message, stats=stats)


# ============================================================================ recording
class _Recorder:
    """Samples collected during a run (every ``every`` steps, plus forced ones)."""

    def __init__(self, every: int):
        self.every = every
        self.t: list = []
        self.full: list = []
        self.u: list = []
        self.T: list = []
        self.mode: list = []

    def add(self, t, full, u, T, mode):
        """Append one sample or a batch (``mode`` a string or an array of them)."""
        self.t.append(np.atleast_1d(np.asarray(t, float)))
        self.full.append(np.atleast_2d(full))
        self.u.append(np.atleast_2d(u))
        self.T.append(np.atleast_1d(np.asarray(T, float)))
        self.mode.append(np.full(np.atleast_1d(t).size, mode, dtype="<U5")
                         if isinstance(mode, str) else np.asarray(mode, dtype="<U5"))

    def arrays(self):
        """``(t, full, inputs, tension, mode)`` as concatenated arrays."""
        if not self.t:
            return (np.zeros(0), np.zeros((0, N_FULL)), np.zeros((0, N_INPUT)), np.zeros(0),
                    np.zeros(0, dtype="<U5"))
        mode = np.concatenate(self.mode)
        mode.setflags(write=False)
        return (np.concatenate(self.t), np.concatenate(self.full), np.concatenate(self.u),
                np.concatenate(self.T), mode)


# ============================================================================ the loops
class _Run:
    """One simulation: loops, recording, status."""

    def __init__(self, params, controller, times, hs, limit, progress, rec, jit=False,
                 allow_negative_thrust=False):
        self.jit = jit
        self.allow_negative_thrust = allow_negative_thrust
        self.core = _Core(params)
        self.params = params
        self.controller = controller
        self.times = times
        self.hs = hs
        self.limit = limit
        self.progress = progress
        self.rec = rec
        self.events: list = []
        self.status = "completed"
        self.message = ""
        self.steps_done = 0
        self.stats: dict = {}
        self._next_progress = _PROGRESS_EVERY

    # ------------------------------------------------------------------ helpers
    def _tick(self, t):
        if self.progress is not None and t >= self._next_progress - 1e-12:
            self.progress(float(t), float(self.times[-1]))
            while self._next_progress <= t + 1e-12:
                self._next_progress += _PROGRESS_EVERY

    def _control(self, k, x, mode, full=None):
        t = float(self.times[k])
        if full is None:
            full = self.core.full(x, mode)
        state = HybridState(mode, _readonly(full), _readonly(x))
        try:
            u = self.controller(t, state)
        except (SimulationError, InvalidInputError):
            raise
        except Exception as exc:
            raise SimulationError(
                f"controller failed at t = {t:.6g} s: {type(exc).__name__}: {exc}") from exc
        try:
            u = np.asarray(u, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise SimulationError(
                f"controller must return 4 numbers (f, M_x, M_y, M_z), got {u!r}") from None
        if u.shape != (N_INPUT,):
            raise SimulationError(
                f"controller must return 4 numbers (f, M_x, M_y, M_z), got shape {u.shape}")
        return u

    def _check_thrust(self, k, f):
        """Raise :class:`SimulationError` for a thrust command ``f < 0`` at step ``k``."""
        if f < 0.0 and not self.allow_negative_thrust:
            raise SimulationError(
                f"negative thrust command f = {float(f):.6g} N at t = {self.times[k]:.6g} s "
                f"(pass allow_negative_thrust=True to simulate() to allow it)")

    def _record_step(self, k, x, mode, u, g_rec, full=None):
        if k % self.rec.every == 0:
            T = -g_rec if mode == TAUT else 0.0
            self.rec.add(self.times[k], self.core.full(x, mode) if full is None else full,
                         u, T, mode)

    def _final_input(self, x, mode):
        return self._control(len(self.hs), x, mode)

    def _single(self, k, x, mode, u, full=None):
        """Single-step advance with checks; returns (x, mode, stop).

        ``full`` is the full state of ``x`` when already computed (saves a conversion)."""
        if not np.all(np.isfinite(u)):
            self._record_forced(k, x, mode, u)
            self.status = "non_finite"
            self.message = f"controller returned a non-finite input at t = {self.times[k]:.6g} s"
            return x, mode, True
        self._check_thrust(k, u[0])
        x1, m1, xr, mr, gr = self.core.advance(x, mode, u, float(self.times[k]),
                                               float(self.hs[k]), self.events)
        self._record_step(k, xr, mr, u, gr, full if xr is x else None)
        if not np.all(np.isfinite(x1)):
            if k % self.rec.every != 0:
                self._record_forced(k, xr, mr, u)
            self.status = "non_finite"
            self.message = (f"state became non-finite in the step starting at "
                            f"t = {self.times[k]:.6g} s")
            return xr, mr, True
        self.steps_done += 1
        if float(np.max(np.abs(x1))) > self.limit:
            self._record_forced(k + 1, x1, m1, np.full(N_INPUT, np.nan))
            self.status = "diverged"
            self.message = (f"state exceeded divergence_limit = {self.limit:g} at "
                            f"t = {self.times[k + 1]:.6g} s")
            return x1, m1, True
        return x1, m1, False

    def _record_forced(self, k, x, mode, u):
        T = self.core.T(x, u) if (mode == TAUT and np.all(np.isfinite(u))) else \
            (0.0 if mode == SLACK else np.nan)
        self.rec.add(self.times[k], self.core.full(x, mode), u, T, mode)

    def _complete(self, x, mode, u_final):
        self._check_thrust(len(self.hs), u_final[0])
        self._record_forced(len(self.hs), x, mode, u_final)   # the last state, always
        self.message = (f"completed: {self.steps_done} steps to t = {self.times[-1]:.6g} s, "
                        f"{len(self.events)} mode switch(es)")
        if self.progress is not None:
            self.progress(float(self.times[-1]), float(self.times[-1]))

    # ------------------------------------------------------------------ generic
    def run_generic(self, x, mode):
        """Step by step: the controller is called in Python at every step start."""
        self.stats["path"] = "generic"
        for k in range(len(self.hs)):
            full = self.core.full(x, mode)
            u = self._control(k, x, mode, full)
            x, mode, stop = self._single(k, x, mode, u, full)
            if stop:
                return
            self._tick(self.times[k + 1])
        self._complete(x, mode, self._final_input(x, mode))

    # ------------------------------------------------------------------ fast
    def run_fast(self, x, mode):
        """Chunks of ``CHUNK_STEPS`` fused steps; a chunk is accepted up to its first step that
        needs the single-step path (guard, non-finite value, divergence), which is replayed
        with :meth:`_single` (then ``SINGLE_AFTER_INTERRUPT`` more fused single steps)."""
        build0 = _time.perf_counter()
        fl = _FastLaw(self.controller, self.times, self.core.p, CHUNK_STEPS, self.jit,
                      FUSED_CACHE)
        self.stats.update(path="fast", chunks=0, chunks_interrupted=0,
                          build_time=_time.perf_counter() - build0)
        if self.jit:
            self.stats["jit"] = fl.note
        n = len(self.hs)
        k = 0
        while k < n:
            m = min(CHUNK_STEPS, n - k)
            X, U, g0, r0, g1 = fl.run_chunk(x, mode, self.times, self.hs, k, m)
            self.stats["chunks"] += 1
            j = self._first_unclean_step(X, U, g0, r0, g1, mode)   # steps k .. k+j-1 are clean
            if j > 0:
                x = self._accept_steps(k, j, x, mode, X, U, g0)
                k += j
            if j < m:
                self.stats["chunks_interrupted"] += 1
                k, x, mode, stop = self._replay_single(fl, k, x, mode, U[j].copy())
                if stop:
                    return
            self._tick(self.times[k])
        self._complete(x, mode, fl.final_input(self.times[n], self.core.full(x, mode), mode, n))

    def _first_unclean_step(self, X, U, g0, r0, g1, mode) -> int:
        """Index of the first chunk step with an active guard (start or end), a non-finite
        state or input, or a state beyond the divergence limit; ``len(X)`` if none."""
        if mode == TAUT:
            bad = (g0 > 0.0) | (g1 > 0.0)
        else:
            tol = self.core.tol_g
            bad = ((g0 > tol) & (r0 > 0.0)) | (g1 > tol)
        bad |= ~np.all(np.isfinite(X), axis=1) | ~np.all(np.isfinite(U), axis=1)
        bad |= np.max(np.abs(np.where(np.isfinite(X), X, 0.0)), axis=1) > self.limit
        idx = np.flatnonzero(bad)
        return int(idx[0]) if idx.size else X.shape[0]

    def _accept_steps(self, k, j, x, mode, X, U, g0):
        """Take the clean chunk steps ``k .. k+j-1`` (thrust check, recording); returns the
        state at ``t_{k+j}``."""
        if not self.allow_negative_thrust:
            neg = np.flatnonzero(U[:j, 0] < 0.0)
            if neg.size:
                self._check_thrust(k + int(neg[0]), U[neg[0], 0])
        starts = np.vstack([x[None, :], X[:j - 1]])       # states at t_k .. t_{k+j-1}
        ks = np.arange(k, k + j)
        sel = (ks % self.rec.every) == 0
        if np.any(sel):
            Ts = -g0[:j][sel] if mode == TAUT else np.zeros(int(sel.sum()))
            self.rec.add(self.times[ks[sel]],
                         _full_from_native_batch(starts[sel], mode, self.core.l),
                         U[:j][sel], Ts, mode)
        self.steps_done += j
        return X[j - 1].copy()

    def _replay_single(self, fl, k, x, mode, u):
        """Step ``k`` with input ``u`` on the single-step path, then up to
        ``SINGLE_AFTER_INTERRUPT`` fused single steps; returns ``(k, x, mode, stop)``."""
        n = len(self.hs)
        x, mode, stop = self._single(k, x, mode, u)
        if stop:
            return k, x, mode, True
        k += 1
        for _ in range(SINGLE_AFTER_INTERRUPT):
            if k >= n:
                break
            u = fl.single_input(x, mode, self.times[k], self.hs[k], k)
            x, mode, stop = self._single(k, x, mode, u)
            if stop:
                return k, x, mode, True
            k += 1
        return k, x, mode, False
