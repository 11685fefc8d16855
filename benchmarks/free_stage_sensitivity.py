"""How much the free stage's outcome depends on rounding-level changes of its start.

The multi-waypoint ``min_time`` plan solves the fixed allocation first, then the NLP with
free passage times from that optimum (``planner.refine._solve_allocation``). This script
multiplies the free stage's start (its load control points, once, at its first solve) by
``1 + eps`` for each ``eps`` and plans the seeded random missions of
:func:`benchmarks.ensemble_ab.random_zigzag` again: with ``eps`` at the level of Ipopt's
tolerance or of rounding (1e-12) a robust stage ends at the same plan; the measured one does
not (docs/mintime.md, fourth session of 2026-12-24).

``python -m benchmarks.free_stage_sensitivity --waypoints 8 --seeds 0-9 --eps 0,1e-12,1e-10``

Each (mission, eps) runs in this process, one after the other (the solvers are built once);
prints one JSON line per plan (duration, iterations, the stages) and, per mission, the
spread of the durations over the ``eps`` values.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402

__all__ = ["perturbed_plan", "main"]


def perturbed_plan(mission, eps: float):
    """``plan(mission)`` with the first free-passage solve started from its start's load
    control points times ``1 + eps`` (the rest of its start unchanged)."""
    import planner.refine as refine
    from planner.api import PlanOptions, plan
    from planner.nlp import join_x, split_passage, split_x

    real = refine.solve_nlp
    seen = []

    def solve(sv, inp, *a, **k):
        st = sv.structure
        if st.passage and not seen:
            seen.append(True)
            P, cy, s = split_x(st, inp.x0)
            inp.x0 = join_x(st, P * (1.0 + eps), cy, s, split_passage(st, inp.x0))
        return real(sv, inp, *a, **k)

    refine.solve_nlp = solve
    try:
        return plan(mission, PlanOptions())
    finally:
        refine.solve_nlp = real


def main(argv=None) -> int:
    from .ensemble_ab import _seeds, random_zigzag

    ap = argparse.ArgumentParser(prog="python -m benchmarks.free_stage_sensitivity")
    ap.add_argument("--waypoints", type=int, default=8)
    ap.add_argument("--seeds", default="0-4", help="e.g. 0-9 or 1,4,7")
    ap.add_argument("--eps", default="0,1e-12,1e-10,1e-8",
                    help="comma-separated relative perturbations of the free stage's start")
    a = ap.parse_args(argv)
    if a.waypoints < 3:
        ap.error("--waypoints must be >= 3 (the free stage needs interior waypoints)")
    try:
        eps = [float(e) for e in a.eps.split(",")]
    except ValueError:
        ap.error(f"--eps {a.eps!r}: expected comma-separated numbers")
    for seed in _seeds(a.seeds):
        m = random_zigzag(a.waypoints, seed)
        durations = []
        for e in eps:
            try:
                r = perturbed_plan(m, e)
            except (ValueError, RuntimeError) as err:
                print(json.dumps({"seed": seed, "eps": e, "error": str(err)[:160]}), flush=True)
                continue
            durations.append(r.duration)
            print(json.dumps({"seed": seed, "eps": e, "duration_s": round(r.duration, 6),
                              "iterations": r.stats["iterations"],
                              "stages": [list(s) for s in r.stats["allocation_stages"]]}),
                  flush=True)
        if durations:
            print(f"seed {seed}: durations {min(durations):.4f} .. {max(durations):.4f} s "
                  f"(spread {100 * (max(durations) / min(durations) - 1):.2f} %)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
