"""``slung bench`` / ``python -m benchmarks``: run the benchmarks, write Markdown and JSON.

Light at import time (``slung --help`` imports every command module): the benchmark code and
casadi are imported inside :func:`run`.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

#: Threads of the linear algebra: single-threaded MUMPS/BLAS is faster on the 2-core target
#: machine (measured), and it keeps the timings of both methods comparable.
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="smaller run: scaling up to 8 waypoints, 1 s simulation, 1 repeat")
    p.add_argument("--repeats", type=int, default=None, metavar="N",
                   help="runs per case and method, median reported (default 3, quick 1)")
    p.add_argument("--out", default="benchmark_results", metavar="DIR",
                   help="directory for benchmark.md and benchmark.json (default %(default)s)")
    p.add_argument("--cases", default=None, metavar="LIST",
                   help="comma-separated standard cases (default all: rest_to_rest, "
                        "waypoints_3d, fixed_time, obstacle; 'none' for no case)")
    p.add_argument("--sizes", default=None, metavar="LIST",
                   help="comma-separated waypoint counts of the scaling series "
                        "(default 2,4,8,16,32; quick 2,4,8; 'none' to skip)")
    p.add_argument("--colloc-time-limit", type=float, default=60.0, metavar="S",
                   help="Ipopt CPU-time limit of each collocation call (default %(default)s s)")
    p.add_argument("--sim-seconds", type=float, default=None, metavar="S",
                   help="simulated time of the closed-loop benchmark (default 5, quick 1)")
    p.add_argument("--flatness-samples", type=int, default=None, metavar="N",
                   help="batch size of the vectorised flatness-map benchmark")
    p.add_argument("--flat-free-durations", action="store_true",
                   help="plan min_time with free segment durations "
                        "(PlanOptions.free_durations = 1)")


def _list(text, conv, what):
    from dynamics.errors import InvalidInputError

    if text is None:
        return None
    if text.strip().lower() == "none":
        return ()
    try:
        return tuple(conv(t.strip()) for t in text.split(",") if t.strip())
    except ValueError:
        raise InvalidInputError(f"--{what} must be a comma-separated list, got {text!r}") from None


def options_from_args(args):
    """:class:`benchmarks.run.BenchOptions` from parsed arguments (validated)."""
    from benchmarks.run import BenchOptions

    kw: dict[str, Any] = {"quick": bool(args.quick),
                          "colloc_time_limit": args.colloc_time_limit}
    kw["repeats"] = args.repeats if args.repeats is not None else (1 if args.quick else 3)
    cases = _list(args.cases, str, "cases")
    if cases is not None:
        kw["cases"] = cases
    sizes = _list(args.sizes, int, "sizes")
    if sizes is not None:
        kw["sizes"] = sizes
    if args.sim_seconds is not None:
        kw["sim_seconds"] = args.sim_seconds
    if args.flatness_samples is not None:
        kw["flatness_samples"] = args.flatness_samples
    if getattr(args, "flat_free_durations", False):
        kw["flat_free_durations"] = True
    return BenchOptions(**kw)


def add_parser(subparsers: Any) -> None:
    """Register ``slung bench``."""
    p = subparsers.add_parser(
        "bench", help="benchmark the flat planner against full-state collocation",
        description="Run both planners on the benchmark cases in one process and write "
                    "benchmark.md and benchmark.json (ratios collocation/flat, scaling slope, "
                    "simulation speed, flatness-map throughput). Progress on stderr.")
    _add_arguments(p)


def run(args) -> int:
    """Run the benchmarks for parsed ``args``; returns the exit code (0)."""
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")
    from benchmarks.run import run_benchmarks, stderr_progress, write_outputs

    opts = options_from_args(args)
    results = run_benchmarks(opts, progress=stderr_progress)
    md, js = write_outputs(results, args.out)
    stderr_progress(f"[bench] wrote {md} and {js}")
    with open(md, encoding="utf-8") as fh:
        print(fh.read())
    return 0
