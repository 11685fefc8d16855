"""Run a Monte-Carlo sweep of closed-loop flights of one plan on Dask (:func:`run_sweep`)."""

from __future__ import annotations

import math
import os
import shlex
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from dynamics.errors import InvalidInputError

from .sampling import PERTURBATION_FIELDS, Perturbations, sample_flights
from .stats import (
    CONFIDENCE_LEVEL,
    CONFIDENCE_METHOD,
    clopper_pearson,
    error_quantiles,
    worst_flights,
)

__all__ = ["run_sweep", "SweepResult", "verify_argv", "verify_command", "default_batch_size",
           "MAX_BATCH"]

#: Largest number of flights per task (one task per flight would drown the scheduler).
MAX_BATCH = 25

#: Tolerance/controller fields of VerifyOptions a sweep passes on (the rest are per flight).
_OPTION_FLAGS = (("max_error", "--max-error"), ("final_error", "--final-error"),
                 ("settle_time", "--settle-time"), ("dt", "--dt"),
                 ("derivatives", "--derivatives"), ("engine", "--engine"))
_FLIGHT_FLAGS = (("load_mass_error", "--load-mass-error"),
                 ("cable_length_error", "--cable-length-error"),
                 ("inertia_error", "--inertia-error"),
                 ("position_offset", "--position-offset"),
                 ("attitude_offset_deg", "--attitude-offset-deg"))


@dataclass
class SweepResult:
    """``summary`` (dict), ``samples`` (one record per flight, index order), ``worst``."""

    summary: dict
    samples: list = field(default_factory=list)
    worst: list = field(default_factory=list)

    @property
    def all_passed(self) -> bool:
        return self.summary["passed"] == self.summary["flights"]


def default_batch_size(flights: int, cores: int) -> int:
    """At most :data:`MAX_BATCH` flights per task, and at least 4 tasks per core."""
    return max(1, min(MAX_BATCH, math.ceil(flights / (4 * max(1, cores)))))


def verify_argv(csv_path: str, record: Mapping, options: Any) -> list[str]:
    """``slung verify`` arguments that fly ``record`` exactly (non-default options only)."""
    from slung.verify import VerifyOptions

    default = VerifyOptions()
    argv = ["slung", "verify", str(csv_path), f"--seed={int(record['seed'])}"]
    for key, flag in _FLIGHT_FLAGS:
        if record[key] != 0.0:
            argv.append(f"{flag}={record[key]!r}")
    for key, flag in _OPTION_FLAGS:
        value = getattr(options, key)
        if value != getattr(default, key):
            argv.append(f"{flag}={value!r}" if not isinstance(value, str) else f"{flag}={value}")
    if not options.saturate:
        argv.append("--no-saturation")
    if not options.jit:
        argv.append("--no-jit")
    return argv


def verify_command(csv_path: str, record: Mapping, options: Any) -> str:
    """The shell command of :func:`verify_argv`."""
    return shlex.join(verify_argv(csv_path, record, options))


def run_sweep(csv_path: str, flights: int, bounds: Perturbations, *, seed: int = 0,
              options: Mapping | None = None, scheduler: str | None = None,
              workers: int | None = None, batch_size: int | None = None, worst: int = 5,
              progress: Callable[[str], None] | None = None) -> SweepResult:
    """Fly ``flights`` perturbed copies of the plan ``csv_path`` in closed loop on Dask.

    Parameters
    ----------
    csv_path : str
        The plan (``PLAN.csv`` + ``PLAN.json``); validated here before any cluster starts.
    flights : int
        Number of flights (>= 1).
    bounds : Perturbations
        The sampled perturbations (:mod:`slung.sweep.sampling`).
    seed : int
        Base seed: flight ``i`` draws from ``SeedSequence(seed).spawn(flights)[i]``.
    options : mapping, optional
        Tolerance/controller fields of :class:`~slung.verify.VerifyOptions` (``max_error``,
        ``settle_time``, ``dt``, ``jit``, ...), the same for every flight.
    scheduler, workers :
        See :func:`slung.sweep.cluster.dask_client`.
    batch_size : int, optional
        Flights per task (default :func:`default_batch_size`).
    worst : int
        How many worst flights the result lists.
    progress : callable, optional
        ``progress(line)``: a progress message (flights done / total, rate).

    The records are sorted by flight index: the result does not depend on the number of
    workers or the batching.
    """
    from slung.verify import VerifyOptions, load_flight_file

    from .cluster import cluster_cores, dask_client, run_tasks
    from .worker import plan_payload, run_batch

    if not isinstance(bounds, Perturbations):
        raise InvalidInputError(f"bounds must be a Perturbations, got {type(bounds).__name__}")
    base = VerifyOptions(**dict(options or {}))
    for f in PERTURBATION_FIELDS + ("seed",):
        if getattr(base, f) != getattr(VerifyOptions(), f):
            raise InvalidInputError(f"options.{f} is sampled per flight; set it in the bounds")
    if batch_size is not None and (isinstance(batch_size, bool) or int(batch_size) < 1):
        raise InvalidInputError(f"batch size must be >= 1, got {batch_size!r}")
    specs = sample_flights(flights, seed, bounds)
    load_flight_file(csv_path)                  # a bad plan fails here, before any cluster
    payload = plan_payload(csv_path)
    option_fields = {k: getattr(base, k) for k in base.__dataclass_fields__}
    say = progress or (lambda line: None)

    t_setup = time.perf_counter()
    with dask_client(scheduler, workers) as client:
        n_workers, cores = cluster_cores(client)
        bs = int(batch_size) if batch_size else default_batch_size(len(specs), cores)
        batches = [[s.to_dict() for s in specs[i:i + bs]] for i in range(0, len(specs), bs)]
        shared = client.scatter([payload], broadcast=True)[0]   # one datum, not a dict
        setup = time.perf_counter() - t_setup
        where = "local cluster" if scheduler is None else scheduler
        say(f"{len(specs)} flights of {csv_path} on {n_workers} worker(s), {cores} core(s) "
            f"({where}); {len(batches)} task(s) of <= {bs} flights")
        t0 = time.perf_counter()
        last = [0.0]

        def tick(done: int, total: int) -> None:
            now = time.perf_counter() - t0
            if done < total and now - last[0] < 1.0:
                return
            last[0] = now
            rate = done / now if now > 0 else float("nan")
            eta = (total - done) / rate if rate > 0 else float("nan")
            say(f"{done}/{total} flights ({100.0 * done / total:.0f}%), {rate:.2f} flights/s"
                + (f", eta {eta:.0f} s" if done < total and math.isfinite(eta) else ""))

        parts = run_tasks(client, run_batch, batches, shared, option_fields,
                          sizes=[len(b) for b in batches], progress=tick, name="slung-sweep")
        wall = time.perf_counter() - t0
    records = sorted((r for part in parts for r in part), key=lambda r: r["index"])
    return SweepResult(summary=_summary(csv_path, records, bounds, seed, base, where, n_workers,
                                        cores, bs, len(batches), wall, setup, worst),
                       samples=records, worst=worst_flights(records, worst))


def _summary(csv_path, records, bounds, seed, base, where, n_workers, cores, bs, tasks, wall,
             setup, worst) -> dict:
    n = len(records)
    passed = sum(1 for r in records if r["passed"])
    lo, hi = clopper_pearson(passed, n)
    rate = n / wall if wall > 0 else float("inf")
    bad = worst_flights(records, worst)
    return {
        "plan": os.fspath(csv_path),
        "flights": n,
        "passed": passed,
        "failed": n - passed,
        "simulation_failed": sum(1 for r in records if r["status"] == "simulation_failed"),
        "success_rate": passed / n,
        "confidence_method": CONFIDENCE_METHOD,
        "confidence_level": CONFIDENCE_LEVEL,
        "success_rate_lower": lo,
        "success_rate_upper": hi,
        "max_error_quantiles": error_quantiles([r["max_error"] for r in records]),
        "max_error_tolerance": base.max_error,
        "seed": int(seed),
        "perturbations": bounds.to_dict(),
        "verify_options": {k: getattr(base, k) for k in ("max_error", "final_error",
                                                         "settle_time", "dt", "saturate",
                                                         "derivatives", "jit")},
        "scheduler": where,
        "workers": n_workers,
        "cores": cores,
        "batch_size": bs,
        "tasks": tasks,
        "wall_time_s": wall,
        "setup_time_s": setup,
        "flights_per_second": rate,
        "flights_per_second_per_core": rate / max(1, cores),
        "worst": [{"index": r["index"], "seed": r["seed"], "max_error": r["max_error"],
                   "status": r["status"], "command": verify_command(csv_path, r, base)}
                  for r in bad],
    }
