"""Hybrid simulator of the quadrotor with a cable-suspended load (paper Section II-C).

The state lives in the native 24-vector of its mode (taut :math:`X_n`, eqs. 5-10, or slack
:math:`X_z`, eqs. 12-14; layouts in :mod:`dynamics.state`). Integration is fixed-step classical
RK4 with the input held constant over each step (zero-order hold, evaluated at the step start, as
a digital controller), followed by a projection onto the manifold:

- taut: ``q <- q/|q|``, ``omega <- omega - (omega . q) q`` (keeps ``omega . q = 0``);
- both: ``R`` replaced by its orthogonal polar factor (Newton-Schulz iterations,
  :func:`dynamics.so3.project_to_so3_ca`), so ``| |q| - 1 |`` and ``||R^T R - I||`` stay at
  machine precision.

Mode switches (guards of the paper's hybrid model) are located *inside* the step by root finding
(Brent's method) on the sub-step length ``s`` of an RK4 step taken from the step start:

- taut -> slack when the tension ``T(x, u)`` (:func:`dynamics.models.taut_tension`, ``u`` held)
  crosses 0; identity map;
- slack -> taut when ``|x_L - x_Q|`` crosses ``l`` while separating; inelastic impulse along the
  cable (:func:`dynamics.models.retaut_reset`).

The rest of the step is integrated in the new mode with the same held input. At most
``MAX_EVENTS_PER_STEP`` switches are processed per step (chattering guard).

Controllers are callables ``u = controller(t, state)`` with ``state`` a :class:`HybridState`.
If the controller also provides ``casadi_law()`` and ``reference_values(t)``, a fast path fuses
controller, RK4 step and projection into one casadi Function evaluated in chunks with
``mapaccum`` (see :func:`simulate`).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import time as _time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from ..errors import InvalidInputError, SimulationError
from ..models import (
    N_PARAMS,
    params_vector,
    retaut_reset,
    slack_dynamics,
    slack_from_full,
    slack_guard,
    taut_dynamics,
    taut_from_full,
    taut_tension,
    taut_to_slack,
)
from ..params import VehicleParams
from ..so3 import orthogonality_error, project_to_so3, project_to_so3_ca
from ..state import (
    F_OMEGA,
    F_OMEGA_BODY,
    F_Q,
    F_R,
    F_VL,
    F_VQ,
    F_XL,
    F_XQ,
    MODES,
    N_FULL,
    N_INPUT,
    N_STATE,
    SLACK,
    TAUT,
)

__all__ = ["HybridState", "Event", "SimulationResult", "simulate", "STATUSES",
           "MAX_EVENTS_PER_STEP", "step_function", "jit_cache_dir"]

#: Possible values of :attr:`SimulationResult.status`.
STATUSES = ("completed", "diverged", "non_finite")
#: Chattering guard: mode switches processed within one integration step.
MAX_EVENTS_PER_STEP = 8
#: Steps per ``mapaccum`` chunk on the fast path.
CHUNK_STEPS = 200
#: After a chunk is interrupted (event, divergence...), the fast path takes this many single
#: fused steps before the next chunk, so clustered events cost O(1) chunks, not one per step.
SINGLE_AFTER_INTERRUPT = 20
#: Re-taut hysteresis: the slack -> taut guard needs ``|x_L - x_Q| - l > SLACK_TOL_REL * l``. It
#: keeps round-off (|q| = 1 to ~1e-16) from re-tightening a cable that has just gone slack with
#: zero radial velocity; it shifts no located event (the root is found for ``|x_L - x_Q| = l``).
SLACK_TOL_REL = 1e-12
#: Absolute tolerance (s) of the event root finder.
EVENT_XTOL = 1e-15
_PROGRESS_EVERY = 0.5   # s of simulated time between progress callbacks


# ============================================================================ data classes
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


# ============================================================================ step functions
def _project_expr(x, mode: str):
    """Projection after a step (casadi): unit ``q``, ``omega . q = 0``, ``R`` on SO(3)."""
    R = ca.reshape(x[12:21], 3, 3).T          # row-major -> matrix
    Rp = project_to_so3_ca(R)
    r = ca.reshape(Rp.T, 9, 1)
    if mode == TAUT:
        q = x[6:9] / ca.norm_2(x[6:9])
        w = x[9:12] - ca.dot(x[9:12], q) * q
        return ca.vertcat(x[0:6], q, w, r, x[21:24])
    return ca.vertcat(x[0:12], r, x[21:24])


def _rk4_expr(f: ca.Function, x, u, p, h):
    k1 = f(x, u, p)
    k2 = f(x + 0.5 * h * k1, u, p)
    k3 = f(x + 0.5 * h * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _guard_expr(x, u, p, mode: str):
    """Guard value ``gamma`` (> 0: switch) and separation rate.

    taut: ``gamma = -T(x, u)``, rate 0 (unused); slack: ``gamma = |x_L - x_Q| - l``,
    rate ``d/dt |x_L - x_Q|``.
    """
    if mode == TAUT:
        return -taut_tension()(x, u, p), 0.0 * x[0]
    gap, rate = slack_guard()(x, p)
    return gap, rate


def _step_expr(x, u, p, h, mode: str):
    f = taut_dynamics() if mode == TAUT else slack_dynamics()
    x1 = _project_expr(_rk4_expr(f, x, u, p, h), mode)
    g0, r0 = _guard_expr(x, u, p, mode)
    g1, r1 = _guard_expr(x1, u, p, mode)
    return x1, g0, r0, g1, r1


@functools.lru_cache(maxsize=None)
def step_function(mode: str) -> ca.Function:
    """One projected RK4 step with held input, and the guard values at both ends.

    Returns
    -------
    casadi.Function
        ``'rk4_step_<mode>'``: ``(x[24], u[4], p[10], h) -> (x_next[24], g0, r0, g1, r1)`` where
        ``g`` is the guard value (taut: ``-T``; slack: ``|x_L - x_Q| - l``) and ``r`` the
        separation rate ``d/dt |x_L - x_Q|`` (slack; 0 in taut) at the start (0) and end (1).
    """
    if mode not in MODES:
        raise InvalidInputError(f"unknown mode {mode!r}; allowed: {', '.join(MODES)}")
    x = ca.SX.sym("x", N_STATE)
    u = ca.SX.sym("u", N_INPUT)
    p = ca.SX.sym("p", N_PARAMS)
    h = ca.SX.sym("h")
    outs = _step_expr(x, u, p, h, mode)
    return ca.Function(f"rk4_step_{mode}", [x, u, p, h], list(outs),
                       ["x", "u", "p", "h"], ["x_next", "g0", "r0", "g1", "r1"])


def _full_expr(x, p, mode: str):
    """Full 30-state (casadi) from a native state (same formulas as dynamics.state)."""
    l = p[2]
    if mode == TAUT:
        xL, vL, q, w = x[0:3], x[3:6], x[6:9], x[9:12]
        return ca.vertcat(xL, vL, xL - l * q, vL - l * ca.cross(w, q), q, w, x[12:24])
    xL, vL, xQ, vQ = x[0:3], x[3:6], x[6:9], x[9:12]
    d = xL - xQ
    r = ca.norm_2(d)
    q = d / r
    return ca.vertcat(xL, vL, xQ, vQ, q, ca.cross(q, vL - vQ) / r, x[12:24])


def _full_from_native_batch(X: np.ndarray, mode: str, l: float) -> np.ndarray:
    """Vectorised full states (N, 30) from native states (N, 24)."""
    X = np.atleast_2d(X)
    out = np.empty((X.shape[0], N_FULL))
    out[:, F_XL] = X[:, 0:3]
    out[:, F_VL] = X[:, 3:6]
    out[:, 18:30] = X[:, 12:24]
    if mode == TAUT:
        q, w = X[:, 6:9], X[:, 9:12]
        out[:, F_XQ] = X[:, 0:3] - l * q
        out[:, F_VQ] = X[:, 3:6] - l * np.cross(w, q)
        out[:, F_Q] = q
        out[:, F_OMEGA] = w
    else:
        d = X[:, 0:3] - X[:, 6:9]
        r = np.linalg.norm(d, axis=1, keepdims=True)
        q = d / r
        out[:, F_XQ] = X[:, 6:9]
        out[:, F_VQ] = X[:, 9:12]
        out[:, F_Q] = q
        out[:, F_OMEGA] = np.cross(q, X[:, 3:6] - X[:, 9:12]) / r
    return out


# fused controller + step functions, keyed by the serialized law (a few entries only)
_FUSED_CACHE: OrderedDict = OrderedDict()
_FUSED_CACHE_SIZE = 8


def _fused_pair(law, n_ref, n_lawpar, chunk, mode, sym_type, tag=""):
    """(fused step, mapaccum chunk) of one mode: law + RK4 step + projection + guards."""
    x = sym_type.sym("x", N_STATE)
    t = sym_type.sym("t")
    h = sym_type.sym("h")
    ref = sym_type.sym("ref", n_ref)
    p = sym_type.sym("p", N_PARAMS)
    args = [t, _full_expr(x, p, mode), 1.0 if mode == TAUT else 0.0, ref]
    ins = [x, t, h, ref, p]
    names = ["x", "t", "h", "ref", "p"]
    if n_lawpar:
        lp = sym_type.sym("law_par", n_lawpar)
        args.append(lp)
        ins.append(lp)
        names.append("law_par")
    u = law(*args)
    if isinstance(u, (list, tuple)):
        u = u[0]
    u = ca.densify(ca.reshape(u, N_INPUT, 1))
    x1, g0, r0, g1, r1 = _step_expr(x, u, p, h, mode)
    step = ca.Function(f"fused_step_{mode}{tag}", ins, [x1, u, g0, r0, g1, r1],
                       names, ["x_next", "u", "g0", "r0", "g1", "r1"])
    return step, step.mapaccum(f"fused_chunk_{mode}{tag}", chunk)


def _fused_functions(law: ca.Function, n_ref: int, n_lawpar: int, chunk: int, jit: bool = False):
    """Per mode: (single fused step, mapaccum chunk) for a casadi control law.

    Returns ``(functions, note)``; ``note`` describes the JIT outcome (``''`` without JIT).
    """
    try:
        ser = law.serialize()
    except Exception:  # pragma: no cover - non-serializable law (e.g. external callback)
        ser = None
    key = None if ser is None else (ser, n_ref, n_lawpar, chunk, bool(jit))
    if key is not None and key in _FUSED_CACHE:
        _FUSED_CACHE.move_to_end(key)
        out, note = _FUSED_CACHE[key]
        return out, (f"in-process cache; {note}" if note else "")
    tag = "" if ser is None else "_" + hashlib.sha1(
        repr((ser, n_ref, n_lawpar, chunk)).encode()).hexdigest()[:12]
    try:
        out = {mode: _fused_pair(law, n_ref, n_lawpar, chunk, mode, ca.SX, tag) for mode in MODES}
    except Exception:
        # a law that cannot be evaluated with SX arguments (some MX-only operations): MX graph
        out = {mode: _fused_pair(law, n_ref, n_lawpar, chunk, mode, ca.MX, tag) for mode in MODES}
    note = ""
    if jit:
        out, note = _jit_compile(out)
    res = (out, note)
    if key is not None:
        _FUSED_CACHE[key] = res
        while len(_FUSED_CACHE) > _FUSED_CACHE_SIZE:
            _FUSED_CACHE.popitem(last=False)
    return res


def jit_cache_dir() -> str:
    """Directory of the compiled fast-path libraries.

    ``$SLUNG_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/slung/jit`` (default ``~/.cache``).
    """
    d = os.environ.get("SLUNG_CACHE_DIR")
    if not d:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        d = os.path.join(base, "slung", "jit")
    return d


def _jit_compile(funcs: dict):
    """Compile the fused functions to C with gcc (``-O0``: for casadi's straight-line code it runs
    as fast as ``-O1`` here and compiles ~7x faster), cached on disk by the hash of the source.

    Returns ``(functions, note)``; on any failure the virtual-machine functions are returned
    unchanged and ``note`` says why.
    """
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        return funcs, "jit unavailable: no C compiler (gcc/cc) on PATH; using the casadi VM"
    try:
        cg = ca.CodeGenerator("slung_fused.c", {"with_header": False})
        names = []
        for mode in MODES:
            for f in funcs[mode]:
                cg.add(f)
                names.append(f.name())
        src = cg.dump()
        digest = hashlib.sha256((src + cc).encode()).hexdigest()[:24]
        d = jit_cache_dir()
        os.makedirs(d, exist_ok=True)
        lib = os.path.join(d, f"slung_fused_{digest}.so")
        note = f"jit: cached {lib}"
        if not os.path.exists(lib):
            t0 = _time.perf_counter()
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                c_file = os.path.join(tmp, "fused.c")
                with open(c_file, "w") as fh:
                    fh.write(src)
                tmp_lib = os.path.join(tmp, "fused.so")
                proc = subprocess.run([cc, "-shared", "-fPIC", "-O0", c_file, "-o", tmp_lib,
                                       "-lm"], capture_output=True, text=True, timeout=600)
                if proc.returncode != 0:
                    return funcs, f"jit failed ({cc}: {proc.stderr.strip()[:200]}); using the VM"
                os.replace(tmp_lib, lib)            # atomic: concurrent runs never see half a file
            note = f"jit: compiled {lib} in {_time.perf_counter() - t0:.2f} s"
        out = {mode: tuple(ca.external(f.name(), lib) for f in funcs[mode]) for mode in MODES}
        return out, note
    except Exception as exc:  # any OS / compiler / loader problem: keep the VM functions
        return funcs, f"jit failed ({type(exc).__name__}: {exc}); using the casadi VM"


# ============================================================================ validation
def _check_positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidInputError(f"{name} must be a positive number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise InvalidInputError(f"{name} must be a finite number > 0, got {v!r}")
    return v


def _initial_native(params: VehicleParams, x0: Any, mode0: Any) -> np.ndarray:
    if not isinstance(mode0, str) or mode0 not in MODES:
        raise InvalidInputError(f"mode0 must be one of {', '.join(MODES)}; got {mode0!r}")
    try:
        x = np.array(x0, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"x0 must be a numeric vector of length {N_STATE} (native layout of mode0) "
            f"or {N_FULL} (full layout)") from None
    if x.ndim != 1 or x.size not in (N_STATE, N_FULL):
        raise InvalidInputError(
            f"x0 must have shape ({N_STATE},) (native layout of mode0) or ({N_FULL},) "
            f"(full layout), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InvalidInputError("x0 has non-finite entries")
    if x.size == N_FULL:
        x = taut_from_full(x) if mode0 == TAUT else slack_from_full(x)
    R = x[12:21].reshape(3, 3)
    err = orthogonality_error(R)
    if err > 1e-6 or np.linalg.det(R) <= 0:
        raise InvalidInputError(
            f"x0: R must be a rotation matrix (||R^T R - I|| <= 1e-6, det > 0), "
            f"got ||R^T R - I|| = {err:.3g}")
    x[12:21] = project_to_so3(R).reshape(9)
    l = params.cable_length
    if mode0 == TAUT:
        nq = float(np.linalg.norm(x[6:9]))
        if abs(nq - 1.0) > 1e-6:
            raise InvalidInputError(f"x0: q must be a unit vector (taut mode), got |q| = {nq:.9g}")
        q = x[6:9] / nq
        x[6:9] = q
        x[9:12] -= np.dot(x[9:12], q) * q     # only the part of omega normal to q moves q
    else:
        r = float(np.linalg.norm(x[0:3] - x[6:9]))
        if r > l * (1.0 + 1e-9):
            raise InvalidInputError(
                f"x0: |x_L - x_Q| = {r:.9g} m exceeds the cable length l = {l:g} m (slack mode)")
        if r < 1e-9 * l:
            raise InvalidInputError("x0: load and quadrotor coincide (slack mode)")
    return x


# ============================================================================ integrator core
class _Buffered:
    """Low-overhead evaluation of a dense casadi Function through ``Function.buffer()``.

    A plain call converts every numpy argument to a DM (~10 us each); the buffer API binds
    preallocated numpy arrays once, so an evaluation of the RK4 step costs ~5 us.
    """

    def __init__(self, f: ca.Function):
        self.f = f
        self.ins = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        dense = all(f.nnz_in(i) == f.numel_in(i) for i in range(f.n_in())) and \
            all(f.nnz_out(i) == f.numel_out(i) for i in range(f.n_out()))
        self._buf = None
        if dense:
            try:
                self._buf, self._eval = f.buffer()
                for i, a in enumerate(self.ins):
                    self._buf.set_arg(i, memoryview(a))
                for i, a in enumerate(self.outs):
                    self._buf.set_res(i, memoryview(a))
            except Exception:  # pragma: no cover - casadi build without the buffer API
                self._buf = None

    def __call__(self, *args):
        if self._buf is None:  # pragma: no cover - same column-major convention as the buffers
            dm = [ca.DM(np.reshape(np.ravel(v), self.f.size_in(i), order="F"))
                  for i, v in enumerate(args)]
            return [np.asarray(ca.densify(o), dtype=float).ravel(order="F")
                    for o in self.f(*dm)]
        for a, v in zip(self.ins, args, strict=True):
            a[:] = np.ravel(v)
        self._eval()
        return [o.copy() for o in self.outs]


class _Core:
    """Single-step hybrid advance shared by the generic and the fast path."""

    def __init__(self, params: VehicleParams):
        self.p = params_vector(params)
        self.l = params.cable_length
        self.params = params
        self.step = {m: _Buffered(step_function(m)) for m in MODES}
        self.tension = _Buffered(taut_tension())
        self.tol_g = SLACK_TOL_REL * self.l

    def full(self, x: np.ndarray, mode: str) -> np.ndarray:
        """Full 30-state; same formulas as dynamics.state.full_from_taut/full_from_slack
        (written out for speed: ``np.cross`` costs ~10 us per call)."""
        x = np.asarray(x, dtype=float)
        out = np.empty(N_FULL)
        out[0:6] = x[0:6]
        out[18:30] = x[12:24]
        if mode == TAUT:
            q0, q1, q2 = x[6], x[7], x[8]
            w0, w1, w2 = x[9], x[10], x[11]
            l = self.l
            out[6:9] = x[0:3] - l * x[6:9]
            out[9] = x[3] - l * (w1 * q2 - w2 * q1)
            out[10] = x[4] - l * (w2 * q0 - w0 * q2)
            out[11] = x[5] - l * (w0 * q1 - w1 * q0)
            out[12:18] = x[6:12]
        else:
            out[6:12] = x[6:12]
            d = x[0:3] - x[6:9]
            r = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            q = d / r
            v = x[3:6] - x[9:12]
            out[12:15] = q
            out[15] = (q[1] * v[2] - q[2] * v[1]) / r
            out[16] = (q[2] * v[0] - q[0] * v[2]) / r
            out[17] = (q[0] * v[1] - q[1] * v[0]) / r
        return out

    def T(self, x: np.ndarray, u: np.ndarray) -> float:
        return float(self.tension(x, u, self.p)[0][0])

    def run_step(self, x, u, h, mode):
        x1, g0, r0, g1, r1 = self.step[mode](x, u, self.p, h)
        return x1, float(g0[0]), float(r0[0]), float(g1[0]), float(r1[0])

    def _switch(self, x, mode, t, events):
        before = self.full(x, mode)
        if mode == TAUT:
            xn, mn = taut_to_slack(x, self.l), SLACK
        else:
            xn, mn = retaut_reset(x, self.p), TAUT
        after = self.full(xn, mn)
        events.append(Event(float(t), mn, _readonly(before), _readonly(after)))
        return xn, mn

    def start_active(self, g0: float, r0: float, mode: str) -> bool:
        if mode == TAUT:
            return g0 > 0.0
        return g0 > self.tol_g and r0 > 0.0

    def end_active(self, g1: float, mode: str) -> bool:
        return g1 > (0.0 if mode == TAUT else self.tol_g)

    def advance(self, x, mode, u, t, h, events):
        """Advance one held-input step of length ``h`` from ``(x, mode)`` at time ``t``.

        Returns ``(x_next, mode_next, x_rec, mode_rec, g_rec)`` where ``(x_rec, mode_rec)`` is the
        state actually integrated from ``t`` (after switches located exactly at ``t``) and
        ``g_rec`` its guard value (``-T`` when taut).
        """
        n_ev = 0
        s_done = 0.0
        rec = None
        res = self.run_step(x, u, h, mode)
        while True:
            x1, g0, r0, g1, r1 = res
            remaining = h - s_done
            if n_ev < MAX_EVENTS_PER_STEP and self.start_active(g0, r0, mode):
                x, mode = self._switch(x, mode, t + s_done, events)
                n_ev += 1
                res = self.run_step(x, u, remaining, mode)
                continue
            if rec is None:
                rec = (x, mode, g0)
            if n_ev < MAX_EVENTS_PER_STEP and np.all(np.isfinite(x1)) \
                    and self.end_active(g1, mode):
                s = self._locate(x, u, mode, remaining, g0)
                xe = self.run_step(x, u, s, mode)[0]
                s_done += s
                x, mode = self._switch(xe, mode, t + s_done, events)
                n_ev += 1
                res = self.run_step(x, u, h - s_done, mode)
                continue
            return x1, mode, rec[0], rec[1], rec[2]

    def _locate(self, x, u, mode, h, g0):
        """Sub-step length ``s`` in ``[0, h]`` where the guard crosses (Brent's method)."""
        step = self.step[mode]
        p = self.p

        def gfun(s):
            return float(step(x, u, p, s)[3][0])

        offset = 0.0
        if g0 >= 0.0:        # degenerate start on the guard (slack within the hysteresis band)
            offset = self.tol_g
        g_lo = g0 - offset
        if g_lo >= 0.0:
            return 0.0
        if gfun(h) - offset <= 0.0:      # crossing within the hysteresis band: at the step end
            return h
        return brentq(lambda s: gfun(s) - offset, 0.0, h, xtol=EVENT_XTOL,
                      rtol=4.0 * np.finfo(float).eps, maxiter=200)


# ============================================================================ simulate
def simulate(params: VehicleParams, x0, mode0: str, controller: Callable, t_final: float, *,
             dt: float = 1e-3, record_every: int = 1, progress: Callable | None = None,
             divergence_limit: float = 1e3, fast: bool | None = None,
             jit: bool = False) -> SimulationResult:
    """Simulate the hybrid quadrotor-load system in closed loop.

    Parameters
    ----------
    params : VehicleParams
        The vehicle.
    x0 : array_like (24,) or (30,)
        Initial state: the native layout of ``mode0`` (taut ``[x_L, v_L, q, omega, R, Omega]`` or
        slack ``[x_L, v_L, x_Q, v_Q, R, Omega]``) or the full 30-layout (the fields of ``mode0``'s
        layout are used). ``R`` must be a rotation to 1e-6 (it is re-projected), ``q`` a unit
        vector to 1e-6 (re-normalised; the component of ``omega`` along ``q`` is removed), and in
        the slack mode ``|x_L - x_Q| <= l``.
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

    Returns
    -------
    SimulationResult

    Raises
    ------
    InvalidInputError
        Bad arguments (the message names the argument and the allowed values).
    SimulationError
        The controller fails or returns something other than 4 numbers.
    """
    wall0 = _time.perf_counter()
    if not isinstance(params, VehicleParams):
        raise InvalidInputError(f"params must be a VehicleParams, got {type(params).__name__}")
    x = _initial_native(params, x0, mode0)
    mode = mode0
    if not callable(controller):
        raise InvalidInputError(
            f"controller must be callable as controller(t, state) -> u, got "
            f"{type(controller).__name__}")
    t_final = _check_positive("t_final", t_final)
    dt = _check_positive("dt", dt)
    if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)) \
            or record_every < 1:
        raise InvalidInputError(f"record_every must be an integer >= 1, got {record_every!r}")
    record_every = int(record_every)
    divergence_limit = _check_positive("divergence_limit", divergence_limit)
    if progress is not None and not callable(progress):
        raise InvalidInputError("progress must be None or a callable progress(t_sim, t_final)")
    if fast not in (None, True, False):
        raise InvalidInputError(f"fast must be None, True or False, got {fast!r}")
    if jit not in (True, False):
        raise InvalidInputError(f"jit must be True or False, got {jit!r}")
    has_fast = callable(getattr(controller, "casadi_law", None)) and \
        callable(getattr(controller, "reference_values", None))
    if fast is True and not has_fast:
        raise InvalidInputError(
            "fast=True needs a controller with casadi_law() and reference_values(t) methods")
    use_fast = has_fast if fast is None else bool(fast)

    n_steps = max(1, int(math.ceil(t_final / dt - 1e-9)))
    times = np.minimum(np.arange(n_steps + 1) * dt, t_final)
    times[-1] = t_final
    hs = np.diff(times)

    rec = _Recorder(record_every)
    sim = _Run(params, controller, times, hs, divergence_limit, progress, rec, jit)
    if use_fast:
        sim.run_fast(x, mode)
    else:
        sim.run_generic(x, mode)
    stats = dict(sim.stats)
    stats.update(steps=sim.steps_done, events=len(sim.events),
                 wall_time=_time.perf_counter() - wall0)
    t_arr, full_arr, u_arr, T_arr, m_arr = rec.arrays()
    return SimulationResult(t=_readonly(t_arr), full=_readonly(full_arr), inputs=_readonly(u_arr),
                            tension=_readonly(T_arr), mode=m_arr, events=tuple(sim.events),
                            status=sim.status, message=sim.message, stats=stats)


class _Recorder:
    def __init__(self, every: int):
        self.every = every
        self.t: list = []
        self.full: list = []
        self.u: list = []
        self.T: list = []
        self.mode: list = []

    def add(self, t, full, u, T, mode):
        self.t.append(np.atleast_1d(np.asarray(t, float)))
        self.full.append(np.atleast_2d(full))
        self.u.append(np.atleast_2d(u))
        self.T.append(np.atleast_1d(np.asarray(T, float)))
        self.mode.append(np.full(np.atleast_1d(t).size, mode, dtype="<U5")
                         if isinstance(mode, str) else np.asarray(mode, dtype="<U5"))

    def arrays(self):
        if not self.t:
            return (np.zeros(0), np.zeros((0, N_FULL)), np.zeros((0, N_INPUT)), np.zeros(0),
                    np.zeros(0, dtype="<U5"))
        mode = np.concatenate(self.mode)
        mode.setflags(write=False)
        return (np.concatenate(self.t), np.concatenate(self.full), np.concatenate(self.u),
                np.concatenate(self.T), mode)


class _Run:
    """One simulation: loops, recording, status."""

    def __init__(self, params, controller, times, hs, limit, progress, rec, jit=False):
        self.jit = jit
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
        self._record_forced(len(self.hs), x, mode, u_final)   # the last state, always
        self.message = (f"completed: {self.steps_done} steps to t = {self.times[-1]:.6g} s, "
                        f"{len(self.events)} mode switch(es)")
        if self.progress is not None:
            self.progress(float(self.times[-1]), float(self.times[-1]))

    # ------------------------------------------------------------------ generic
    def run_generic(self, x, mode):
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
        build0 = _time.perf_counter()
        ctrl = self.controller
        law = ctrl.casadi_law()
        if not isinstance(law, ca.Function):
            raise SimulationError(
                f"controller.casadi_law() must return a casadi.Function, got {type(law).__name__}")
        if law.n_in() not in (4, 5) or law.n_out() < 1:
            raise SimulationError(
                f"casadi_law must take (t, x_full[30], taut, ref[, law_par]) and return u[4]; "
                f"got {law.n_in()} inputs, {law.n_out()} outputs")
        n_ref = int(law.size1_in(3))
        lawpar = []
        if law.n_in() == 5:
            getter = getattr(ctrl, "law_parameters", None)
            if not callable(getter):
                raise SimulationError("casadi_law has 5 inputs but the controller has no "
                                      "law_parameters() method to fill the fifth")
            lawpar = [np.asarray(getter(), dtype=float).reshape(-1)]
        if law.size_in(1) != (N_FULL, 1) or law.size_out(0) not in ((N_INPUT, 1), (1, N_INPUT)):
            raise SimulationError(
                f"casadi_law must map x_full[{N_FULL}] to u[{N_INPUT}]; got input "
                f"{law.size_in(1)}, output {law.size_out(0)}")
        try:
            ref_all = np.asarray(ctrl.reference_values(np.asarray(self.times, float)), float)
        except Exception as exc:
            raise SimulationError(
                f"controller.reference_values failed: {type(exc).__name__}: {exc}") from exc
        n = len(self.hs)
        if ref_all.ndim == 1 and n_ref <= 1:
            ref_all = ref_all.reshape(n_ref, -1)
        if ref_all.shape != (n_ref, n + 1):
            raise SimulationError(
                f"reference_values(t) must return shape (n_ref={n_ref}, len(t)={n + 1}), "
                f"got {ref_all.shape}")
        fused, note = _fused_functions(law, n_ref, len(lawpar[0]) if lawpar else 0, CHUNK_STEPS,
                                       self.jit)
        self.stats.update(path="fast", chunks=0, chunks_interrupted=0,
                          build_time=_time.perf_counter() - build0)
        if self.jit:
            self.stats["jit"] = note
        p = self.core.p
        l = self.core.l
        every = self.rec.every
        chunk_fn = {m_: _Buffered(fused[m_][1]) for m_ in MODES}
        single_fn = {m_: _Buffered(fused[m_][0]) for m_ in MODES}
        p_tiled = np.tile(p, CHUNK_STEPS)
        lp_tiled = [np.tile(lawpar[0], CHUNK_STEPS)] if lawpar else []
        k = 0
        while k < n:
            m = min(CHUNK_STEPS, n - k)
            tt = self.times[k:k + m]
            hh = self.hs[k:k + m]
            rr = ref_all[:, k:k + m]
            if m < CHUNK_STEPS:            # pad the last chunk (padded steps are discarded)
                pad = CHUNK_STEPS - m
                tt = np.concatenate([tt, np.full(pad, tt[-1])])
                hh = np.concatenate([hh, np.full(pad, hh[-1])])
                rr = np.concatenate([rr, np.repeat(rr[:, -1:], pad, axis=1)], axis=1)
            # buffers hold casadi's column-major data: column j of a matrix = step j
            out = chunk_fn[mode](x, tt, hh, rr.ravel(order="F"), p_tiled, *lp_tiled)
            self.stats["chunks"] += 1
            X = out[0].reshape(CHUNK_STEPS, N_STATE)[:m]
            U = out[1].reshape(CHUNK_STEPS, N_INPUT)[:m]
            g0 = out[2][:m]
            r0 = out[3][:m]
            g1 = out[4][:m]
            if mode == TAUT:
                bad = (g0 > 0.0) | (g1 > 0.0)
            else:
                tol = self.core.tol_g
                bad = ((g0 > tol) & (r0 > 0.0)) | (g1 > tol)
            bad |= ~np.all(np.isfinite(X), axis=1) | ~np.all(np.isfinite(U), axis=1)
            bad |= np.max(np.abs(np.where(np.isfinite(X), X, 0.0)), axis=1) > self.limit
            idx = np.flatnonzero(bad)
            j = int(idx[0]) if idx.size else m          # steps k .. k+j-1 are clean
            if j > 0:
                starts = np.vstack([x[None, :], X[:j - 1]])       # states at t_k .. t_{k+j-1}
                ks = np.arange(k, k + j)
                sel = (ks % every) == 0
                if np.any(sel):
                    Ts = -g0[:j][sel] if mode == TAUT else np.zeros(int(sel.sum()))
                    self.rec.add(self.times[ks[sel]],
                                 _full_from_native_batch(starts[sel], mode, l),
                                 U[:j][sel], Ts, mode)
                x = X[j - 1].copy()
                self.steps_done += j
                k += j
            if j < m:
                self.stats["chunks_interrupted"] += 1
                u = U[j].copy()
                x, mode, stop = self._single(k, x, mode, u)
                if stop:
                    return
                k += 1
                for _ in range(SINGLE_AFTER_INTERRUPT):
                    if k >= n:
                        break
                    u = single_fn[mode](x, self.times[k], self.hs[k], ref_all[:, k], p,
                                        *lawpar)[1]
                    x, mode, stop = self._single(k, x, mode, u)
                    if stop:
                        return
                    k += 1
            self._tick(self.times[k])
        u_final = np.asarray(law(self.times[n], self.core.full(x, mode),
                                 1.0 if mode == TAUT else 0.0, ref_all[:, n], *lawpar)).ravel()
        self._complete(x, mode, u_final)
