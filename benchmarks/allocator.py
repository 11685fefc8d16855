"""A/B of the allocator thresholds (:mod:`planner.allocator`) on whole cold plans.

``python -m benchmarks.allocator MOVES [--repeats N]``: for every label (those of
:func:`benchmarks.coarse_ab.missions`: ``x3/R``, ``zigzag_16/n``, ...) and repeat, one fresh
process per variant, the two alternated: ``on`` (the default) and ``off``
(``SLUNG_MALLOC=off``, glibc's own dynamic thresholds). The allocator policy is fixed per
process (it cannot be switched back to glibc's dynamic mode), hence processes rather than
one process. Each child plans the mission once and reports its user and system CPU of the
plan and its peak resident memory (``resource.getrusage``), the iterations, the duration and
a SHA-256 of the control points; the parent prints them and the ratio ``on / off`` of the
median user + system CPU, and says whether the two variants planned the same bits.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import hashlib  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

__all__ = ["child", "main"]

VARIANTS = ("on", "off")


def child(label: str) -> dict:
    """Plan ``label`` once in this process: CPU (user, system), iterations, duration, hash."""
    import resource

    import numpy as np

    from planner.allocator import tune_allocator
    from planner.api import PlanOptions, plan

    from .coarse_ab import missions

    [(_, m)] = missions([label])
    tuned = tune_allocator()
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    res = plan(m, PlanOptions())
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    cp = np.ascontiguousarray(res.trajectory.control_points, dtype=float)
    return {"tuned": tuned, "user_s": r1.ru_utime - r0.ru_utime,
            "sys_s": r1.ru_stime - r0.ru_stime, "peak_rss_mib": r1.ru_maxrss / 1024.0,
            "iterations": int(res.stats["iterations"]),
            "duration_s": float(res.duration),
            "sha256": hashlib.sha256(cp.tobytes()).hexdigest()[:16]}


def _run(label: str, variant: str) -> dict:
    env = dict(os.environ, SLUNG_MALLOC=variant)
    out = subprocess.run([sys.executable, "-m", "benchmarks.allocator", "--child", label],
                         env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"benchmarks.allocator: {label} ({variant}) failed: "
                         f"{(out.stderr.strip().splitlines() or ['?'])[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m benchmarks.allocator")
    ap.add_argument("moves", help="comma-separated labels, e.g. x3/R,zigzag_16/n")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(child(a.moves)), flush=True)
        return 0
    if a.repeats < 1:
        ap.error("--repeats must be >= 1")
    for label in a.moves.split(","):
        runs = {v: [] for v in VARIANTS}
        for _ in range(a.repeats):
            for v in VARIANTS:
                r = _run(label, v)
                runs[v].append(r)
                print(f"{label:12s} {v:3s} user {r['user_s']:6.2f} s  sys {r['sys_s']:5.2f} s  "
                      f"peak {r['peak_rss_mib']:5.0f} MiB  it {r['iterations']:4d}  "
                      f"T {r['duration_s']:.6f} s  {r['sha256']}",
                      flush=True)
        cpu = {v: statistics.median(r["user_s"] + r["sys_s"] for r in runs[v]) for v in VARIANTS}
        same = len({r["sha256"] for v in VARIANTS for r in runs[v]}) == 1
        print(f"{label:12s} on/off CPU {cpu['on'] / cpu['off']:.2f}  "
              f"(median {cpu['on']:.2f} / {cpu['off']:.2f} s)  same bits: {same}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
