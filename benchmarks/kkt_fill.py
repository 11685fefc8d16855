"""Fill of the first stage's KKT matrix: dense against knot-span waypoint rows.

``python -m benchmarks.kkt_fill [--sizes 8,16,32,64] [--solve] [--out FILE.json]`` builds,
per number of waypoints of the zig-zag scaling mission (``benchmarks.cases.scaling_mission``),
the first ``min_time`` stage's NLP (the fixed square-root allocation, exact Hessian) twice in
the same process:

* *dense*: the waypoint rows ``Wpos P``, ``Wvel P`` with every basis entry a parameter (the
  formulation before 2026-12-25, fifth session; still the one of ``min_time`` with given
  interior times);
* *span*: the same rows on each waypoint's knot span (``planner.nlp.Structure.wp_support``,
  ``planner.solve._Problem.with_waypoints_at``), the default.

Reported per size and variant: the Jacobian nonzeros of the waypoint rows (largest per row),
and the symbolic fill of the KKT matrix ``[[H, J^T], [J, -I]]`` under a minimum-degree order
(SciPy's SuperLU, ``MMD_AT_PLUS_A``, no pivoting: the matrix is made diagonally dominant):
``nnz(L)`` and ``sum_j c_j^2`` (``c_j`` the column counts of L, the factorisation's flops
up to a constant). MUMPS' own fill is larger (its supernodes, delayed pivots) but follows
the same structure. With ``--solve`` each variant's NLP is also solved from the min-snap
guess (Ipopt's iterations and CPU s; the same optimum up to the tolerance). No assertion on
time.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

__all__ = ["first_stage", "kkt_fill", "measure", "main"]


def first_stage(n_waypoints: int):
    """``(dense problem, span problem, tau_wp, T, P, gram)`` of the zig-zag's first stage."""
    from benchmarks.cases import scaling_mission
    from planner.api import PlanOptions
    from planner.constraints import resolve_limits
    from planner.prechecks import _min_duration_bound
    from planner.solve import _guess_duration, _Problem

    m = scaling_mission(n_waypoints)
    opts = PlanOptions().resolved(m)
    lim = resolve_limits(m, opts)
    prob = _Problem(m, opts, lim, opts.samples_per_span, "exact")
    gram = prob.gram()
    T_lo = _min_duration_bound(m, lim, prob.pos, prob.vel)
    T, P, tau_wp = _guess_duration(prob, gram, T_lo)
    return prob, prob.with_waypoints_at(tau_wp), tau_wp, T, P, gram


def kkt_fill(sv) -> dict:
    """Waypoint-row nonzeros and the symbolic minimum-degree fill of ``sv``'s KKT matrix."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    fj = sv.solver.get_function("nlp_jac_g")
    Jsp = fj.sparsity_out(fj.index_out("jac_g_x"))
    Hsp = sv.solver.get_function("nlp_hess_l").sparsity_out(0)
    m, n = Jsp.size1(), Jsp.size2()
    r, c = Jsp.get_triplet()
    J = sp.csr_matrix((np.ones(len(r)), (r, c)), shape=(m, n))
    r, c = Hsp.get_triplet()
    H = sp.coo_matrix((np.ones(len(r)), (r, c)), shape=(n, n))
    H = ((H + H.T) != 0).astype(float)
    K = sp.bmat([[H, J.T], [J, None]]).tocsc()
    K = (K != 0).astype(float)
    dom = float(np.abs(K).sum(axis=1).max()) + 1.0
    K = (K + sp.diags(np.r_[np.full(n, dom), np.full(m, -dom)])).tocsc()
    lu = sla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
    cc = np.diff(lu.L.tocsc().indptr).astype(float)
    counts = np.diff(J.indptr)
    wp = [counts[sv.g_blocks[k]].max() for k in ("wp_pos", "wp_vel") if k in sv.g_blocks]
    return {"n_x": n, "n_g": m, "jac_nnz": int(J.nnz),
            "wp_row_nnz_max": int(max(wp)) if wp else 0,
            "L_nnz": int(lu.L.nnz), "flops": float((cc ** 2).sum())}


def measure(n_waypoints: int, solve: bool = False) -> dict:
    """Both variants at one size (builds, fill, optionally the solve)."""
    from planner.nlp import get_solver, solve_nlp
    from planner.refine import _nlp_input

    dense, span, tau_wp, T, P, gram = first_stage(n_waypoints)
    out = {"waypoints": n_waypoints}
    for name, pr in (("dense", dense), ("span", span)):
        sv, _ = get_solver(pr.structure, 0, 500, 1e-6)
        row = kkt_fill(sv)
        if solve:
            inp = _nlp_input(pr, sv, P, T, tau_wp, "min_time", False, gram)
            t0 = time.process_time()
            res = solve_nlp(sv, inp)
            row.update(solve_cpu_s=round(time.process_time() - t0, 3),
                       iterations=res["iterations"], status=res["status"], f=res["f"])
        out[name] = row
    out["flops_ratio"] = out["dense"]["flops"] / out["span"]["flops"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.kkt_fill", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="8,16,32,64", help="comma-separated waypoint counts")
    ap.add_argument("--solve", action="store_true", help="also solve each variant")
    ap.add_argument("--out", default=None, help="JSON file of the results")
    a = ap.parse_args(argv)
    rows = [measure(int(s), a.solve) for s in a.sizes.split(",")]
    for r in rows:
        line = [f"{r['waypoints']:3d} waypoints"]
        for name in ("dense", "span"):
            v = r[name]
            line.append(f"{name}: wp rows {v['wp_row_nnz_max']:4d} nz, L {v['L_nnz']:8d}, "
                        f"flops {v['flops']:.3g}"
                        + (f", {v['iterations']} it / {v['solve_cpu_s']:.1f} s" if a.solve
                           else ""))
        line.append(f"flops dense/span {r['flops_ratio']:.1f}")
        print(" | ".join(line), flush=True)
    if len(rows) > 1:
        x = np.log([r["waypoints"] for r in rows])
        for name in ("dense", "span"):
            y = np.log([r[name]["flops"] for r in rows])
            print(f"log-log slope of the fill flops ({name}): {np.polyfit(x, y, 1)[0]:.2f}")
    if a.out:
        with open(a.out, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
