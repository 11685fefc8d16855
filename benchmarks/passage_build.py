"""Build time of the free-passage rows of the ``min_time`` NLP (``planner.nlp_rows.linear_part``).

``python -m benchmarks.passage_build [--sizes 8,16,32,64] [--out FILE.json]`` builds, per number
of waypoints of the zig-zag scaling mission (``benchmarks.cases.scaling_mission``: its
square-root allocation, the default 6 control points per segment, degree 7), the rows of the
free passage times, their Jacobian and the Hessian of ``lam^T g`` two ways in the same
process:

* *expansion* (the baseline, the formulation before 2026-12-26): the rows as one SX
  expression (``planner.nlp_rows.linear_rows`` with ``planner.passage.passage_rows``) and
  casadi's SX ``jacobian`` / ``hessian`` of the whole;
* *windows*: ``planner.nlp_rows._passage_functions``, one SX Function per window size
  (``planner.passage.window_functions``) scattered into the rows. *cold*: its per-process
  caches cleared first; *warm*: a second structure of the same size with those Functions
  built.

Reported: CPU s of each build, the ratio expansion / windows, the log-log slope of each
against the waypoints, the evaluation time of the Jacobian and the Hessian (ms, median of
50 calls) and the largest difference between the two formulations relative to the largest
entry (the same polynomials in another summation order: ~1e-15). No assertion on time.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

__all__ = ["structure", "build_expansion", "measure", "main"]

#: Control points per waypoint segment (``planner.options.SPLINE_DEFAULTS``) and degree.
CTRL_PER_SEGMENT, DEGREE = 6, 7


def structure(n_waypoints: int, yaw: bool = False):
    """``(Structure, p_layout, B0, B1, n_fix)`` of the free-passage NLP of the zig-zag of
    ``n_waypoints`` (its allocation's windows; no sample rows: they are not built here)."""
    from benchmarks.cases import scaling_mission
    from planner.nlp import N_PARAMS, Structure, _layout
    from planner.passage import windows
    from planner.solve import _allocation
    from planner.spline import basis_matrix, clamped_uniform_knots

    m = scaling_mission(n_waypoints)
    pos = np.array([w.position for w in m.waypoints], dtype=float)
    n_int = n_waypoints - 2
    n = CTRL_PER_SEGMENT * (n_waypoints - 1) + 2 * DEGREE
    kn = clamped_uniform_knots(n, DEGREE)
    tau = _allocation(pos, [None] * n_waypoints, None)
    st = Structure(degree=DEGREE, n_ctrl=n, n_colloc=0, n_interior=n_int, rows=(),
                   smoothness_order=4, hessian="exact", yaw=yaw,
                   passage=windows(kn, DEGREE, tau))
    B0 = np.vstack([basis_matrix(kn, DEGREE, [0.0], k) for k in range(7)])
    B1 = np.vstack([basis_matrix(kn, DEGREE, [1.0], k) for k in range(7)])
    lay = _layout([("veh", N_PARAMS), ("T0", 1), ("w", 3), ("Wpos", n_int * n),
                   ("Wvel", n_int * n), ("lp", 2)])
    return st, lay, B0, B1, lay["lp"].start


def build_expansion(st, lay, B0, B1, n_fix):
    """The baseline: ``(g, Jacobian, Hessian)`` Functions of the SX expansion of the rows."""
    import casadi as ca

    from planner.nlp_rows import linear_rows

    xs, ps = ca.SX.sym("x", st.n_x), ca.SX.sym("p", n_fix)
    g, _ = linear_rows(st, xs, ps, lay, B0, B1)
    lam = ca.SX.sym("lam", g.numel())
    return (ca.Function("g", [xs, ps], [g]), ca.Function("j", [xs, ps], [ca.jacobian(g, xs)]),
            ca.Function("h", [xs, ps, lam], [ca.hessian(ca.dot(lam, g), xs)[0]]))


def _cpu(fn):
    t = time.process_time()
    out = fn()
    return out, time.process_time() - t


def _eval_ms(f, args, k=50) -> float:
    ts = []
    for _ in range(k):
        t = time.perf_counter()
        f(*args)
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def measure(n_waypoints: int) -> dict:
    """The figures of one size (see the module docstring)."""
    import casadi as ca

    from planner import passage
    from planner.nlp_rows import _passage_functions
    from planner.passage import window_bounds

    def clear():
        for f in (passage.passage_function, passage.window_functions,
                  passage._span_polynomials_cached):
            f.cache_clear()

    args = structure(n_waypoints)
    st = args[0]
    clear()
    old, t_old = _cpu(lambda: build_expansion(*args))
    clear()
    new, t_cold = _cpu(lambda: _passage_functions(*args))
    _, t_warm = _cpu(lambda: _passage_functions(*args))
    rng = np.random.default_rng(0)
    x = rng.normal(size=st.n_x) * 0.3
    x[st.i_s] = 1.3
    lo, hi = window_bounds(st.knots, st.degree, st.passage)
    x[st.i_s + 1:] = lo + (hi - lo) * rng.uniform(0.2, 0.8, lo.size)
    p = rng.uniform(0.5, 2.0, args[4])
    lam = rng.normal(size=old[0].size1_out(0))
    diff = {}
    for name, a, b in (("g", old[0](x, p), new[0](x, p)), ("jac", old[1](x, p), new[1](x, p)),
                       ("hess", old[2](x, p, lam), new[2](x, p, lam))):
        a, b = np.array(ca.densify(a)), np.array(ca.densify(b))
        diff[name] = float(np.abs(a - b).max() / np.abs(a).max())
    return {"waypoints": n_waypoints, "n_x": st.n_x, "rows": old[0].size1_out(0),
            "expansion_s": t_old, "windows_cold_s": t_cold, "windows_warm_s": t_warm,
            "ratio_cold": t_old / t_cold, "ratio_warm": t_old / max(t_warm, 1e-9),
            "jac_ms": [_eval_ms(old[1], (x, p)), _eval_ms(new[1], (x, p))],
            "hess_ms": [_eval_ms(old[2], (x, p, lam)), _eval_ms(new[2], (x, p, lam))],
            "rel_diff": diff}


def main(argv=None) -> int:
    from benchmarks.run import loglog_slope

    ap = argparse.ArgumentParser(prog="python -m benchmarks.passage_build")
    ap.add_argument("--sizes", default="8,16,32,64", help="waypoint counts, e.g. 8,16,32,64")
    ap.add_argument("--out", default=None, help="JSON file of every figure")
    a = ap.parse_args(argv)
    sizes = [int(s) for s in a.sizes.split(",")]
    rows = [measure(n) for n in sizes]
    print("| waypoints | rows | expansion s | windows cold s | warm s | ratio cold | "
          "jac ms (exp / win) | hess ms (exp / win) | max rel diff (g, jac, hess) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['waypoints']} | {r['rows']} | {r['expansion_s']:.3f} | "
              f"{r['windows_cold_s']:.3f} | {r['windows_warm_s']:.3f} | "
              f"{r['ratio_cold']:.1f} | {r['jac_ms'][0]:.2f} / {r['jac_ms'][1]:.2f} | "
              f"{r['hess_ms'][0]:.2f} / {r['hess_ms'][1]:.2f} | "
              + ", ".join(f"{v:.1e}" for v in r["rel_diff"].values()) + " |")
    slopes = {k: loglog_slope(sizes, [r[k] for r in rows])
              for k in ("expansion_s", "windows_cold_s", "windows_warm_s")}
    print("log-log slope vs waypoints: " + ", ".join(f"{k} {v:.2f}" for k, v in slopes.items()))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump({"sizes": rows, "slopes": slopes}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
