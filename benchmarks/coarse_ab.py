"""Same-process A/B of branch h-coarse's two changes (``docs/mintime.md``, "h-coarse").

``python -m benchmarks.coarse_ab MOVES [--options JSON] [--repeats N]``: for every move
(labels of :func:`benchmarks.one_segment.moves`, or ``zigzag_<n>/R``, ``zigzag_<n>/n``: the
scaling mission of ``n`` waypoints with and without the rotor rows) one cold ``plan`` call
per variant, alternated in the same process:

* ``base``: Ipopt's default Sherman-Morrison L-BFGS solver and the re-solve after a grid
  refinement from the primal solution only (main before this branch);
* ``new``: ``limited_memory_aug_solver = extended``
  (:data:`planner.ipopt_options._IPOPT_BASE`) and the refined re-solve warm-started from the
  multipliers (:data:`planner.refine.WARM_START`).

Prints CPU (``time.process_time``), iterations, refinements, duration and the iterations of
every solve as ``(samples, iterations)``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import sys  # noqa: E402

__all__ = ["missions", "main"]


def missions(names) -> list:
    """``[(label, mission)]`` for the labels ``names``."""
    from .cases import scaling_mission
    from .converged import mission_variant
    from .one_segment import moves

    out = []
    for n in names:
        if n.startswith("zigzag_"):
            k, _, r = n[len("zigzag_"):].partition("/")
            m = scaling_mission(int(k))
            out.append((n, mission_variant(m, r == "R") if r else m))
        else:
            out += moves([n])
    return out


def main(argv=None) -> int:
    import argparse

    from planner import ipopt_options, refine

    from .one_segment import run_move

    ap = argparse.ArgumentParser(prog="python -m benchmarks.coarse_ab")
    ap.add_argument("moves", help="comma-separated labels, e.g. x3/R,x5/R,zigzag_4/n")
    ap.add_argument("--options", default="{}", help="PlanOptions changes as JSON")
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args(argv)
    new = dict(ipopt_options._IPOPT_BASE)
    base = {k: v for k, v in new.items() if k != "limited_memory_aug_solver"}
    warm = dict(refine.WARM_START)
    log = []
    solve = refine.solve_nlp

    def logged(sv, inp, *args, **kw):
        res = solve(sv, inp, *args, **kw)
        log.append((sv.structure.n_colloc, res["iterations"]))
        return res

    refine.solve_nlp = logged
    try:
        for label, m in missions(a.moves.split(",")):
            for _ in range(a.repeats):
                for tag in ("base", "new"):
                    ipopt_options._IPOPT_BASE.clear()
                    ipopt_options._IPOPT_BASE.update(new if tag == "new" else base)
                    refine.WARM_START["refinement"] = tag == "new" and warm["refinement"]
                    log.clear()
                    r = run_move(m, json.loads(a.options))
                    tail = (f"it {r['iterations']:3d} ref {r['refinements']} "
                            f"T {r['duration_s']:.6f} s" if r["status"] == "ok" else r["status"])
                    print(f"{label:11s} {tag:4s} cpu {r['cpu_s']:6.2f} s  {tail}  {log}",
                          flush=True)
    finally:
        refine.solve_nlp = solve
        ipopt_options._IPOPT_BASE.clear()
        ipopt_options._IPOPT_BASE.update(new)
        refine.WARM_START.update(warm)
    return 0


if __name__ == "__main__":
    sys.exit(main())
