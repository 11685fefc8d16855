"""One-segment ``min_time`` moves: duration and CPU of a cold ``plan`` call per option set.

``python -m benchmarks.one_segment [--options JSON ...] [--moves NAME,...]`` prints one line per
move and option set (``docs/mintime.md``, "One-segment moves"). The moves are the
``rest_to_rest`` example (3 m) with the goal at 1 m, 3 m, 5 m and (2, 1.5, 1) m, and the
``obstacle`` example, each with the examples' rotor limits (``/R``) and without (``/n``,
:func:`benchmarks.converged.mission_variant`). Every call is cold (the solver cache is
cleared: the NLP build is included), CPU is ``time.process_time`` of the call.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from dynamics.errors import InfeasibleError, SolverError  # noqa: E402

__all__ = ["GOALS", "moves", "run_move"]

#: Goal positions (m) of the rest-to-rest moves (start at the origin).
GOALS = {"x3": (3.0, 0.0, 0.0), "x1": (1.0, 0.0, 0.0), "x5": (5.0, 0.0, 0.0),
         "diag": (2.0, 1.5, 1.0)}


def moves(names=None) -> list:
    """``[(label, mission)]``: every move of :data:`GOALS` and ``obst``, ``/R`` and ``/n``."""
    from planner.mission import mission_from_dict, mission_to_dict
    from slung.io.examples import load_example

    from .converged import mission_variant

    base = load_example("rest_to_rest")
    out = []
    for name, goal in GOALS.items():
        d = mission_to_dict(base)
        d.pop("name", None)
        d["waypoints"][-1]["position"] = list(goal)
        m = mission_from_dict(d, name=name)
        out += [(f"{name}/R", mission_variant(m, True)), (f"{name}/n", mission_variant(m, False))]
    ob = load_example("obstacle")
    out += [("obst/R", mission_variant(ob, True)), ("obst/n", mission_variant(ob, False))]
    return [(k, m) for k, m in out if names is None or k in names]


def run_move(mission, changes: dict) -> dict:
    """One cold ``plan`` call with ``PlanOptions(**changes)``: duration, CPU, iterations."""
    from planner.api import PlanOptions, plan

    from .run import _clear_flat_cache

    _clear_flat_cache()
    c0 = time.process_time()
    try:
        r = plan(mission, PlanOptions(**changes))
    except (SolverError, InfeasibleError) as exc:
        return {"status": type(exc).__name__, "cpu_s": time.process_time() - c0}
    o = r.options
    return {"status": "ok", "duration_s": float(r.duration), "cpu_s": time.process_time() - c0,
            "iterations": int(r.stats["iterations"]), "refinements": int(r.stats["refinements"]),
            "spline": (o.ctrl_per_segment, o.samples_per_span, o.smoothness_weight)}


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m benchmarks.one_segment")
    ap.add_argument("--options", action="append", default=None,
                    help="PlanOptions changes as JSON (repeatable; default: {} and the "
                         "general spline values)")
    ap.add_argument("--moves", default=None, help="comma-separated labels, e.g. x3/R,x3/n")
    a = ap.parse_args(argv)
    sets = [json.loads(s) for s in a.options] if a.options else [
        {"ctrl_per_segment": 6, "samples_per_span": 8, "smoothness_weight": 1e-2}, {}]
    names = a.moves.split(",") if a.moves else None
    for label, m in moves(names):
        for ch in sets:
            r = run_move(m, ch)
            tail = (f"T {r['duration_s']:.4f} s  it {r['iterations']:3d}  ref {r['refinements']}"
                    f"  (ctrl, sps, w) = {r['spline']}" if r["status"] == "ok" else r["status"])
            print(f"{label:7s} {json.dumps(ch):62s} cpu {r['cpu_s']:6.2f} s  {tail}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
