"""Benchmarks: flat-spline planner vs full-state collocation, simulation and flatness-map speed.

Everything runs in ONE process, so the ratios collocation/flat (and the per-waypoint scaling
slope) do not depend on the machine; absolute times are also given in units of a fixed
reference NLP solved in the same process (``machine_ref_s``).

Figures per case and method (median over the runs made):

- ``setup_cold_s``: building the NLP the first time (the flat planner's solver cache is cleared
  before its first run of every case; collocation builds its NLP on every call);
- ``solve_s``: Ipopt time (all refinement levels); ``total_s``: the whole call (wall clock);
  ``warm_total_s``: ``total_s`` minus the NLP build of that run (what the call costs with the
  solver already built: the flat planner caches its solvers, collocation rebuilds them);
  ``cpu_s``: process CPU time of the whole call (less sensitive to other load on the machine);
- ``iterations``, ``duration_s`` (the plan's duration);
- ``max_violation``: the worst relative constraint violation on a dense (5 ms) check of the
  returned trajectory with :func:`dense_violation` -- one function, used for both methods.

See ``benchmarks/README.md``.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from dynamics.errors import InfeasibleError, InvalidInputError, SolverError

from .cases import SCALING_SIZES, STANDARD_CASES, Case, scaling_cases, standard_cases

__all__ = ["BenchOptions", "MethodFigures", "run_benchmarks", "dense_violation", "sim_speed",
           "flatness_throughput", "machine_reference", "loglog_slope", "write_outputs",
           "markdown_report"]

METHODS = ("flat", "collocation")
_TIMEOUT_STATUSES = ("Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")


@dataclass(frozen=True)
class BenchOptions:
    """What to run (validated).

    Parameters
    ----------
    repeats : int
        Runs per case and method (>= 1); the median is reported. Default 3.
    quick : bool
        Smaller run: scaling sizes up to 8, 1 s of simulation, fewer flatness samples.
    cases : tuple of str
        Standard cases to run (names of ``STANDARD_CASES``); default all.
    sizes : tuple of int
        Waypoint counts of the scaling series; default ``SCALING_SIZES`` (quick: up to 8).
    colloc_time_limit : float
        Ipopt ``max_cpu_time`` (s, CPU time) of every collocation call, default 60.
    colloc_single_run_after : float
        A case whose first run takes longer than this (s) is not repeated (either method).
    sim_seconds : float
        Simulated time (s) of the closed-loop simulation benchmark, default 5 (quick 1).
    flatness_samples : int
        Batch size of the vectorised flatness-map benchmark, default 20000 (quick 2000).
    flat_free_durations : bool
        Plan with ``PlanOptions(free_durations=1)`` (per-segment durations), default False.
    """

    repeats: int = 3
    quick: bool = False
    cases: tuple = tuple(STANDARD_CASES)
    sizes: Optional[tuple] = None
    colloc_time_limit: float = 60.0
    colloc_single_run_after: float = 20.0
    sim_seconds: Optional[float] = None
    flatness_samples: Optional[int] = None
    flat_free_durations: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.repeats, bool) or not isinstance(self.repeats, int) or not (
                1 <= self.repeats <= 50):
            raise InvalidInputError(f"repeats must be an integer in 1..50, got {self.repeats!r}")
        if not isinstance(self.quick, bool):
            raise InvalidInputError(f"quick must be True or False, got {self.quick!r}")
        cases = tuple(self.cases)
        for c in cases:
            if c not in STANDARD_CASES:
                raise InvalidInputError(
                    f"unknown benchmark case {c!r}; allowed: {', '.join(STANDARD_CASES)}")
        object.__setattr__(self, "cases", cases)
        sizes = self.sizes
        if sizes is None:
            sizes = tuple(s for s in SCALING_SIZES if s <= 8) if self.quick else SCALING_SIZES
        sizes = tuple(sizes)
        for s in sizes:
            if isinstance(s, bool) or not isinstance(s, int) or not 2 <= s <= 200:
                raise InvalidInputError(f"scaling sizes must be integers in 2..200, got {s!r}")
        object.__setattr__(self, "sizes", sizes)
        for name in ("colloc_time_limit", "colloc_single_run_after"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise InvalidInputError(f"{name} must be > 0 s, got {v!r}")
        sim = self.sim_seconds if self.sim_seconds is not None else (1.0 if self.quick else 5.0)
        if isinstance(sim, bool) or not isinstance(sim, (int, float)) or not 0 < sim <= 600:
            raise InvalidInputError(f"sim_seconds must be in (0, 600], got {sim!r}")
        object.__setattr__(self, "sim_seconds", float(sim))
        nf = self.flatness_samples if self.flatness_samples is not None else (
            2000 if self.quick else 20000)
        if isinstance(nf, bool) or not isinstance(nf, int) or not 1 <= nf <= 10 ** 7:
            raise InvalidInputError(f"flatness_samples must be in 1..1e7, got {nf!r}")
        object.__setattr__(self, "flatness_samples", nf)


@dataclass
class MethodFigures:
    """Figures of one method on one case (medians over ``runs``)."""

    method: str
    runs: int = 0
    successes: int = 0
    status: str = ""
    message: str = ""
    setup_cold_s: float = math.nan
    setup_s: float = math.nan
    solve_s: float = math.nan
    total_s: float = math.nan
    cpu_s: float = math.nan
    iterations: float = math.nan
    duration_s: float = math.nan
    max_violation: float = math.nan
    worst_constraint: str = ""
    timed_out: bool = False
    warm_total_s: float = math.nan
    per_run: list = field(default_factory=list)


def _log(progress: Optional[Callable[[str], None]], msg: str) -> None:
    if progress is not None:
        progress(msg)


def dense_violation(result, mission, dt: float = 0.005) -> tuple[float, str]:
    """Worst relative constraint violation of a planned trajectory on a uniform ``dt`` grid.

    The same check for both methods: ``result.sample(t)`` (exact flatness-map evaluation for
    the flat planner, the collocation polynomials for the baseline) fed to
    :func:`planner.constraints.check_samples` with the limits of
    :func:`planner.constraints.resolve_limits` (default ``PlanOptions``: the same default
    safety limits for both).

    Returns
    -------
    (amount, constraint) : (float, str)
        ``amount >= 0`` (0 when every constraint holds) relative to the limit's scale.
    """
    from planner.constraints import check_samples, resolve_limits, worst_of
    from planner.options import PlanOptions

    n = max(int(math.ceil(result.duration / dt)), 1)
    t = np.linspace(0.0, result.duration, n + 1)
    s = dict(result.sample(t))
    s.setdefault("t", t)
    w = worst_of(check_samples(s, resolve_limits(mission, PlanOptions())))
    return float(w["amount"]), str(w["constraint"])


def _clear_flat_cache() -> None:
    """Forget the flat planner's built solvers so the next run measures a cold set-up."""
    try:
        from planner import nlp
    except ImportError:  # pragma: no cover
        return
    cache = getattr(nlp, "_SOLVERS", None)
    if isinstance(cache, dict):
        cache.clear()
    # the compiled per-sample Functions: reloaded from the disk cache (as a new process
    # does), and rebuilt under the SLUNG_NATIVE policy in force
    from planner import sample_functions
    sample_functions._compiled.cache_clear()


def _run_once(method: str, mission, opts: BenchOptions) -> dict:
    """One planner call; never raises for solver failures (they are recorded)."""
    if method == "flat":
        from planner.api import PlanOptions, plan

        popts = None
        if opts.flat_free_durations:
            extra = dict(getattr(mission, "planner_options", None) or {})
            popts = PlanOptions().replace(**extra, free_durations=1)

        def call():
            return plan(mission, popts)
    else:
        from planner.collocation import CollocationOptions, plan_collocation

        # a CPU limit only: on a shared machine a wall limit stops a run that other load slows
        copts = CollocationOptions(max_cpu_time=opts.colloc_time_limit)

        def call():
            return plan_collocation(mission, copts)
    c0, w0 = time.process_time(), time.perf_counter()
    try:
        res = call()
        err = None
    except (SolverError, InfeasibleError) as exc:
        res, err = None, exc
    except Exception as exc:  # a planner bug must not abort the other cases: record it
        res, err = None, exc
        exc.status = f"error ({type(exc).__name__})"
    total, cpu = time.perf_counter() - w0, time.process_time() - c0
    if res is not None:
        st = res.stats
        viol, worst = dense_violation(res, mission)
        return {"ok": True, "status": res.status, "message": res.message,
                "setup_s": float(st.get("setup_time_s", 0.0)),
                "solve_s": float(st.get("solve_time_s", math.nan)),
                "iterations": int(st.get("iterations", 0)), "duration_s": float(res.duration),
                "max_violation": viol, "worst_constraint": worst, "total_s": total,
                "cpu_s": cpu}
    st = getattr(err, "stats", None) or {}
    return {"ok": False, "status": str(getattr(err, "status", None) or type(err).__name__),
            "message": str(err).splitlines()[0] if str(err) else type(err).__name__,
            "setup_s": float(st.get("setup_time_s", math.nan)),
            "solve_s": float(st.get("solve_time_s", math.nan)),
            "iterations": int(st["iterations"]) if "iterations" in st else math.nan,
            "duration_s": math.nan, "max_violation": math.nan, "worst_constraint": "",
            "total_s": total, "cpu_s": cpu}


def _median(values) -> float:
    v = [x for x in values if isinstance(x, (int, float)) and math.isfinite(x)]
    return float(statistics.median(v)) if v else math.nan


def run_method(method: str, case: Case, opts: BenchOptions, progress=None) -> MethodFigures:
    """Run ``method`` on ``case`` ``opts.repeats`` times (see :class:`MethodFigures`)."""
    if method not in METHODS:
        raise InvalidInputError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    fig = MethodFigures(method=method)
    for k in range(opts.repeats):
        if method == "flat" and k == 0:
            _clear_flat_cache()
        r = _run_once(method, case.mission, opts)
        fig.per_run.append(r)
        _log(progress, f"[bench] {case.name:<14s} {method:<11s} run {k + 1}/{opts.repeats}: "
                       f"{r['status']}, {r['total_s']:.3f} s, {_fmt(r['iterations'], '.0f')} it"
                       + (f", T = {r['duration_s']:.4f} s" if r["ok"] else ""))
        if r["status"] in _TIMEOUT_STATUSES:
            fig.timed_out = True
            break
        if r["total_s"] > opts.colloc_single_run_after:
            break
    runs = fig.per_run
    ok = [r for r in runs if r["ok"]]
    fig.runs, fig.successes = len(runs), len(ok)
    fig.status, fig.message = runs[-1]["status"], runs[-1]["message"]
    fig.setup_cold_s = runs[0]["setup_s"]
    use = ok if ok else runs
    for key in ("setup_s", "solve_s", "total_s", "cpu_s", "iterations", "duration_s",
                "max_violation"):
        setattr(fig, key, _median(r[key] for r in use))
    fig.warm_total_s = _median(r["total_s"] - r["setup_s"] for r in use)
    if ok:
        fig.worst_constraint = ok[-1]["worst_constraint"]
    return fig


def _ratio(a: float, b: float) -> float:
    if not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
        return math.nan
    return a / b


def compare_case(case: Case, opts: BenchOptions, methods=METHODS, progress=None) -> dict:
    """Both methods on one case, with the ratios collocation/flat."""
    figs = {m: run_method(m, case, opts, progress) for m in methods}
    out = {"name": case.name, "description": case.description, "group": case.group,
           "n_waypoints": case.n_waypoints, "methods": {m: asdict(f) for m, f in figs.items()}}
    if "flat" in figs and "collocation" in figs:
        f, c = figs["flat"], figs["collocation"]
        out["ratio_collocation_over_flat"] = {
            k: _ratio(getattr(c, k), getattr(f, k))
            for k in ("setup_cold_s", "solve_s", "total_s", "warm_total_s", "cpu_s",
                      "iterations", "duration_s")}
    return out


def loglog_slope(x, y) -> float:
    """Least-squares slope of ``log y`` against ``log x`` (NaN with fewer than 2 finite points)."""
    pts = [(a, b) for a, b in zip(x, y, strict=True)
           if math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0]
    if len(pts) < 2:
        return math.nan
    lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(lx, ly, 1)[0])


def machine_reference(repeats: int = 3) -> float:
    """Median time (s) of a fixed reference NLP: chained Rosenbrock, n = 200, Ipopt/MUMPS.

    A machine-speed unit measured in the same process: absolute times divided by it are
    comparable across machines.
    """
    import casadi as ca

    from planner.ipopt import ipopt_solver

    n = 200
    x = ca.SX.sym("x", n)
    f = ca.sum1(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)
    g = x[1:] ** 2 + x[:-1] ** 2
    s = ipopt_solver("machine_ref", {"x": x, "f": f, "g": g},
                     {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes",
                                                     "mumps_scaling": 0}})
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        s(x0=np.full(n, -1.2), lbg=-np.inf, ubg=4.0)
        times.append(time.perf_counter() - t0)
    return float(statistics.median(times))


def sim_speed(sim_seconds: float, progress=None) -> dict:
    """Closed-loop simulation speed at 1 kHz: simulated seconds per wall-clock second.

    Tracks the paper's load circle (eq. 46, :class:`dynamics.references.CircularLoadTrajectory`,
    reference vehicle; independent of the planners) from its exact initial state with the
    geometric :class:`controllers.HybridController` (eqs. 21, 25-32, 36-38) in
    :func:`dynamics.simulate.simulate` (RK4, 1 ms steps, fused casadi fast path). Reported for
    the first call (including building the fused functions) and a second, warm call; with
    ``jit=True`` too when a C compiler is available.
    """
    from controllers import HybridController
    from dynamics.flatness import FlatnessMap
    from dynamics.params import VehicleParams
    from dynamics.references import CircularLoadTrajectory
    from dynamics.simulate import simulate
    from dynamics.state import taut_state

    params = VehicleParams.reference()
    ref = CircularLoadTrajectory(duration=float(sim_seconds))
    s0 = FlatnessMap(params).at(ref, [0.0])
    x0 = taut_state(s0["xL"][0], s0["vL"][0], s0["q"][0], s0["omega"][0], s0["R"][0],
                    s0["Omega"][0])
    out = {"dt_s": 1e-3, "simulated_s": float(sim_seconds), "controller": "HybridController",
           "reference": "CircularLoadTrajectory (eq. 46)"}
    for label, jit in (("cold", False), ("warm", False), ("jit", True)):
        ctrl = HybridController(params, ref)
        t0 = time.perf_counter()
        res = simulate(params, x0, "taut", ctrl, sim_seconds, dt=1e-3, jit=jit)
        wall = time.perf_counter() - t0
        build = float(res.stats.get("build_time", 0.0))
        out[label] = {"wall_s": wall, "build_s": build, "status": res.status,
                      "realtime_factor": sim_seconds / wall,
                      "realtime_factor_steady": (sim_seconds / (wall - build)
                                                 if wall > build else math.nan),
                      "jit": str(res.stats.get("jit", "off")),
                      "final_load_error_m": float(np.linalg.norm(
                          res.x_L[-1] - FlatnessMap(params).at(ref, [res.t[-1]])["xL"][0]))}
        _log(progress, f"[bench] simulation {label}: {sim_seconds / wall:.1f}x real time "
                       f"({wall:.2f} s wall, build {build:.2f} s, {res.status})")
    return out


def flatness_throughput(n_samples: int, progress=None) -> dict:
    """Flatness-map evaluations per second (paper Section III, ``FlatnessMap.evaluate``).

    ``vectorised``: one call with ``n_samples`` points; ``single``: ``evaluate`` with one point
    per call; ``function``: the bare casadi ``flat_map`` Function called once per point.
    The inputs are the derivatives of the paper's load circle (eq. 46) at uniform times.
    """
    from dynamics.flatness import FlatnessMap, flatness_function, params_vector
    from dynamics.params import VehicleParams
    from dynamics.references import CircularLoadTrajectory

    params = VehicleParams.reference()
    ref = CircularLoadTrajectory()
    fm = FlatnessMap(params)
    X, P = ref.flat_derivatives(np.linspace(0.0, ref.duration, n_samples))
    fm.evaluate(X[:2], P[:2])                                           # warm-up
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        fm.evaluate(X, P)
        times.append(time.perf_counter() - t0)
    vec = n_samples / statistics.median(times)
    n_single = min(n_samples, 300)
    t0 = time.perf_counter()
    for i in range(n_single):
        fm.evaluate(X[i:i + 1], P[i:i + 1])
    single = n_single / (time.perf_counter() - t0)
    F = flatness_function()
    p = params_vector(params)
    t0 = time.perf_counter()
    for i in range(n_single):
        F(X[i], P[i][None, :], p)
    bare = n_single / (time.perf_counter() - t0)
    _log(progress, f"[bench] flatness map: {vec:.3g} samples/s vectorised, {single:.3g}/s "
                   f"single-call, {bare:.3g}/s bare Function")
    return {"vectorised_samples_per_s": vec, "vectorised_batch": n_samples,
            "single_call_samples_per_s": single, "function_call_samples_per_s": bare,
            "single_calls": n_single}


def collocation_mesh_study(intervals=(12, 24, 48), time_limit: float = 120.0,
                           progress=None) -> list:
    """Collocation on ``rest_to_rest`` at fixed meshes (no refinement): min-time convergence.

    The min-time optimum has bang-bang-like arcs, so the collocated duration keeps dropping
    as the mesh is refined; the flat planner's duration is fixed by its spline space.
    """
    from planner.collocation import CollocationOptions, plan_collocation
    from slung.io.examples import load_example

    mission = load_example("rest_to_rest")
    rows = []
    for n in intervals:
        copts = CollocationOptions(intervals_per_segment=n, max_refinements=0, check_tol=0.05,
                                   max_cpu_time=time_limit, max_wall_time=time_limit)
        t0 = time.perf_counter()
        try:
            r = plan_collocation(mission, copts)
            row = {"intervals_per_segment": n, "ok": True, "status": r.status,
                   "duration_s": r.duration, "iterations": r.stats["iterations"],
                   "max_violation": r.stats["max_violation"]}
        except (SolverError, InfeasibleError) as exc:
            row = {"intervals_per_segment": n, "ok": False, "status": str(exc.status),
                   "duration_s": math.nan,
                   "iterations": (getattr(exc, "stats", None) or {}).get("iterations", 0),
                   "max_violation": math.nan}
        row["total_s"] = time.perf_counter() - t0
        rows.append(row)
        _log(progress, f"[bench] collocation mesh study n = {n}: {row['status']}, "
                       f"T = {row['duration_s']:.4f} s, {row['total_s']:.1f} s")
    return rows


def run_benchmarks(opts: Optional[BenchOptions] = None, progress=None) -> dict:
    """Run everything; returns the JSON-ready results dict (see :func:`write_outputs`)."""
    opts = BenchOptions() if opts is None else opts
    if not isinstance(opts, BenchOptions):
        raise InvalidInputError(f"opts must be a BenchOptions, got {type(opts).__name__}")
    t_start = time.perf_counter()
    import casadi

    results: dict[str, Any] = {
        "created_unix": time.time(),
        "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(opts).items()},
        "environment": {"python": platform.python_version(), "casadi": casadi.__version__,
                        "numpy": np.__version__, "machine": platform.machine(),
                        "cpu_count": os.cpu_count(),
                        "omp_num_threads": os.environ.get("OMP_NUM_THREADS")},
    }
    _log(progress, "[bench] machine reference NLP ...")
    results["machine_ref_s"] = machine_reference()
    _log(progress, f"[bench] machine reference: {results['machine_ref_s']:.4f} s")

    results["cases"] = [compare_case(c, opts, progress=progress)
                        for c in standard_cases(opts.cases)]

    scaling = []
    colloc_stopped = None
    for case in scaling_cases(opts.sizes):
        methods = ("flat",) if colloc_stopped is not None else METHODS
        row = compare_case(case, opts, methods, progress)
        if colloc_stopped is not None:
            row["collocation_skipped"] = (f"a smaller size ({colloc_stopped} waypoints) did not "
                                          f"finish within {opts.colloc_time_limit:g} s")
        elif row["methods"]["collocation"]["timed_out"] or (
                row["methods"]["collocation"]["total_s"] > opts.colloc_time_limit):
            colloc_stopped = case.n_waypoints
        scaling.append(row)
    results["scaling"] = scaling
    n = [r["n_waypoints"] for r in scaling]
    fit = {}
    for m in METHODS:
        for key in ("solve_s", "total_s", "cpu_s", "iterations"):
            ys = [r["methods"][m][key] if m in r["methods"] and r["methods"][m]["successes"]
                  else math.nan for r in scaling]
            fit[f"{m}_{key}_slope"] = loglog_slope(n, ys)
    results["scaling_fit"] = fit

    if not opts.quick:
        results["collocation_mesh_study"] = collocation_mesh_study(progress=progress)
    results["simulation"] = sim_speed(opts.sim_seconds, progress)
    results["flatness"] = flatness_throughput(opts.flatness_samples, progress)
    results["elapsed_s"] = time.perf_counter() - t_start
    return results


# -------------------------------------------------------------------------- output ---------

def _fmt(v, spec=".3g") -> str:
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def _method_row(case: dict, m: str, ref_s: float) -> str:
    f = case["methods"][m]
    status = f"{f['successes']}/{f['runs']} " + ("ok" if f["successes"] else f["status"])
    if f.get("timed_out"):
        status += " (time limit)"
    return ("| " + " | ".join([
        case["name"], m, status, _fmt(f["setup_cold_s"]), _fmt(f["solve_s"]),
        _fmt(f["total_s"]), _fmt(f["warm_total_s"]), _fmt(f["cpu_s"]),
        _fmt(f["total_s"] / ref_s if ref_s else math.nan),
        _fmt(f["iterations"], ".0f"), _fmt(f["duration_s"], ".4f"), _fmt(f["max_violation"], ".2g"),
    ]) + " |")


def markdown_report(results: dict) -> str:
    """The Markdown tables of a :func:`run_benchmarks` result."""
    ref = results["machine_ref_s"]
    lines = ["# slung benchmarks: flat-spline planner vs full-state collocation", ""]
    env = results["environment"]
    lines.append(f"Python {env['python']}, casadi {env['casadi']}, {env['cpu_count']} CPUs, "
                 f"OMP_NUM_THREADS={env['omp_num_threads']}; repeats "
                 f"{results['options']['repeats']} (median); machine reference NLP "
                 f"{ref:.4f} s (the `total/ref` column); elapsed {results['elapsed_s']:.0f} s.")
    lines.append("")
    head = ("| case | method | runs ok | setup cold s | solve s | total s | total-setup s "
            "| cpu s | total/ref | iterations | duration s | max viol |")
    sep = "|" + "---|" * 12
    for title, rows in (("Method comparison", results["cases"]),
                        ("Scaling series (min_time, |Omega| <= 12 rad/s)", results["scaling"])):
        lines += [f"## {title}", "", head, sep]
        for case in rows:
            for m in METHODS:
                if m in case["methods"]:
                    lines.append(_method_row(case, m, ref))
                elif m == "collocation" and "collocation_skipped" in case:
                    lines.append(f"| {case['name']} | collocation | skipped: "
                                 f"{case['collocation_skipped']} |" + " |" * 9)
        lines.append("")
        lines += ["Ratios collocation / flat:", "",
                  "| case | setup cold | solve | total | total-setup | cpu | iterations "
                  "| duration |",
                  "|" + "---|" * 8]
        for case in rows:
            r = case.get("ratio_collocation_over_flat")
            if r:
                lines.append("| " + " | ".join(
                    [case["name"]] + [_fmt(r[k], ".3g") for k in
                                      ("setup_cold_s", "solve_s", "total_s", "warm_total_s",
                                       "cpu_s", "iterations", "duration_s")]) + " |")
        lines.append("")
    fit = results["scaling_fit"]
    lines += ["## Scaling fit (log-log slope against the number of waypoints)", "",
              "| method | solve s | total s | cpu s | iterations |", "|---|---|---|---|---|"]
    for m in METHODS:
        lines.append("| " + " | ".join([m] + [_fmt(fit[f"{m}_{k}_slope"], ".2f") for k in
                                             ("solve_s", "total_s", "cpu_s", "iterations")])
                     + " |")
    study = results.get("collocation_mesh_study")
    if study:
        flat_r2r = next((c["methods"]["flat"]["duration_s"] for c in results["cases"]
                         if c["name"] == "rest_to_rest"), math.nan)
        lines += ["", "## Collocation mesh study (rest_to_rest min_time, no refinement)", "",
                  f"Flat planner duration: {_fmt(flat_r2r, '.4f')} s.", "",
                  "| intervals | status | duration s | duration / flat | iterations | total s |",
                  "|---|---|---|---|---|---|"]
        for r in study:
            lines.append(f"| {r['intervals_per_segment']} | {r['status']} | "
                         f"{_fmt(r['duration_s'], '.4f')} | "
                         f"{_fmt(_ratio(r['duration_s'], flat_r2r), '.3f')} | "
                         f"{_fmt(r['iterations'], '.0f')} | {_fmt(r['total_s'])} |")
    sim = results["simulation"]
    lines += ["", "## Closed-loop simulation (1 kHz RK4, HybridController, eq. 46 circle)", "",
              "| run | wall s | build s | x real time | x real time (excl. build) | jit |",
              "|---|---|---|---|---|---|"]
    for k in ("cold", "warm", "jit"):
        s = sim[k]
        lines.append(f"| {k} | {_fmt(s['wall_s'])} | {_fmt(s['build_s'])} | "
                     f"{_fmt(s['realtime_factor'])} | {_fmt(s['realtime_factor_steady'])} | "
                     f"{s['jit'].split(':')[0]} |")
    fl = results["flatness"]
    lines += ["", "## Flatness map throughput (samples per second)", "",
              "| vectorised (batch) | single call (FlatnessMap.evaluate) | bare casadi Function |",
              "|---|---|---|",
              f"| {_fmt(fl['vectorised_samples_per_s'])} ({fl['vectorised_batch']}) | "
              f"{_fmt(fl['single_call_samples_per_s'])} | "
              f"{_fmt(fl['function_call_samples_per_s'])} |", ""]
    return "\n".join(lines)


def _json_safe(obj):
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_outputs(results: dict, out_dir) -> tuple[str, str]:
    """Write ``benchmark.md`` and ``benchmark.json`` (NaN written as null) into ``out_dir``."""
    out_dir = os.fspath(out_dir)
    try:
        os.makedirs(out_dir, exist_ok=True)
        md = os.path.join(out_dir, "benchmark.md")
        js = os.path.join(out_dir, "benchmark.json")
        with open(md, "w", encoding="utf-8") as fh:
            fh.write(markdown_report(results))
        with open(js, "w", encoding="utf-8") as fh:
            json.dump(_json_safe(results), fh, indent=2, allow_nan=False)
            fh.write("\n")
    except OSError as exc:
        raise InvalidInputError(f"cannot write benchmark results to {out_dir}: "
                                f"{exc.strerror or exc}") from None
    return md, js


def stderr_progress(msg: str) -> None:
    """Progress printer used by the command line (stderr, flushed)."""
    print(msg, file=sys.stderr, flush=True)
