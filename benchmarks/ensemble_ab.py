"""A/B of planner variants over an ensemble of random multi-waypoint missions.

The multi-waypoint ``min_time`` NLP is chaotic under Ipopt: a change of the start, of an
option or of the rounding of one row changes the path, the iteration count by +-50 % and
sometimes the local optimum (docs/mintime.md). One mission per size, as the earlier A/B
scripts measured, cannot tell a real gain from that noise; an ensemble can.

``python -m benchmarks.ensemble_ab --waypoints 8 --seeds 0-9 --variant base=. --variant
new=/path/to/worktree [--rotors] [--options JSON] [--cap 300]``

Each variant is a source tree (``label=PATH``; ``label=PATH:JSON`` adds ``PlanOptions``
changes for that variant only). Every (mission, variant) pair runs in a fresh process with
``PYTHONPATH`` set to the variant's tree, the variants alternated per mission (the order
reversed on every other mission), each process capped at ``--cap`` s of wall time. The
missions (:func:`random_zigzag`) are seeded: a start and a goal at rest and ``n - 2``
interior waypoints 1-2 m apart, heading +-60 deg around +x, heights 0..1 m; vehicle and
limits of :func:`benchmarks.cases.scaling_mission` (``--rotors``: with the bundled
examples' rotor rows). A child reports the user + system CPU of its ``plan`` call (with its
own children's: ``free_stage_start = "both"`` runs a second start in one), its wall time, the
iterations, the duration and the allocation stages.

The summary per variant against the first: geometric mean and median of the per-mission
CPU ratios (over the missions both planned), how many plans are shorter / longer by more
than 0.1 %, the geometric mean of the wall-time ratios, and the failures (typed errors and
time-outs).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

__all__ = ["random_zigzag", "child", "summary", "main"]

#: Relative duration difference (0.1 %) above which two plans count as different.
SAME_DURATION = 1e-3


def random_zigzag(n_waypoints: int, seed: int, rotors: bool = False):
    """A seeded random ``min_time`` mission through ``n_waypoints`` (>= 3) load positions."""
    import numpy as np

    from planner.mission import mission_from_dict, mission_to_dict

    from .cases import scaling_mission
    from .converged import mission_variant

    rng = np.random.default_rng([n_waypoints, seed])
    d = mission_to_dict(scaling_mission(n_waypoints))
    d.pop("name", None)
    p = np.zeros(3)
    pts = [p.copy()]
    for _ in range(n_waypoints - 1):
        head = rng.uniform(-math.pi / 3, math.pi / 3)
        step = rng.uniform(1.0, 2.0)
        p = p + step * np.array([math.cos(head), math.sin(head), 0.0])
        p[2] = rng.uniform(0.0, 1.0)
        pts.append(p.copy())
    for w, q in zip(d["waypoints"], pts, strict=True):
        w["position"] = [float(v) for v in q]
    m = mission_from_dict(d, name=f"random_{n_waypoints}_{seed}")
    return mission_variant(m, rotors) if rotors else m


def child(n: int, seed: int, rotors: bool, changes: dict) -> dict:
    """Plan one ensemble mission in this process (run by the parent in a fresh process)."""
    import resource

    from planner.api import PlanOptions, plan

    def used() -> float:
        """CPU s of this process and its waited-for children (a "both" plan's second start,
        planner.both_starts)."""
        return sum(r.ru_utime + r.ru_stime
                   for r in (resource.getrusage(resource.RUSAGE_SELF),
                             resource.getrusage(resource.RUSAGE_CHILDREN)))

    m = random_zigzag(n, seed, rotors)
    c0, w0 = used(), time.perf_counter()
    try:
        res = plan(m, PlanOptions(**changes))
    except (ValueError, RuntimeError) as e:
        return {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:160]}"}
    cpu, wall = used() - c0, time.perf_counter() - w0
    return {"cpu_s": round(cpu, 3), "wall_s": round(wall, 3), "duration_s": float(res.duration),
            "iterations": int(res.stats["iterations"]),
            "stages": [list(s) for s in res.stats.get("allocation_stages", [])],
            "allocation": res.stats.get("allocation")}


def _run(tree: str, n: int, seed: int, rotors: bool, changes: dict, cap: float) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    cmd = [sys.executable, "-m", "benchmarks.ensemble_ab", "--child",
           json.dumps([n, seed, rotors, changes])]
    try:
        out = subprocess.run(cmd, env=env, cwd=os.path.abspath(tree), capture_output=True,
                             text=True, timeout=cap, check=False)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout ({cap:g} s)"}
    lines = out.stdout.strip().splitlines()
    if out.returncode != 0 or not lines:
        return {"error": (out.stderr.strip().splitlines() or ["?"])[-1][:160]}
    return json.loads(lines[-1])


def summary(rows: list, labels: list) -> list[str]:
    """Lines comparing every variant with ``labels[0]`` over ``rows`` (one dict per mission,
    label -> child result)."""
    base = labels[0]
    out = []
    for lab in labels:
        ok = [r for r in rows if "error" not in r[lab]]
        both = [r for r in ok if "error" not in r[base]]
        fails = len(rows) - len(ok)
        cpu = statistics.median(r[lab]["cpu_s"] for r in ok) if ok else math.nan
        line = f"{lab}: planned {len(ok)}/{len(rows)} (failed {fails}), median CPU {cpu:.2f} s"
        if lab != base and both:
            ratios = [r[lab]["cpu_s"] / r[base]["cpu_s"] for r in both]
            gm = math.exp(statistics.fmean(math.log(x) for x in ratios))
            walls = [r[lab]["wall_s"] / r[base]["wall_s"] for r in both
                     if "wall_s" in r[lab] and "wall_s" in r[base]]
            rel = [r[lab]["duration_s"] / r[base]["duration_s"] - 1 for r in both]
            shorter = sum(x < -SAME_DURATION for x in rel)
            longer = sum(x > SAME_DURATION for x in rel)
            line += (f"; CPU / {base}: geometric mean {gm:.2f}, median "
                     f"{statistics.median(ratios):.2f} (min {min(ratios):.2f}, max "
                     f"{max(ratios):.2f}); duration: {shorter} shorter, {longer} longer "
                     f"(> 0.1 %), mean {100 * statistics.fmean(rel):+.2f} %")
            if walls:
                line += (f"; wall / {base}: geometric mean "
                         f"{math.exp(statistics.fmean(math.log(x) for x in walls)):.2f}")
        out.append(line)
    return out


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m benchmarks.ensemble_ab")
    ap.add_argument("--waypoints", type=int, default=8)
    ap.add_argument("--seeds", default="0-9", help="e.g. 0-9 or 1,4,7")
    ap.add_argument("--variant", action="append", default=[], metavar="LABEL=PATH[:JSON]")
    ap.add_argument("--rotors", action="store_true")
    ap.add_argument("--options", default="{}", help="PlanOptions changes of every variant")
    ap.add_argument("--cap", type=float, default=300.0, help="wall-time cap per plan, s")
    ap.add_argument("--out", default=None, help="JSON file of every child's result")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child is not None:
        n, seed, rotors, changes = json.loads(a.child)
        print(json.dumps(child(n, seed, rotors, changes)), flush=True)
        return 0
    if a.waypoints < 3:
        ap.error("--waypoints must be >= 3 (the ensemble is about interior waypoints)")
    variants = []
    for v in a.variant or ["base=."]:
        label, _, rest = v.partition("=")
        tree, _, extra = rest.partition(":")
        if not label or not os.path.isdir(tree or "."):
            ap.error(f"--variant {v!r}: expected LABEL=PATH with an existing PATH")
        variants.append((label, tree or ".", {**json.loads(a.options),
                                              **(json.loads(extra) if extra else {})}))
    labels = [v[0] for v in variants]
    rows = []
    for i, seed in enumerate(_seeds(a.seeds)):
        row = {}
        for label, tree, changes in (variants if i % 2 == 0 else variants[::-1]):
            row[label] = _run(tree, a.waypoints, seed, a.rotors, changes, a.cap)
        rows.append(row)
        print(json.dumps({"seed": seed, **{k: {x: y for x, y in row[k].items() if x != "stages"}
                                           for k in labels}}), flush=True)
    if a.out:
        with open(a.out, "w", encoding="utf-8") as f:
            json.dump({"waypoints": a.waypoints, "rotors": a.rotors, "rows": rows}, f)
    print("\n".join(summary(rows, labels)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
