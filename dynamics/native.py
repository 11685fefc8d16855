r"""Native (compiled C) versions of the per-sample CasADi Functions, cached on disk.

The planner evaluates a few SX Functions at every collocation sample on every Ipopt
iteration: the limit rows, their Jacobian and the per-sample Lagrangian Hessian
(:mod:`planner.nlp`). CasADi's virtual machine interprets them; the C code CasADi generates
for the same Functions, compiled, runs them 5-15 times faster (measured on the rotor-limit
rows with the joint yaw, 1000 samples, CPU: Hessian 261 ms in the VM, 17 ms compiled;
``python -m benchmarks.native``).

How. :func:`native` generates the C source of a Function (``casadi.CodeGenerator``),
compiles it once with the system's C compiler into a shared library in a per-user cache
(:func:`cache_dir`), keyed by a hash of the Function (its serialization), the compiler and
the flags, and loads it
with ``casadi.external``. Later calls, in this or any later process, load the cached library.

Same numbers. The flags (:data:`CFLAGS`) exclude every optimisation that changes floating-point
results (no ``-ffast-math``, ``-ffp-contract=off`` so that no multiply-add is fused): the
compiled code performs the same IEEE-754 operations in the same order as the VM, so both give
bit-identical outputs (checked by ``tests/test_native.py``) and a plan does not depend on
whether a compiler was found. ``-fno-tree-pre -fno-tree-fre -fno-tree-dominator-opts`` cut
gcc's time on the 56 000-instruction Hessian from 17-20 s (plain ``-O1``) to 3-5 s for the
same speed (measured, gcc 12).

Policy: the environment variable :data:`NATIVE_ENV` (``SLUNG_NATIVE``) is one of
:data:`MODES`: ``auto`` (default: compile when a C compiler is found, otherwise warn once and
use the VM), ``off`` (always the VM), ``require`` (raise :class:`NativeUnavailableError` when
the Function cannot be compiled). The compiler is ``$CC``, else ``cc``, ``gcc`` or ``clang``
on the ``PATH``.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from .errors import InvalidInputError, SlungError

__all__ = ["CACHE_ENV", "CFLAGS", "MODES", "NATIVE_ENV", "NativeFunction",
           "NativeUnavailableError", "cache_dir", "compile_native", "native", "native_mode"]

#: Environment variable choosing the policy (one of :data:`MODES`).
NATIVE_ENV = "SLUNG_NATIVE"
#: Environment variable overriding the cache folder (:func:`cache_dir`).
CACHE_ENV = "SLUNG_CACHE_DIR"
MODES = ("auto", "off", "require")
#: Compiler flags: value-safe optimisation only (see the module docstring).
CFLAGS = ("-O1", "-fno-tree-pre", "-fno-tree-fre", "-fno-tree-dominator-opts",
          "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared")
#: Longest accepted compile (s); a compiler that hangs must not hang the planner.
COMPILE_TIMEOUT_S = 600.0

_LOG = logging.getLogger("slung.native")
_LOCK = threading.Lock()
_LOADED: dict = {}           # (source hash) -> NativeFunction, this process
_WARNED: set = set()


class NativeUnavailableError(SlungError, RuntimeError):
    """A Function could not be compiled (no compiler, compile error, unwritable cache) and
    ``SLUNG_NATIVE=require``."""


@dataclass(frozen=True)
class NativeFunction:
    """A compiled Function and where it came from.

    Attributes: ``function`` (the ``casadi.external`` Function, same inputs and outputs as the
    source Function), ``path`` (the shared library), ``compile_s`` (seconds spent compiling in
    this call, 0 when the library was cached).
    """

    function: ca.Function
    path: Path
    compile_s: float


def native_mode(mode: str | None = None) -> str:
    """The policy: ``mode`` if given, else ``$SLUNG_NATIVE``, else ``"auto"``."""
    m = mode if mode is not None else os.environ.get(NATIVE_ENV, "auto")
    m = str(m).strip().lower()
    if m not in MODES:
        raise InvalidInputError(f"{NATIVE_ENV} must be one of {', '.join(MODES)}, got {m!r}")
    return m


def cache_dir() -> Path:
    """Folder of the compiled libraries: ``$SLUNG_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/slung``, else ``~/.cache/slung``; one sub-folder per CasADi version
    (generated code and ``casadi.external`` must match)."""
    root = os.environ.get(CACHE_ENV)
    if not root:
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = os.path.join(xdg, "slung") if xdg else os.path.join(
            os.path.expanduser("~"), ".cache", "slung")
    return Path(root) / f"native-casadi-{ca.__version__}"


def _compiler() -> list[str] | None:
    cc = os.environ.get("CC")
    if cc:
        return cc.split()
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    return None


_CC_IDS: dict = {}


def _compiler_id(cc: list[str]) -> str:
    key = tuple(cc)
    if key not in _CC_IDS:
        try:
            out = subprocess.run([*cc, "--version"], capture_output=True, text=True,
                                 timeout=30).stdout
        except (OSError, subprocess.SubprocessError):
            out = ""
        _CC_IDS[key] = " ".join(cc) + "|" + (out.splitlines()[0] if out else "")
    return _CC_IDS[key]


def _source(fn: ca.Function) -> str:
    cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
    cg.add(fn)
    return cg.dump()


def _start(src: str, lib: Path, cc: list[str]):
    """Start compiling ``src`` into ``lib`` (temporary files, renamed when done)."""
    lib.parent.mkdir(parents=True, exist_ok=True)
    fd, c_path = tempfile.mkstemp(suffix=".c", dir=lib.parent)
    with os.fdopen(fd, "w") as fh:
        fh.write(src)
    tmp_lib = c_path[:-2] + ".so.tmp"
    proc = subprocess.Popen([*cc, *CFLAGS, c_path, "-o", tmp_lib, "-lm"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return proc, c_path, tmp_lib


def _finish(job, lib: Path, deadline: float) -> None:
    proc, c_path, tmp_lib = job
    try:
        try:
            _, err = proc.communicate(timeout=max(deadline - time.monotonic(), 1.0))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise NativeUnavailableError(
                f"compile timed out after {COMPILE_TIMEOUT_S:.0f} s") from None
        if proc.returncode != 0:
            msg = (err.strip().splitlines() or ["no output"])[-1]
            raise NativeUnavailableError(f"compiler exited with {proc.returncode}: {msg}")
        os.replace(tmp_lib, lib)
    finally:
        for f in (c_path, tmp_lib):
            if os.path.exists(f):
                os.remove(f)


def compile_native(fns: list[ca.Function]) -> list[NativeFunction]:
    """Compile every Function of ``fns`` (or load it from the cache), the missing ones
    concurrently, and return their :class:`NativeFunction` in order.

    Raises :class:`NativeUnavailableError` when there is no C compiler, a compile fails or
    the cache is not writable.
    """
    cc = _compiler()
    if cc is None:
        raise NativeUnavailableError("no C compiler found (set CC, or install cc/gcc/clang)")
    with _LOCK:
        todo = []
        for fn in fns:
            # the key: the Function's serialization (deterministic, 5x cheaper than its C
            # source), the compiler, the flags and the platform
            key = hashlib.sha256(fn.serialize().encode())
            key.update("|".join([_compiler_id(cc), " ".join(CFLAGS), sys.platform]).encode())
            h = key.hexdigest()[:20]
            todo.append((fn, h, cache_dir() / f"{fn.name()}-{h}.so"))
        t0 = time.perf_counter()
        jobs = {}
        try:
            for fn, h, lib in todo:
                if h not in _LOADED and h not in jobs and not lib.exists():
                    _LOG.info("compiling %s (%d instructions) once into %s", fn.name(),
                              fn.n_instructions(), lib.parent)
                    jobs[h] = (_start(_source(fn), lib, cc), lib)
        except OSError as e:
            for (proc, *_), _lib in jobs.values():
                proc.kill()
            raise NativeUnavailableError(f"cannot compile into {cache_dir()}: {e}") from None
        deadline = time.monotonic() + COMPILE_TIMEOUT_S
        errors = []
        for job, lib in jobs.values():
            try:
                _finish(job, lib, deadline)
            except (NativeUnavailableError, OSError) as e:
                errors.append(str(e))
        if errors:
            raise NativeUnavailableError(errors[0])
        spent = time.perf_counter() - t0
        out = []
        for fn, h, lib in todo:
            if h not in _LOADED:
                try:
                    ext = ca.external(fn.name(), str(lib))
                except RuntimeError as e:
                    raise NativeUnavailableError(
                        f"cannot load {lib}: {str(e).splitlines()[0]}") from None
                _LOADED[h] = NativeFunction(ext, lib, spent if h in jobs else 0.0)
            out.append(_LOADED[h])
        return out


def native(fns: list[ca.Function], mode: str | None = None) -> list[ca.Function]:
    """``fns`` compiled (:func:`compile_native`) under the policy ``mode`` (:func:`native_mode`).

    With ``auto``, if they cannot be compiled the Functions are returned as they are (the VM),
    with one warning per reason; with ``off`` always; with ``require`` the error is raised.
    The results have the inputs, outputs and numbers of ``fns``; they cannot be called on SX
    or differentiated, so build symbolic expressions from the source Functions.
    """
    fns = list(fns)
    m = native_mode(mode)
    if m == "off":
        return fns
    try:
        return [nf.function for nf in compile_native(fns)]
    except NativeUnavailableError as e:
        if m == "require":
            raise
        reason = str(e)
        if reason not in _WARNED:
            _WARNED.add(reason)
            warnings.warn(f"slung: evaluating CasADi functions in the VM (slower): {reason}",
                          RuntimeWarning, stacklevel=2)
        return fns
