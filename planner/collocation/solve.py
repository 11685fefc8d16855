"""Levels, mesh refinement and the public :func:`plan_collocation` (see :mod:`planner.collocation`).

One *level* (:func:`_solve_level`) builds the NLP on a fixed mesh
(:func:`planner.collocation.transcription._build_nlp`), solves it with Ipopt and reads the
polynomials off the solution; :func:`plan_collocation` runs the pre-checks, the dense check
after every level and doubles the mesh while that check fails.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable, Optional

import numpy as np

from dynamics.errors import InfeasibleError, InvalidInputError, SolverError

from ..ipopt import ipopt_solver, pin_blas_threads
from ..nlp import ProgressCallback
from .context import _context
from .guess import _guess_from_plan, _initial_guess
from .model import I_Q, I_QUAT, I_W, NV, NX
from .options import CollocationOptions
from .result import CollocationResult
from .transcription import _NLP, _build_nlp

__all__ = ["plan_collocation"]


# ------------------------------------------------------------------ one level ----------------

def _ipopt_options(opts: CollocationOptions, spent: float,
                   spent_cpu: Optional[float] = None) -> dict:
    """Ipopt options of one level; the time limits less the time already spent.

    ``spent`` (s, wall clock) is deducted from ``max_wall_time``, ``spent_cpu`` (s, process
    CPU time; ``spent`` when omitted) from ``max_cpu_time``: on a loaded machine wall time
    runs several times faster than CPU time, so deducting it from a CPU limit would cut it.
    """
    # measured on this machine (rest-to-rest, 1.1k variables): mumps_scaling = 0 (the default
    # 77 stalls at ~1e-6 steps: 670 iterations), AMD ordering (pivot_order 0) 2-3x faster
    # than MUMPS' automatic choice on the banded collocation KKT matrix.
    ipopt = {"tol": opts.tol, "max_iter": opts.max_iter, "print_level": opts.print_level,
             "linear_solver": opts.linear_solver, "mumps_scaling": 0,
             "mumps_pivot_order": 0, "sb": "yes", "mu_strategy": "adaptive"}
    if opts.max_cpu_time is not None:
        used = spent if spent_cpu is None else spent_cpu
        ipopt["max_cpu_time"] = max(float(opts.max_cpu_time) - used, 1e-3)
    if opts.max_wall_time is not None:
        ipopt["max_wall_time"] = max(float(opts.max_wall_time) - spent, 1e-3)
    return ipopt


def _nlp_solver(nlp: _NLP, opts: CollocationOptions, spent: float, progress,
                spent_cpu: Optional[float] = None) -> tuple:
    """``(solver, callback)``: the casadi Ipopt solver of ``nlp`` and its progress callback.

    The callback (None without ``progress``) must stay referenced while the solver runs.
    """
    nlp_opts = {"ipopt": _ipopt_options(opts, spent, spent_cpu), "print_time": False,
                "expand": opts.expand, "error_on_fail": False}
    cb = None
    if progress is not None:
        cb = ProgressCallback(nlp.w.numel(), nlp.g.numel(), name="collocation_progress")
        cb.arm(progress, nlp.lbg, nlp.ubg)
        nlp_opts["iteration_callback"] = cb
        nlp_opts["iteration_callback_ignore_errors"] = True
    solver = ipopt_solver("collocation", {"x": nlp.w, "f": nlp.J, "g": nlp.g}, nlp_opts)
    return solver, cb


def _extract(nlp: _NLP, sol: dict, S: np.ndarray) -> dict:
    """Node states ``Ym`` (SI), durations ``Tseg``, mesh times, interval values, infeasibility."""
    mesh = nlp.mesh
    N, d = mesh.N, mesh.d
    wopt = np.asarray(sol["x"]).ravel()
    o = NX * (N + 1)
    Ym_v = wopt[:o].reshape((NX, N + 1), order="F") * S[:, None]
    Yc_v = wopt[o:o + NX * N * d].reshape((NX, N * d), order="F") * S[:, None]
    Tv = wopt[o + NX * N * d + NV * N:]
    mesh_t = mesh.node_times([np.sum(Tv[:s]) for s in range(mesh.n_seg)], Tv)
    values = np.empty((N, d + 1, NX))
    values[:, 0, :] = Ym_v[:, :N].T
    values[:, 1:, :] = Yc_v.T.reshape(N, d, NX)
    g_val = np.asarray(sol["g"]).ravel()
    infeas = float(np.max(np.concatenate([np.maximum(nlp.lbg - g_val, 0.0),
                                          np.maximum(g_val - nlp.ubg, 0.0)])))
    return {"nlp_infeasibility": infeas, "mesh_t": mesh_t, "values": values,
            "Ym": Ym_v, "Tseg": Tv}


def _solve_level(ctx, n: int, Tg: np.ndarray, guess, progress, spent: float = 0.0,
                 spent_cpu: Optional[float] = None) -> dict:
    """Build and solve the NLP with ``n`` intervals per segment; returns a dict of numbers.

    ``spent`` (s wall clock) and ``spent_cpu`` (s CPU; ``spent`` when omitted) are the times
    already used by earlier refinement levels: the Ipopt time limits apply to the whole
    :func:`plan_collocation` call.
    """
    t_setup0, c_setup0 = time.perf_counter(), time.process_time()
    nlp = _build_nlp(ctx, n, Tg, guess)
    spent_cpu = spent if spent_cpu is None else spent_cpu
    spent += time.perf_counter() - t_setup0
    spent_cpu += time.process_time() - c_setup0
    solver, _cb = _nlp_solver(nlp, ctx.opts, spent, progress, spent_cpu)
    setup_time = time.perf_counter() - t_setup0

    t0 = time.perf_counter()
    sol = solver(x0=nlp.w0, lbx=nlp.lbw, ubx=nlp.ubw, lbg=nlp.lbg, ubg=nlp.ubg)
    solve_time = time.perf_counter() - t0
    st = solver.stats()
    return {"status": str(st.get("return_status", "unknown")),
            "success": bool(st.get("success", False)),
            "iterations": int(st.get("iter_count", 0)), "solve_time_s": solve_time,
            "setup_time_s": setup_time, "objective": float(sol["f"]),
            "n_variables": int(nlp.w.numel()), "n_constraints": int(nlp.g.numel()),
            "intervals": nlp.mesh.N, **_extract(nlp, sol, ctx.S)}


# ------------------------------------------------------------------ the planner --------------

def _prechecks(mission, lim) -> None:
    """Necessary conditions at the start/goal: the flat planner's checks
    (:func:`planner.prechecks._prechecks`: hover thrust inside the planned thrust bounds,
    hanging tension ``m_L g >= tension_min``, a hanging end's cable clear of every obstacle).
    """
    from planner.prechecks import _prechecks as flat_prechecks

    wps = mission.waypoints
    pos = np.array([np.asarray(w.position, dtype=float).reshape(3) for w in wps])
    vel = [None if w.velocity is None else np.asarray(w.velocity, dtype=float) for w in wps]
    flat_prechecks(mission, lim, pos, vel)


def _validated_options(mission, options, progress) -> CollocationOptions:
    """The options to use; raises :class:`InvalidInputError` on a bad call."""
    from planner.mission import Mission

    if not isinstance(mission, Mission):
        raise InvalidInputError(
            f"mission must be a planner.mission.Mission, got {type(mission).__name__}")
    opts = CollocationOptions() if options is None else options
    if not isinstance(opts, CollocationOptions):
        raise InvalidInputError(
            f"options must be a CollocationOptions, got {type(opts).__name__}")
    if progress is not None and not callable(progress):
        raise InvalidInputError("progress must be callable(iteration, objective, inf_pr)")
    return opts


def _start_guess(mission, ctx, initial_guess) -> tuple:
    """Segment durations and state function of the first level (built-in or from a plan)."""
    if initial_guess is None:
        return _initial_guess(ctx)
    if not (callable(getattr(initial_guess, "sample", None))
            and len(getattr(initial_guess, "waypoint_times", ())) == len(mission.waypoints)):
        raise InvalidInputError(
            "initial_guess must be a solved plan of this mission (sample(t) and one "
            f"waypoint time per waypoint), got {type(initial_guess).__name__}")
    return _guess_from_plan(initial_guess)


def _record_level(stats: dict, out: dict, level: int, n: int, degree: int) -> None:
    """Add one level's solver numbers and the invariant errors at its nodes to ``stats``."""
    stats["iterations"] += out["iterations"]
    stats["solve_time_s"] += out["solve_time_s"]
    stats["setup_time_s"] += out["setup_time_s"]
    stats["refinements"] = level
    for k in ("objective", "n_variables", "n_constraints", "intervals", "nlp_infeasibility"):
        stats[k] = out[k]
    stats["intervals_per_segment"] = n
    stats["degree"] = degree
    Ym = out["Ym"]
    stats["max_unit_q_error"] = float(np.max(np.abs(np.linalg.norm(Ym[I_Q], axis=0) - 1)))
    stats["max_unit_quat_error"] = float(
        np.max(np.abs(np.linalg.norm(Ym[I_QUAT], axis=0) - 1)))
    stats["max_omega_dot_q"] = float(np.max(np.abs(np.einsum("ij,ij->j", Ym[I_W], Ym[I_Q]))))


def _level_result(mission, opts: CollocationOptions, out: dict, stats: dict,
                  plan_options=None) -> CollocationResult:
    """The (not yet accepted, ``success=False``) result of one level."""
    return CollocationResult(success=False, status=out["status"], message="", stats=stats,
                             duration=float(out["mesh_t"][-1]), mission=mission,
                             mesh_t=out["mesh_t"], values=out["values"], degree=opts.degree,
                             sample_dt=opts.sample_dt, limits_dict=mission.limits.to_dict(),
                             waypoint_times=tuple(float(v) for v in np.concatenate(
                                 [[0.0], np.cumsum(out["Tseg"])])),
                             plan_options=plan_options)


def _dense_check(res: CollocationResult, lim, opts: CollocationOptions, stats: dict) -> dict:
    """Worst violation of :func:`planner.constraints.check_samples` on the dense grid."""
    from planner.constraints import check_samples, worst_of

    margins = check_samples(res.samples(opts.dense_dt), lim)
    worst = worst_of(margins)
    stats["max_violation"] = float(worst["amount"])
    stats["worst_constraint"] = worst["constraint"]
    stats["dense_check_margins"] = {k: v[0] for k, v in margins.items()}
    return worst


def _raise_solve_failed(out: dict, worst: dict, stats: dict) -> None:
    """Raise for an Ipopt run that did not converge (infeasible or stopped)."""
    status, iters = out["status"], out["iterations"]
    msg = (f"collocation solve failed: Ipopt {status} after {iters} iterations "
           f"({out['solve_time_s']:.2f} s, {out['n_variables']} variables); worst "
           f"violation {worst['constraint']} {worst['amount']:.3g} at "
           f"t = {worst['time']:.3f} s")
    if status == "Infeasible_Problem_Detected":
        raise InfeasibleError(msg, status=status, worst_violation=worst)
    raise SolverError(msg, status=status, worst_violation=worst, stats=dict(stats))


def plan_collocation(mission, options: Optional[CollocationOptions] = None, *,
                     progress: Optional[Callable[[int, float, float], None]] = None,
                     plan_options=None, initial_guess=None) -> CollocationResult:
    """Plan ``mission`` by full-state direct collocation (eqs. 5-10, :mod:`planner.collocation`).

    Parameters
    ----------
    mission : planner.mission.Mission
    options : CollocationOptions, optional
    progress : callable(iteration, objective, inf_pr), optional
        Called at every Ipopt iteration (the flat planner's progress signature).
    plan_options : planner.options.PlanOptions, optional
        Source of the default safety limits and obstacle margin (the flat planner's defaults
        when omitted), so both methods enforce identical constraints.
    initial_guess : PlanResult or CollocationResult, optional
        Start from this solved plan of the same mission (its exact samples and waypoint times)
        instead of the built-in guess: e.g. polish a flat plan by full-state collocation.

    Returns
    -------
    CollocationResult
        ``success`` is True (failures raise).  When the dense check fails, the mesh is refined
        (intervals doubled, warm-started from the previous solution) up to
        ``options.max_refinements`` times; ``stats`` sums iterations and times over all levels.

    Raises
    ------
    InvalidInputError
        Bad options or mission.
    InfeasibleError
        The mission fails the pre-checks, or Ipopt detected local infeasibility.
    SolverError
        Ipopt stopped without converging (iteration/time limit, restoration failure), or the
        dense check still fails after the refinements; status, worst violation, ``stats``.
    """
    from planner.constraints import resolve_limits
    from planner.options import PlanOptions

    t_start, c_start = time.perf_counter(), time.process_time()
    pin_blas_threads()
    opts = _validated_options(mission, options, progress)
    popts = PlanOptions() if plan_options is None else plan_options
    lim = resolve_limits(mission, popts)
    _prechecks(mission, lim)
    ctx = _context(mission, opts, lim)
    Tg, guess = _start_guess(mission, ctx, initial_guess)
    n = opts.intervals_per_segment
    stats = {"method": "collocation", "iterations": 0, "solve_time_s": 0.0,
             "setup_time_s": 0.0, "refinements": 0}
    for level in range(opts.max_refinements + 1):
        out = _solve_level(ctx, n, Tg, guess, progress, time.perf_counter() - t_start,
                           time.process_time() - c_start)
        _record_level(stats, out, level, n, opts.degree)
        res = _level_result(mission, opts, out, stats, popts)
        worst = _dense_check(res, lim, opts, stats)
        if not out["success"]:
            stats["total_time_s"] = time.perf_counter() - t_start
            _raise_solve_failed(out, worst, stats)
        if worst["amount"] <= opts.check_tol:
            break
        if level == opts.max_refinements:
            stats["total_time_s"] = time.perf_counter() - t_start
            raise SolverError(
                f"collocation dense check failed: {worst['constraint']} violated by "
                f"{worst['amount']:.3g} (relative) at t = {worst['time']:.3f} s after "
                f"{level} refinements ({n} intervals per segment)", status=out["status"],
                worst_violation=worst, stats=dict(stats))
        # refine: double the mesh, warm start from this solution's polynomials
        Tg, guess, n = out["Tseg"].copy(), res.state, 2 * n
    stats["total_time_s"] = time.perf_counter() - t_start
    msg = (f"collocation {mission.objective.mode} plan of {res.duration:.4g} s "
           f"({stats['iterations']} Ipopt iterations, {stats['refinements']} refinements)")
    return replace(res, success=True, message=msg, stats=stats)
