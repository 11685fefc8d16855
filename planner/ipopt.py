r"""Ipopt through CasADi: the one constructor every planner's NLP goes through.

Deterministic output needs a fixed thread count in the linear algebra under Ipopt: MUMPS
runs on the OpenBLAS that CasADi ships (``libcasadi-tp-openblas``), and a multi-threaded
BLAS sums in an order that depends on the number of threads, so the same mission planned on
a 2-core and a 16-core machine (or under ``OPENBLAS_NUM_THREADS=1``, as Dask workers run)
took a different iterate path and wrote different CSV bytes (measured on ``rest_to_rest``:
63 vs 64 Ipopt iterations, first difference at row 1). That OpenBLAS reads
``OPENBLAS_NUM_THREADS`` once, when CasADi loads the Ipopt plugin (the first ``nlpsol``
call), so :func:`ipopt_solver` sets it to 1 before that call unless the user has set it.
NumPy's own OpenBLAS (the guesses' least squares, the exact Hessian's assembly) started with
one thread per core when NumPy was imported: :func:`pin_blas_threads` sets it to the same
count (``threadpoolctl``) before a plan computes anything. Measured without it: the zig-zag
of 32 waypoints planned 24.4584 s in 272 s CPU with NumPy on 2 threads and 18.2045 s in
78 s with ``OPENBLAS_NUM_THREADS=1`` (the first stage took another path), while the 4 and 8
waypoint zig-zags gave the same bits.
The NLPs here are small and sparse (at most a few thousand variables): one thread is also
the faster choice on 2 cores (measured, :mod:`planner.nlp`). The first call also sets the C
allocator's thresholds so that MUMPS' per-factorisation workspace is reused rather than
mapped afresh (:mod:`planner.allocator`).
"""

from __future__ import annotations

import os

import casadi as ca

from .allocator import tune_allocator

__all__ = ["BLAS_THREADS_ENV", "ipopt_solver", "pin_blas_threads"]

#: Environment variable read by CasADi's OpenBLAS when the Ipopt plugin loads.
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"


_PINNED: list = []             # the threadpoolctl limits in force (kept: they persist anyway)


def pin_blas_threads() -> None:
    """Run NumPy's BLAS on as many threads as CasADi's (``OPENBLAS_NUM_THREADS``, default 1),
    once per process: the same plan on any core count (module docstring)."""
    if _PINNED:
        return
    from threadpoolctl import threadpool_limits

    os.environ.setdefault(BLAS_THREADS_ENV, "1")
    try:
        n = max(1, int(os.environ[BLAS_THREADS_ENV]))
    except ValueError:
        n = 1
    _PINNED.append(threadpool_limits(limits=n, user_api="blas"))


def ipopt_solver(name: str, problem: dict, opts: dict) -> ca.Function:
    """``casadi.nlpsol(name, "ipopt", problem, opts)`` with a deterministic BLAS thread count
    (and the allocator thresholds of :func:`planner.allocator.tune_allocator`).

    Parameters
    ----------
    name : str
        Name of the solver Function.
    problem : dict
        The NLP (``x``, ``f``, ``g`` and optionally ``p``), CasADi expressions.
    opts : dict
        CasADi/Ipopt options (``{"ipopt": {...}, ...}``).

    Returns
    -------
    casadi.Function
        The solver.
    """
    pin_blas_threads()
    tune_allocator()
    return ca.nlpsol(name, "ipopt", problem, opts)
