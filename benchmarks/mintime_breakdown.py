"""Where the CPU of one cold default ``min_time`` plan goes (docs/mintime.md, branch h-scale).

``python -m benchmarks.mintime_breakdown 8 16 [--ipopt key=value ...]``: for each size, one
cold :func:`planner.api.plan` of :func:`benchmarks.cases.scaling_mission` (``PlanOptions()``,
solver cache cleared) with process-CPU timers (s) around the NLP builds, the guess, every
``solve_nlp`` (iterations, status, Ipopt's ``t_proc_nlp_*`` callback times), the per-sample
Hessian callback and the dense check. ``--ipopt`` overrides Ipopt options of every flat NLP
(diagnosis only). Prints one JSON line per solve and one per plan.
"""

from __future__ import annotations

import argparse
import collections
import json
import time


def _cast(v: str):
    for f in (int, float):
        try:
            return f(v)
        except ValueError:
            pass
    return v


def breakdown(n: int, ipopt: dict | None = None, echo=print) -> dict:
    """Timers (CPU s) of one cold plan of ``scaling_mission(n)``; see the module docstring."""
    import planner.checked as checked
    import planner.nlp as nlp
    import planner.refine as refine
    import planner.sample_hessian as sh
    import planner.solve as solve
    from planner.api import plan
    from planner.options import PlanOptions

    from .cases import scaling_mission
    from .run import _clear_flat_cache

    acc = collections.defaultdict(float)
    saved = []

    def wrap(owner, name, key):
        f = getattr(owner, name)
        saved.append((owner, name, f))

        def timed(*a, **k):
            t = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[key] += time.process_time() - t
        setattr(owner, name, timed)

    wrap(solve, "_guess_duration", "guess_s")
    wrap(nlp, "_build", "build_s")
    wrap(checked, "_dense_check", "dense_check_s")
    wrap(sh.SampleHessian, "eval_buffer", "hessian_callback_s")
    solve_nlp, ipopt_solver = nlp.solve_nlp, nlp.ipopt_solver
    saved += [(nlp, "solve_nlp", solve_nlp), (refine, "solve_nlp", solve_nlp),
              (nlp, "ipopt_solver", ipopt_solver)]

    def timed_solve(sv, inp, progress=None, *limits):
        t = time.process_time()
        res = solve_nlp(sv, inp, progress, *limits)
        st = sv.solver.stats()
        row = {"samples": sv.structure.n_colloc, "hessian": sv.structure.hessian,
               "iterations": res["iterations"], "status": res["status"],
               "cpu_s": round(time.process_time() - t, 3),
               **{k: round(v, 3) for k, v in st.items() if k.startswith("t_proc_nlp")}}
        acc["solve_s"] += row["cpu_s"]
        echo(json.dumps(row))
        return res

    def options(name, problem, opts):
        opts["ipopt"].update(ipopt or {})
        return ipopt_solver(name, problem, opts)

    nlp.solve_nlp = refine.solve_nlp = timed_solve
    nlp.ipopt_solver = options
    try:
        _clear_flat_cache()
        t = time.process_time()
        res = plan(scaling_mission(n), PlanOptions(), progress=lambda *a: None)
        out = {"waypoints": n, "cpu_s": round(time.process_time() - t, 3),
               "duration_s": res.duration, "iterations": res.stats["iterations"],
               "attempts": res.stats.get("attempts"), "refinements": res.stats["refinements"],
               **{k: round(v, 3) for k, v in acc.items()}}
    finally:
        for owner, name, f in reversed(saved):
            setattr(owner, name, f)
        _clear_flat_cache()
    echo(json.dumps(out))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", type=int, nargs="+")
    ap.add_argument("--ipopt", nargs="*", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    over = {k: _cast(v) for k, v in (kv.split("=", 1) for kv in a.ipopt)}
    for n in a.sizes:
        breakdown(n, over)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
