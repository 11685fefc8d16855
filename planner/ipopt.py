r"""Ipopt through CasADi: the one constructor every planner's NLP goes through.

Deterministic output needs a fixed thread count in the linear algebra under Ipopt: MUMPS
runs on the OpenBLAS that CasADi ships (``libcasadi-tp-openblas``), and a multi-threaded
BLAS sums in an order that depends on the number of threads, so the same mission planned on
a 2-core and a 16-core machine (or under ``OPENBLAS_NUM_THREADS=1``, as Dask workers run)
took a different iterate path and wrote different CSV bytes (measured on ``rest_to_rest``:
63 vs 64 Ipopt iterations, first difference at row 1). That OpenBLAS reads
``OPENBLAS_NUM_THREADS`` once, when CasADi loads the Ipopt plugin (the first ``nlpsol``
call), so :func:`ipopt_solver` sets it to 1 before that call unless the user has set it.
The NLPs here are small and sparse (at most a few thousand variables): one thread is also
the faster choice on 2 cores (measured, :mod:`planner.nlp`). The first call also sets the C
allocator's thresholds so that MUMPS' per-factorisation workspace is reused rather than
mapped afresh (:mod:`planner.allocator`).
"""

from __future__ import annotations

import os

import casadi as ca

from .allocator import tune_allocator

__all__ = ["BLAS_THREADS_ENV", "ipopt_solver"]

#: Environment variable read by CasADi's OpenBLAS when the Ipopt plugin loads.
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"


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
    os.environ.setdefault(BLAS_THREADS_ENV, "1")
    tune_allocator()
    return ca.nlpsol(name, "ipopt", problem, opts)
