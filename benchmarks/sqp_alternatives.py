"""Other CasADi solvers on the flat NLP of a one-segment ``min_time`` move (branch h-sqp).

``python -m benchmarks.sqp_alternatives [--rotors yes,no] [--variants NAME,...]`` plans the
``rest_to_rest`` example (with the rotor rows: ``yes``, without: ``no``,
:func:`benchmarks.converged.mission_variant`), takes the NLP of its first solve exactly as
:func:`planner.nlp._build` assembled it (same ``x``, ``p``, ``f``, ``g``, bounds, start and
the compiled Jacobian ``jac_g``; the exact-Hessian variants use the same structure with
``hessian="exact"``, i.e. :class:`planner.sample_hessian.SampleHessian`) and solves it again
with each variant, in this one process. One JSON line per variant: process CPU of the solve
(``time.process_time``), iterations, status, the duration ``T0 / s``, its relative difference
to Ipopt's, the largest bound violation of ``g`` and whether the plan passes the dense check
(:func:`planner.checked._checked`). Results: ``docs/mintime.md``, section "h-sqp".
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["capture", "VARIANTS", "run"]

_NLPSOL_BASE = {"print_time": False, "calc_lam_p": False, "no_nlp_grad": True,
                "error_on_fail": False}
_SQP_PRINT = {"print_header": False, "print_iteration": False, "print_status": False}
_QPOASES = {"qpsol": "qpoases", "qpsol_options": {"printLevel": "none", "error_on_fail": False}}
_DAQP = {"qpsol": "daqp", "qpsol_options": {"error_on_fail": False}}

#: name -> (plugin, Hessian ("lbfgs": the L-BFGS structure, "exact": SampleHessian,
#: "exact-clip": SampleHessian symmetrised and eigenvalue-clipped at 1e-6 in numpy), options)
VARIANTS = {
    "ipopt/lbfgs": ("ipopt", "lbfgs", {}),
    "ipopt/exact": ("ipopt", "exact", {}),
    # Ipopt's own timing table on stdout (not in the default list)
    "ipopt/lbfgs/timing": ("ipopt", "lbfgs", {"ipopt": {"print_level": 5,
                                                        "print_timing_statistics": "yes"}}),
    "ipopt/lbfgs/spral": ("ipopt", "lbfgs", {"ipopt": {"linear_solver": "spral"}}),
    "ipopt/lbfgs/history3": ("ipopt", "lbfgs", {"ipopt": {"limited_memory_max_history": 3}}),
    "ipopt/lbfgs/history20": ("ipopt", "lbfgs",
                              {"ipopt": {"limited_memory_max_history": 20}}),
    "ipopt/lbfgs/monotone": ("ipopt", "lbfgs", {"ipopt": {"mu_strategy": "monotone"}}),
    "ipopt/lbfgs/monotone/mu0=1e-3": ("ipopt", "lbfgs", {"ipopt": {"mu_strategy": "monotone",
                                                                   "mu_init": 1e-3}}),
    "ipopt/lbfgs/probing": ("ipopt", "lbfgs", {"ipopt": {"mu_oracle": "probing"}}),
    "ipopt/lbfgs/loqo": ("ipopt", "lbfgs", {"ipopt": {"mu_oracle": "loqo"}}),
    "sqp/bfgs/daqp/default": ("sqpmethod", "lbfgs", dict(_DAQP, max_iter=300)),
    "sqp/bfgs/daqp/elastic": ("sqpmethod", "lbfgs", dict(_DAQP, max_iter=300, elastic_mode=True)),
    "sqp/bfgs/daqp": ("sqpmethod", "lbfgs", dict(_DAQP, max_iter_ls=30, max_iter=300)),
    "sqp/bfgs/qpoases": ("sqpmethod", "lbfgs", dict(_QPOASES, max_iter_ls=30, max_iter=100)),
    "sqp/bfgs/qpoases/soc": ("sqpmethod", "lbfgs", dict(_QPOASES, max_iter_ls=30, max_iter=40,
                                                        second_order_corrections=True)),
    "sqp/exact/eigen-clip/qpoases": ("sqpmethod", "exact",
                                     dict(_QPOASES, convexify_strategy="eigen-clip",
                                          max_iter_ls=20, max_iter=40)),
    "sqp/exact/regularize/daqp": ("sqpmethod", "exact",
                                  dict(_DAQP, convexify_strategy="regularize", max_iter_ls=20,
                                       max_iter=40)),
    "sqp/exact-clip/qpoases": ("sqpmethod", "exact-clip",
                               dict(_QPOASES, max_iter_ls=20, max_iter=40)),
    "sqp/exact-clip/daqp": ("sqpmethod", "exact-clip", dict(_DAQP, max_iter_ls=20, max_iter=40)),
    "feasiblesqp/bfgs/qpoases": ("feasiblesqpmethod", "lbfgs", dict(_QPOASES, max_iter=100)),
    # rows and objective scaled as Ipopt's gradient-based scaling does (at the start)
    "sqp/bfgs/qpoases/scaled": ("sqpmethod", "lbfgs",
                                dict(_QPOASES, max_iter_ls=30, max_iter=100, scale=True)),
    "sqp/exact-clip/qpoases/scaled": ("sqpmethod", "exact-clip",
                                      dict(_QPOASES, max_iter_ls=20, max_iter=40, scale=True)),
    "sqp/bfgs/daqp/scaled": ("sqpmethod", "lbfgs",
                             dict(_DAQP, max_iter_ls=30, max_iter=300, scale=True)),
}


def capture(mission):
    """Plan ``mission`` once (cold) recording the first NLP solve: ``(plan result, record)``.

    ``record``: ``solver`` (the ``_Solver``), ``input`` (its ``NLPInput``), ``res``
    (Ipopt's result), ``problem``/``opts`` (what went to ``nlpsol``), ``prob`` and ``tau_wp``
    (for the dense check).
    """
    import copy

    import planner.nlp as nlp
    import planner.refine as refine
    from planner.api import plan

    from .run import _clear_flat_cache

    built, solves, checked = {}, [], []
    orig_ipopt, orig_solve, orig_checked = nlp.ipopt_solver, nlp.solve_nlp, refine._checked

    def cap_ipopt(name, problem, opts):
        s = orig_ipopt(name, problem, opts)
        built[id(s)] = (problem, opts)
        return s

    def cap_solve(sv, inp, *a, **k):
        res = orig_solve(sv, inp, *a, **k)
        solves.append((sv, copy.deepcopy(inp), res))
        return res

    def cap_checked(pr, P, T, tau_wp, cy):
        checked.append((pr, np.array(tau_wp)))
        return orig_checked(pr, P, T, tau_wp, cy)

    nlp.ipopt_solver, refine.solve_nlp, refine._checked = cap_ipopt, cap_solve, cap_checked
    try:
        _clear_flat_cache()
        r = plan(mission)
    finally:
        nlp.ipopt_solver, refine.solve_nlp, refine._checked = orig_ipopt, orig_solve, orig_checked
    sv, inp, res = solves[0]
    problem, opts = built[id(sv.solver)]
    return r, {"solver": sv, "input": inp, "res": res, "problem": problem, "opts": opts,
               "prob": checked[0][0], "tau_wp": checked[0][1], "built": built}


def _exact_solver(rec):
    """The same NLP with ``hessian="exact"`` (built on first use; its problem and options)."""
    import planner.nlp as nlp

    if "exact" not in rec:
        orig = nlp.ipopt_solver
        got = {}

        def cap(name, problem, opts):
            s = orig(name, problem, opts)
            got["v"] = (problem, opts)
            return s

        nlp.ipopt_solver = cap
        try:
            st = dataclasses.replace(rec["solver"].structure, hessian="exact")
            sv, _ = nlp.get_solver(st, 0, 500, 1e-6)
        finally:
            nlp.ipopt_solver = orig
        rec["exact"] = (sv, *got["v"])
    return rec["exact"]


class _ClippedHessian(ca.Callback):
    """The full Lagrangian Hessian with its eigenvalues clipped at ``margin`` (numpy)."""

    def __init__(self, hfun, margin=1e-6):
        ca.Callback.__init__(self)
        self.hfun, self.margin = hfun, margin
        self.construct("clipped_hess", {})

    def get_n_in(self):
        return 4

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return self.hfun.sparsity_in(i)

    def get_sparsity_out(self, i):
        n = self.hfun.size1_out(0)
        return ca.Sparsity.dense(n, n)

    def eval(self, arg):
        H = np.array(self.hfun(*arg))
        w, V = np.linalg.eigh(0.5 * (H + H.T))
        return [ca.DM((V * np.maximum(w, self.margin)) @ V.T)]


def _full_hessian(hess_triu, clip: bool, keep: list):
    """``hess_lag`` for sqpmethod (it wants the full symmetric matrix, Ipopt's is triu)."""
    syms = [ca.MX.sym(nm, hess_triu.sparsity_in(i))
            for i, nm in enumerate(["x", "p", "lam_f", "lam_g"])]
    Ht = hess_triu(*syms)
    H = Ht + Ht.T - ca.diag(ca.diag(Ht))
    if clip:
        cb = _ClippedHessian(ca.Function("hess_full", syms, [ca.densify(H)]))
        keep.append(cb)
        H = cb(*syms)
    return ca.Function("nlp_hess_l", syms, [H], ["x", "p", "lam_f", "lam_g"],
                       ["hess_gamma_x_x"])


def run(rec, name: str) -> dict:
    """Solve the captured NLP with variant ``name`` of :data:`VARIANTS`."""
    from planner.checked import _checked, margins_ok
    from planner.nlp import pack_params, split_x

    plugin, hess, over = VARIANTS[name]
    sv, problem, opts = rec["solver"], rec["problem"], rec["opts"]
    if hess != "lbfgs":
        sv, problem, opts = _exact_solver(rec)
    inp = rec["input"]
    x, p, f, g = problem["x"], problem["p"], problem["f"], problem["g"]
    gj, Jg = opts["jac_g"](x, p)
    over = dict(over)
    lbg, ubg = inp.lbg, inp.ubg
    if over.pop("scale", False):
        # Ipopt's gradient-based scaling: rows (and f) whose gradient's max-norm at the start
        # exceeds 100 are scaled down to 100
        pnum = pack_params(sv, inp)
        Jn = np.abs(np.array(ca.Function("j", [x, p], [Jg])(inp.x0, pnum)))
        gf = np.abs(np.array(ca.Function("gf", [x, p], [ca.gradient(f, x)])(inp.x0, pnum)))
        dg = np.minimum(1.0, 100.0 / np.maximum(Jn.max(axis=1), 1e-300))
        df = float(min(1.0, 100.0 / max(gf.max(), 1e-300)))
        f, g, gj, Jg = df * f, ca.DM(dg) * g, ca.DM(dg) * gj, ca.diag(ca.DM(dg)) @ Jg
        lbg, ubg = dg * lbg, dg * ubg
        if hess != "lbfgs":
            h0 = opts["hess_lag"]
            syms = [ca.MX.sym(nm, h0.sparsity_in(i))
                    for i, nm in enumerate(["x", "p", "lam_f", "lam_g"])]
            opts = dict(opts, hess_lag=ca.Function(
                "hs", syms, [h0(syms[0], syms[1], df * syms[2], ca.DM(dg) * syms[3])]))
    o = dict(_NLPSOL_BASE)
    keep: list = []
    if plugin == "ipopt":
        o.update({k: v for k, v in opts.items()
                  if k not in ("iteration_callback", "iteration_callback_ignore_errors")})
        o["ipopt"] = dict(opts["ipopt"], **over.get("ipopt", {}))
    else:
        o.update(_SQP_PRINT)
        o.update({k: v for k, v in over.items()})
        if plugin == "sqpmethod":
            o["jac_fg"] = ca.Function("nlp_jac_fg", [x, p], [f, ca.gradient(f, x), gj, Jg],
                                      ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
        else:
            o["jac_g"] = ca.Function("nlp_jac_g", [x, p], [Jg], ["x", "p"], ["jac_g_x"])
        if hess == "lbfgs":
            o["hessian_approximation"] = "limited-memory"
        else:
            o["hessian_approximation"] = "exact"
            o["hess_lag"] = _full_hessian(opts["hess_lag"], hess == "exact-clip", keep)
    out = {"variant": name}
    try:
        S = ca.nlpsol("alt", plugin, {"x": x, "p": p, "f": f, "g": g}, o)
        c0 = time.process_time()
        sol = S(x0=inp.x0, p=pack_params(sv, inp), lbx=inp.lbx, ubx=inp.ubx, lbg=lbg, ubg=ubg)
        cpu = time.process_time() - c0
    except RuntimeError as exc:
        return dict(out, status="error: " + str(exc).strip().splitlines()[-1][:160])
    per_call = {}
    try:
        st = S.stats()
        status, iters = str(st.get("return_status")), st.get("iter_count")
        for k in ("QP", "nlp_hess_l", "nlp_jac_fg", "nlp_jac_g", "nlp_g"):
            n = st.get(f"n_call_{k}", 0)
            if n:
                per_call[k] = f"{n} x {1e3 * st[f't_proc_{k}'] / n:.1f} ms"
    except RuntimeError:                 # sqpmethod after an internal failure
        status, iters = "no stats (internal failure)", None
    xs = np.array(sol["x"]).ravel()
    gs = np.array(opts["jac_g"](xs, pack_params(sv, inp))[0]).ravel()     # unscaled rows
    T = inp.T0 / xs[sv.structure.i_s]
    T_ref = inp.T0 / rec["res"]["x"][sv.structure.i_s]
    viol = float(max(0.0, np.max(inp.lbg - gs), np.max(gs - inp.ubg)))
    dense = None
    if np.all(np.isfinite(xs)) and T > 0:
        P, cy, s = split_x(sv.structure, xs)
        pr = rec["prob"]
        _, margins = _checked(pr, P, inp.T0 / s, rec["tau_wp"], cy)
        dense = margins_ok(margins, pr.opts.check_tol)
    return dict(out, status=status, iterations=iters, cpu_s=round(cpu, 3),
                duration_s=round(float(T), 6), rel_diff=float(f"{(T - T_ref) / T_ref:.2e}"),
                max_violation=float(f"{viol:.2e}"), dense_check=dense, calls=per_call)


def main(argv=None) -> int:
    from slung.io.examples import load_example

    from .converged import mission_variant

    ap = argparse.ArgumentParser(prog="python -m benchmarks.sqp_alternatives",
                                 description=__doc__)
    ap.add_argument("--rotors", default="yes,no")
    ap.add_argument("--variants", default=",".join(k for k in VARIANTS if "timing" not in k))
    a = ap.parse_args(argv)
    for rot in a.rotors.split(","):
        m = mission_variant(load_example("rest_to_rest"), rot == "yes")
        r, rec = capture(m)
        print(json.dumps({"mission": f"rest_to_rest/rotors={rot}", "plan_duration_s":
                          round(float(r.duration), 6), "n_x": rec["solver"].n_x,
                          "n_g": rec["solver"].n_g, "plan_iterations": r.stats["iterations"]}),
              flush=True)
        for name in a.variants.split(","):
            print(json.dumps(run(rec, name)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
