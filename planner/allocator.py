r"""The C allocator's thresholds for the solver's large, short-lived buffers (glibc only).

Ipopt's MUMPS factorises the KKT system once or twice per iteration into workspace of tens
of MB that it allocates and frees each time, and the exact-Hessian callback
(:class:`planner.sample_hessian.SampleHessian`) makes a few MB of temporaries per call. With
glibc's default policy (dynamic thresholds starting at 128 kB) many of those blocks are
``mmap``-ed and returned to the kernel when freed, so every factorisation pays page faults on
freshly zeroed pages: on 16 zig-zag waypoints (``min_time``, no rotor rows, 327 variables,
4020 rows, exact Hessian) a quarter of Ipopt's wall time was kernel time (first stage: 1.88 s
system of 8.09 s wall). With :data:`MMAP_THRESHOLD` and :data:`TRIM_THRESHOLD` set by
``mallopt`` the blocks are reused from the heap: system time 0.07 s, stage wall 6.0-6.2 s
(measured with Ipopt's ``print_timing_statistics``; ``python -m benchmarks.allocator`` for the
same-machine A/B of whole plans). The arithmetic is unchanged: the same plans to the bit.

Cost: the process keeps up to :data:`TRIM_THRESHOLD` of freed memory instead of returning
it, and blocks up to :data:`MMAP_THRESHOLD` come from the heap. The setting is process-wide
and made once, by :func:`tune_allocator` when the first Ipopt solver is built
(:func:`planner.ipopt.ipopt_solver`). ``SLUNG_MALLOC=off`` (:data:`MALLOC_ENV`) leaves the
allocator alone; on other C libraries (macOS, musl, Windows) nothing is done.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

from dynamics.errors import InvalidInputError

__all__ = ["MALLOC_ENV", "MODES", "MMAP_THRESHOLD", "TRIM_THRESHOLD", "tune_allocator"]

#: Environment variable: ``on`` (default) or ``off``.
MALLOC_ENV = "SLUNG_MALLOC"
MODES = ("on", "off")
#: Blocks below this size (bytes) come from the heap, not ``mmap`` (glibc ``M_MMAP_THRESHOLD``).
#: Measured (system CPU of the whole plan): 32 MiB left half of it on 16 waypoints, 128 MiB
#: 6.7 s on 32 waypoints, 512 MiB 2.0 s there (glibc's default: 8.9 s): MUMPS' workspace
#: grows with the waypoints.
MMAP_THRESHOLD = 512 * 2**20
#: Free memory at the top of the heap kept for reuse, bytes (glibc ``M_TRIM_THRESHOLD``).
TRIM_THRESHOLD = 1024 * 2**20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3          # glibc <malloc.h>

_state: dict = {}


def _mode() -> str:
    m = os.environ.get(MALLOC_ENV, "on").strip().lower()
    if m not in MODES:
        raise InvalidInputError(f"{MALLOC_ENV} must be one of {', '.join(MODES)}, got {m!r}")
    return m


def tune_allocator() -> bool:
    """Set glibc's ``mmap`` and trim thresholds once per process (see the module docstring).

    Returns
    -------
    bool
        Whether the thresholds are set (False with ``SLUNG_MALLOC=off`` or without glibc).

    Raises
    ------
    dynamics.errors.InvalidInputError
        ``SLUNG_MALLOC`` is neither ``on`` nor ``off``.
    """
    if "done" in _state:
        return _state["done"]
    done = False
    if _mode() == "on" and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            getattr(libc, "gnu_get_libc_version")          # noqa: B009 - glibc only (not musl)
            libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
            done = bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
                        and libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
        except (OSError, AttributeError):
            done = False
    _state["done"] = done
    return done
