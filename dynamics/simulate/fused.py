"""Fast path of the simulator: controller + RK4 step + projection fused into casadi Functions.

For a controller with ``casadi_law()`` and ``reference_values(t)``, the law
``u = law(t, x_full[30], taut, ref[, law_par])`` is composed with the projected RK4 step of
:mod:`dynamics.simulate.steps` (taut dynamics, paper eqs. 5-10; slack, eqs. 12-14) and the
guards, once per mode, and mapped over a chunk of steps with ``mapaccum``. The Functions are
kept in a bounded in-process cache (:class:`FusedLawCache`, default instance
:data:`FUSED_CACHE`) keyed by the serialized law, and optionally compiled to C
(:func:`jit_cache_dir` holds the shared libraries).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time as _time
from collections import OrderedDict

import casadi as ca
import numpy as np

from ..errors import InvalidInputError, SimulationError
from ..models import N_PARAMS
from ..state import MODES, N_FULL, N_INPUT, N_STATE, TAUT
from .steps import _Buffered, _full_expr, _step_expr

__all__ = ["FusedLawCache", "FUSED_CACHE", "jit_cache_dir"]


# ============================================================================ fused Functions
def _fused_pair(law, n_ref, n_lawpar, chunk, mode, sym_type, tag=""):
    """(fused step, mapaccum chunk) of one mode: law + RK4 step + projection + guards.

    The fused step is ``(x[24], t, h, ref[n_ref], p[10][, law_par]) -> (x_next, u, g0, r0, g1,
    r1)``; the chunk maps it over ``chunk`` steps, accumulating ``x``.
    """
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


def _build_fused(law, ser, n_ref, n_lawpar, chunk, jit):
    """Per mode: (single fused step, mapaccum chunk), JIT-compiled if asked; ``(out, note)``."""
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
    return out, note


class FusedLawCache:
    """Bounded LRU cache of the fused controller + RK4 step Functions of a casadi law.

    Entries are keyed by the serialized law and ``(n_ref, n_lawpar, chunk, jit)``; a law that
    cannot be serialized is rebuilt at every call (never cached). When more than ``maxsize``
    entries would be held, the least recently used one is dropped.

    Parameters
    ----------
    maxsize : int, optional
        Largest number of entries kept (>= 0; 0 disables caching). Default 8.
    """

    def __init__(self, maxsize: int = 8):
        if isinstance(maxsize, bool) or not isinstance(maxsize, (int, np.integer)) or maxsize < 0:
            raise InvalidInputError(f"maxsize must be an integer >= 0, got {maxsize!r}")
        self.maxsize = int(maxsize)
        self._entries: OrderedDict = OrderedDict()
        # id(law) -> (law, serialised law): serialising a large law costs ~25 ms, paid once per
        # Function object (the object is kept, so its id cannot be reused); bounded like
        # the entries
        self._serial: OrderedDict = OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, law: ca.Function, n_ref: int, n_lawpar: int, chunk: int, jit: bool = False):
        """Fused Functions of ``law``, built on a miss.

        Parameters
        ----------
        law : casadi.Function
            ``u = law(t, x_full[30], taut, ref[n_ref][, law_par[n_lawpar]])``.
        n_ref, n_lawpar : int
            Sizes of the reference and law-parameter inputs (``n_lawpar = 0``: no fifth input).
        chunk : int
            Steps per ``mapaccum`` chunk.
        jit : bool, optional
            Compile the Functions to C (see :func:`_jit_compile`).

        Returns
        -------
        (dict, str)
            ``{mode: (fused_step, fused_chunk)}`` and a note on the JIT outcome (``''``
            without JIT; prefixed ``'in-process cache; '`` on a hit).
        """
        hit = self._serial.get(id(law))
        if hit is not None and hit[0] is law:
            ser = hit[1]
        else:
            try:
                ser = law.serialize()
            except Exception:  # pragma: no cover - non-serializable law (external callback)
                ser = None
            if self.maxsize > 0:
                self._serial[id(law)] = (law, ser)
                while len(self._serial) > self.maxsize:
                    self._serial.popitem(last=False)
        key = None if ser is None else (ser, n_ref, n_lawpar, chunk, bool(jit))
        if key is not None and key in self._entries:
            self._entries.move_to_end(key)
            out, note = self._entries[key]
            return out, (f"in-process cache; {note}" if note else "")
        res = _build_fused(law, ser, n_ref, n_lawpar, chunk, jit)
        if key is not None and self.maxsize > 0:
            self._entries[key] = res
            while len(self._entries) > self.maxsize:
                self._entries.popitem(last=False)
        return res

    def clear(self) -> None:
        """Drop every entry."""
        self._entries.clear()
        self._serial.clear()


#: The default cache used by :func:`dynamics.simulate.simulate` (a few laws only).
FUSED_CACHE = FusedLawCache(maxsize=8)


# ============================================================================ JIT
def jit_cache_dir() -> str:
    """Directory of the compiled fast-path libraries.

    ``$SLUNG_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/slung/jit`` (default ``~/.cache``).
    """
    d = os.environ.get("SLUNG_CACHE_DIR")
    if not d:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        d = os.path.join(base, "slung", "jit")
    return d


def _opt_flag() -> str:
    """gcc optimisation flag of the JIT (``$SLUNG_JIT_OPT``, default ``-O1``).

    Measured on the aggressive example (hybrid law, computed derivatives, rotor allocation):
    ``-O1`` compiles in ~3 s and runs ~155x real time at 1 kHz, ``-O0`` compiles in ~0.5 s and
    runs ~95x. The library is cached on disk (one compile per law and machine), so the
    default is ``-O1``; ``SLUNG_JIT_OPT=-O0`` suits a one-off flight of a new vehicle.
    """
    flag = os.environ.get("SLUNG_JIT_OPT", "-O1")
    return flag if flag in ("-O0", "-O1", "-O2", "-Os") else "-O0"


def _jit_compile(funcs: dict):
    """Compile the fused functions to C with gcc (:func:`_opt_flag`), cached on disk by the
    hash of the source and the flag.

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
        digest = hashlib.sha256((src + cc + _opt_flag()).encode()).hexdigest()[:24]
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
                proc = subprocess.run([cc, "-shared", "-fPIC", _opt_flag(), c_file, "-o", tmp_lib,
                                       "-lm"], capture_output=True, text=True, timeout=600)
                if proc.returncode != 0:
                    return funcs, f"jit failed ({cc}: {proc.stderr.strip()[:200]}); using the VM"
                os.replace(tmp_lib, lib)            # atomic: concurrent runs never see half a file
            note = f"jit: compiled {lib} in {_time.perf_counter() - t0:.2f} s"
        out = {mode: tuple(ca.external(f.name(), lib) for f in funcs[mode]) for mode in MODES}
        return out, note
    except Exception as exc:  # any OS / compiler / loader problem: keep the VM functions
        return funcs, f"jit failed ({type(exc).__name__}: {exc}); using the casadi VM"


# ============================================================================ a prepared law
def _checked_law(controller) -> ca.Function:
    """``controller.casadi_law()``, checked to take 4 or 5 inputs and return u."""
    law = controller.casadi_law()
    if not isinstance(law, ca.Function):
        raise SimulationError(
            f"controller.casadi_law() must return a casadi.Function, got {type(law).__name__}")
    if law.n_in() not in (4, 5) or law.n_out() < 1:
        raise SimulationError(
            f"casadi_law must take (t, x_full[30], taut, ref[, law_par]) and return u[4]; "
            f"got {law.n_in()} inputs, {law.n_out()} outputs")
    return law


def _law_parameters(controller, law: ca.Function) -> list:
    """``[controller.law_parameters()]`` as a flat float array for a 5-input law, else ``[]``."""
    if law.n_in() != 5:
        return []
    getter = getattr(controller, "law_parameters", None)
    if not callable(getter):
        raise SimulationError("casadi_law has 5 inputs but the controller has no "
                              "law_parameters() method to fill the fifth")
    return [np.asarray(getter(), dtype=float).reshape(-1)]


def _reference_table(controller, times: np.ndarray, n_ref: int) -> np.ndarray:
    """``controller.reference_values(times)`` checked to be ``(n_ref, len(times))``."""
    try:
        ref_all = np.asarray(controller.reference_values(np.asarray(times, float)), float)
    except Exception as exc:
        raise SimulationError(
            f"controller.reference_values failed: {type(exc).__name__}: {exc}") from exc
    n = len(times) - 1
    if ref_all.ndim == 1 and n_ref <= 1:
        ref_all = ref_all.reshape(n_ref, -1)
    if ref_all.shape != (n_ref, n + 1):
        raise SimulationError(
            f"reference_values(t) must return shape (n_ref={n_ref}, len(t)={n + 1}), "
            f"got {ref_all.shape}")
    return ref_all


class _FastLaw:
    """A controller's casadi law ready for the fast path over the step start ``times``.

    Validates ``casadi_law()`` (and ``law_parameters()`` for a 5-input law), evaluates
    ``reference_values`` at all ``times`` at once and fetches the fused Functions from ``cache``.

    Attributes
    ----------
    note : str
        JIT outcome (``''`` without JIT).
    """

    def __init__(self, controller, times: np.ndarray, p: np.ndarray, chunk: int, jit: bool,
                 cache: FusedLawCache):
        law = _checked_law(controller)
        n_ref = int(law.size1_in(3))
        self.lawpar = _law_parameters(controller, law)
        if law.size_in(1) != (N_FULL, 1) or law.size_out(0) not in ((N_INPUT, 1), (1, N_INPUT)):
            raise SimulationError(
                f"casadi_law must map x_full[{N_FULL}] to u[{N_INPUT}]; got input "
                f"{law.size_in(1)}, output {law.size_out(0)}")
        self.ref_all = _reference_table(controller, times, n_ref)
        fused, self.note = cache.get(law, n_ref, len(self.lawpar[0]) if self.lawpar else 0,
                                     chunk, jit)
        self.law = law
        self.chunk = chunk
        self.p = p
        self.chunk_fn = {m_: _Buffered(fused[m_][1]) for m_ in MODES}
        self.single_fn = {m_: _Buffered(fused[m_][0]) for m_ in MODES}
        self.p_tiled = np.tile(p, chunk)
        self.lp_tiled = [np.tile(self.lawpar[0], chunk)] if self.lawpar else []

    def run_chunk(self, x, mode, times, hs, k, m):
        """Fused steps ``k .. k+m-1`` from ``x`` (the chunk is padded past ``m``; padded steps
        are discarded).

        Returns
        -------
        X (m, 24), U (m, 4), g0 (m,), r0 (m,), g1 (m,)
            End states, held inputs, and the guard values / separation rates at the step
            starts (``g0``, ``r0``) and the guard values at the step ends (``g1``).
        """
        c = self.chunk
        tt = times[k:k + m]
        hh = hs[k:k + m]
        rr = self.ref_all[:, k:k + m]
        if m < c:            # pad the last chunk (padded steps are discarded)
            pad = c - m
            tt = np.concatenate([tt, np.full(pad, tt[-1])])
            hh = np.concatenate([hh, np.full(pad, hh[-1])])
            rr = np.concatenate([rr, np.repeat(rr[:, -1:], pad, axis=1)], axis=1)
        # buffers hold casadi's column-major data: column j of a matrix = step j
        out = self.chunk_fn[mode](x, tt, hh, rr.ravel(order="F"), self.p_tiled, *self.lp_tiled)
        X = out[0].reshape(c, N_STATE)[:m]
        U = out[1].reshape(c, N_INPUT)[:m]
        return X, U, out[2][:m], out[3][:m], out[4][:m]

    def single_input(self, x, mode, t, h, k):
        """Input of step ``k`` (time ``t``, length ``h``) from the fused single step."""
        return self.single_fn[mode](x, t, h, self.ref_all[:, k], self.p, *self.lawpar)[1]

    def final_input(self, t, full, mode, k):
        """The law's output at the final state (recorded, not applied)."""
        return np.asarray(self.law(t, full, 1.0 if mode == TAUT else 0.0, self.ref_all[:, k],
                                   *self.lawpar)).ravel()
