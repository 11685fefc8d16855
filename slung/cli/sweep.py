"""``slung sweep PLAN.csv --samples N``: Monte-Carlo flight certificate of a plan, on Dask.

Flies ``N`` closed-loop verifications of the plan, each with perturbations sampled from its
own seed (:mod:`slung.sweep.sampling`), on a local Dask cluster (one single-threaded worker
process per core) or an existing scheduler (``--scheduler tcp://HOST:PORT``), and prints
the success rate with its 95% Clopper-Pearson interval, the max-error quantiles, the
throughput and the worst flights with the ``slung verify`` command that reproduces each.
Exit 0 when every flight passed, 5 otherwise, 2 for a bad command line, 3 for bad input,
130 on Ctrl-C (pending tasks cancelled, local cluster closed, no output files).
The module top level stays light (no dask/casadi/matplotlib import).
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

from .common import EXIT_OK, EXIT_VERIFY_FAILED, error, info
from .verify import add_tolerance_arguments, tolerance_options

__all__ = ["add_parser", "run"]


def _number(text: str, *, lo: float = 0.0, hi: float | None = None, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not math.isfinite(v) or v < lo or (hi is not None and v >= hi):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def _fraction(text: str) -> float:
    return _number(text, hi=1.0, what="a fraction in [0, 1)")


def _distance(text: str) -> float:
    return _number(text, what="a distance >= 0 m")


def _angle(text: str) -> float:
    return _number(text, hi=180.0, what="an angle in [0, 180) deg")


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return v


def scheduler_address(text: str) -> str:
    """argparse type of ``--scheduler``."""
    from slung.sweep.cluster import check_scheduler_address

    try:
        return check_scheduler_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).replace("--scheduler must be ", "expected ")
                                         ) from None


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """``--scheduler`` and ``--workers`` (shared with ``slung plan --out-dir``)."""
    p.add_argument("--scheduler", type=scheduler_address, default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask scheduler (default: a local cluster with one "
                        "single-threaded worker process per core)")
    p.add_argument("--workers", type=_count, default=None, metavar="N",
                   help="local cluster: N worker processes (default: one per core); with "
                        "--scheduler: wait for N workers (default 1)")


def add_parser(subparsers: Any) -> None:
    """Register ``slung sweep``."""
    p = subparsers.add_parser(
        "sweep", help="Monte-Carlo flight certificate: many perturbed closed-loop flights",
        description="Fly PLAN.csv N times in closed loop (as 'slung verify'), each flight with "
                    "its own seeded perturbations, on Dask; report the success rate with a "
                    "95%% Clopper-Pearson interval, max-error quantiles, throughput and the "
                    "worst flights with the 'slung verify' command reproducing each. "
                    "Exit 0 if every flight passed, 5 otherwise.")
    p.add_argument("csv", metavar="PLAN.csv", help="trajectory CSV (its sidecar PLAN.json next "
                                                   "to it)")
    p.add_argument("--samples", type=_count, default=100, metavar="N",
                   help="number of flights (default %(default)s)")
    g = p.add_argument_group("perturbations (sampled per flight)")
    g.add_argument("--load-mass-error", type=_fraction, default=0.0, metavar="E",
                   help="load mass (1 + u) m_L, u uniform in [-E, E]")
    g.add_argument("--cable-length-error", type=_fraction, default=0.0, metavar="E",
                   help="cable length (1 + u) l, u uniform in [-E, E]")
    g.add_argument("--inertia-error", type=_fraction, default=0.0, metavar="E",
                   help="quadrotor inertia (1 + u) J_Q, u uniform in [-E, E]")
    g.add_argument("--position-offset", type=_distance, default=0.0, metavar="M",
                   help="initial load offset: distance uniform in [0, M] m, random direction")
    g.add_argument("--attitude-offset-deg", type=_angle, default=0.0, metavar="DEG",
                   help="initial attitude offset: angle uniform in [0, DEG], random axis")
    g.add_argument("--seed", type=_seed, default=0,
                   help="base seed; flight i uses SeedSequence(seed).spawn(N)[i] (default 0)")
    t = p.add_argument_group("tolerances and controller (as slung verify)")
    add_tolerance_arguments(t)
    t.add_argument("--engine", choices=("builtin", "mujoco"), default="builtin",
                   help="simulator of every flight: builtin (default) or mujoco (as slung "
                        "verify --engine; four rotor actuators when the plan has a rotor model)")
    t.add_argument("--no-jit", action="store_true",
                   help="simulate with the casadi virtual machine instead of compiled C "
                        "(slower; the default compiles once per machine, cached on disk)")
    c = p.add_argument_group("cluster")
    add_cluster_arguments(c)
    c.add_argument("--batch-size", type=_count, default=None, metavar="K",
                   help="flights per task (default: up to 25, at least 4 tasks per core)")
    o = p.add_argument_group("output")
    o.add_argument("--worst", type=_seed, default=5, metavar="K",
                   help="list the K worst flights (default %(default)s)")
    o.add_argument("--json", metavar="OUT.json", help="write the summary and every flight")
    o.add_argument("--plot", metavar="OUT.png",
                   help="histogram of the max errors and error against each perturbation")
    o.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")


def _check_output(path: str | None, option: str) -> None:
    from dynamics.errors import InvalidInputError

    if path is None:
        return
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d) or not os.access(d, os.W_OK):
        raise InvalidInputError(f"{option}: directory {d} does not exist or is not writable")
    if os.path.isdir(path):
        raise InvalidInputError(f"{option}: {path} is a directory")


def run(args: argparse.Namespace) -> int:
    """Execute ``slung sweep``; returns the exit code (0 all passed, 5 otherwise)."""
    from slung.sweep import Perturbations, report_text, run_sweep, write_json, write_plot

    _check_output(args.json, "--json")
    _check_output(args.plot, "--plot")
    bounds = Perturbations(load_mass_error=args.load_mass_error,
                           cable_length_error=args.cable_length_error,
                           inertia_error=args.inertia_error,
                           position_offset=args.position_offset,
                           attitude_offset_deg=args.attitude_offset_deg)
    options = dict(tolerance_options(args), jit=not args.no_jit, engine=args.engine)
    if args.engine == "mujoco":
        from slung.verify.mujoco_engine import load_mujoco
        load_mujoco()           # fail fast (exit 3, one line) before starting a cluster
    progress = None if args.quiet else (lambda line: info(f"sweep: {line}"))
    result = run_sweep(args.csv, args.samples, bounds, seed=args.seed, options=options,
                       scheduler=args.scheduler, workers=args.workers,
                       batch_size=args.batch_size, worst=args.worst, progress=progress)
    print(report_text(result))
    written = []
    if args.json:
        write_json(result, args.json)
        written.append(args.json)
    if args.plot:
        write_plot(result, args.plot)
        written.append(args.plot)
    if written:
        print("wrote " + ", ".join(written))
    s = result.summary
    if not result.all_passed:
        error(f"sweep failed: {s['failed']}/{s['flights']} flights exceeded the tolerances "
              f"(success rate {s['success_rate']:.4f}, 95% interval "
              f"[{s['success_rate_lower']:.4f}, {s['success_rate_upper']:.4f}])")
        return EXIT_VERIFY_FAILED
    return EXIT_OK
