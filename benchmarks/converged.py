"""Flat planner against a *converged* full-state collocation reference (issue 12).

The collocated min-time duration keeps dropping as the mesh is refined (bang-bang-like arcs:
``rest_to_rest`` 2.035 s at 12 intervals per segment, 1.706 s at 96), so comparing against
collocation on its default mesh flatters the flat planner. Here the reference is collocation
refined by doubling the intervals per waypoint segment (12, 24, 48, ...; each level
warm-started from the previous one) until the duration changes by less than
``rel_tol`` (0.2 %) between two levels (:func:`converged_level`); a level cap and a CPU-time
cap stop it, and the report then says "not converged".

Both planners see the same limits: :func:`planner.constraints.resolve_limits` with the same
:class:`planner.options.PlanOptions` (the mission's ``[planner]`` table on the defaults); the
collocation builds its path rows from the same limits table (:mod:`planner.limits`, rotor rows
``f_i = A^-1 (f, M)`` included when the mission has a rotor model and ``rotor_thrust_max``).
Every time is process CPU time (``time.process_time``) measured in this one process: the
machine is shared, and CPU time is what other load does not inflate.

Run ``python -m benchmarks.converged --help`` (see ``benchmarks/README.md``).
"""

from __future__ import annotations

import math
import time
from typing import Callable, Optional

from dynamics.errors import InfeasibleError, InvalidInputError, SolverError

from .run import _clear_flat_cache, dense_violation, loglog_slope

__all__ = ["REL_TOL", "START_INTERVALS", "MAX_INTERVALS", "converged_level", "mission_variant",
           "reference_missions", "flat_run", "converged_collocation", "compare_mission",
           "scaling_series", "series_fit"]

#: Relative change of the duration between two mesh levels below which collocation counts as
#: converged (issue 12: 0.2 %).
REL_TOL = 0.002
#: Intervals per waypoint segment of the first level (the collocation default).
START_INTERVALS = 12
#: Largest mesh ``CollocationOptions`` accepts (intervals per segment).
MAX_INTERVALS = 400

#: The flat methods compared (name -> ``PlanOptions`` changes): the default (free passage
#: times, planner.passage), the square-root-of-distance allocation of earlier versions, and
#: the per-segment NLP.
FLAT_METHODS = {"flat_default": {}, "flat_fixed": {"allocation": "fixed"},
                "flat_free": {"free_durations": 1}}

#: Mission names of the comparison (``zigzag_N`` = :func:`benchmarks.cases.scaling_mission`).
MISSIONS = ("rest_to_rest", "waypoints_3d", "zigzag_4", "zigzag_8")

# rotor model and per-rotor limits of the bundled examples (slung/io/missions/*.toml), put on
# the zig-zag missions for their "rotors" variant
_ROTOR_VEHICLE = {"arm_length": 0.17, "rotor_layout": "x", "torque_coefficient": 0.016}
_ROTOR_LIMITS = {"rotor_thrust_min": 0.125, "rotor_thrust_max": 3.0}


def _log(progress: Optional[Callable[[str], None]], msg: str) -> None:
    if progress is not None:
        progress(msg)


def converged_level(durations, rel_tol: float = REL_TOL) -> Optional[int]:
    """The stopping rule: first level whose duration changed by less than ``rel_tol``.

    Parameters
    ----------
    durations : sequence of float
        Duration (s) of each mesh level, coarsest first (NaN for a failed level).
    rel_tol : float
        Relative change ``|T_k - T_{k-1}| / T_{k-1}`` that counts as converged.

    Returns
    -------
    int or None
        The smallest ``k >= 1`` with both durations finite and the change ``< rel_tol``
        (``T_k`` is then the reference), or None when no pair of levels qualifies.
    """
    if not (isinstance(rel_tol, (int, float)) and 0 < rel_tol < 1):
        raise InvalidInputError(f"rel_tol must be in (0, 1), got {rel_tol!r}")
    d = [float(x) for x in durations]
    for k in range(1, len(d)):
        a, b = d[k - 1], d[k]
        if math.isfinite(a) and math.isfinite(b) and a > 0 and abs(b - a) / a < rel_tol:
            return k
    return None


def mission_variant(mission, rotors: bool):
    """``mission`` with (``rotors=True``) or without the rotor rows (spec "Rotor model").

    Without: ``rotor_thrust_min``/``rotor_thrust_max`` removed (the rotor model may stay; no
    rotor row is enforced without ``rotor_thrust_max``). With: a mission that has no rotor
    limits gets the bundled examples' rotor model and limits (0.125..3 N per rotor).
    """
    from planner.mission import mission_from_dict, mission_to_dict

    d = mission_to_dict(mission)
    d.pop("name", None)
    lim = d.setdefault("limits", {})
    if rotors:
        if lim.get("rotor_thrust_max") is None:
            d["vehicle"].update(_ROTOR_VEHICLE)
            lim.update(_ROTOR_LIMITS)
    else:
        lim.pop("rotor_thrust_min", None)
        lim.pop("rotor_thrust_max", None)
    suffix = "rotors" if rotors else "norotors"
    return mission_from_dict(d, name=f"{mission.name}_{suffix}")


def _base_mission(name: str):
    from slung.io.examples import load_example

    from .cases import scaling_mission

    if name.startswith("zigzag_"):
        try:
            n = int(name.split("_", 1)[1])
        except ValueError:
            raise InvalidInputError(f"zig-zag mission name must be zigzag_N, got {name!r}") \
                from None
        return scaling_mission(n)
    if name not in ("rest_to_rest", "waypoints_3d", "fixed_time", "obstacle", "aggressive"):
        raise InvalidInputError(f"unknown mission {name!r}; allowed: the bundled examples "
                                "or zigzag_N")
    return load_example(name)


def reference_missions(names=MISSIONS, rotors=(False, True)) -> list:
    """``[(label, mission)]``: every named mission in every rotor variant (min_time only)."""
    out = []
    for name in names:
        base = _base_mission(name)
        if base.objective.mode != "min_time":
            raise InvalidInputError(f"mission {name!r} is not min_time")
        for r in rotors:
            out.append((f"{name}/{'rotors' if r else 'no rotors'}", mission_variant(base, r)))
    return out


def _plan_options(mission, changes: dict):
    from planner.options import PlanOptions

    extra = dict(getattr(mission, "planner_options", None) or {})
    return PlanOptions().replace(**{**extra, **changes})


def flat_run(mission, changes: dict, cpu_cap: float, *, cold: bool = True) -> dict:
    """One :func:`planner.api.plan` call, stopped after ``cpu_cap`` CPU seconds.

    The cap is checked at every Ipopt iteration (the progress callback asks the running solve
    to stop, :class:`planner.interrupt.StopRequest`); set-up and dense checks between solves
    are not interrupted. ``cold`` clears the flat planner's solver cache first (the CPU time
    then includes building the NLPs, as collocation does on every call).

    Returns
    -------
    dict
        ``status`` ("ok", "cpu cap" or the solver's status), ``duration_s``, ``cpu_s``,
        ``wall_s``, ``iterations``, ``max_violation`` (:func:`benchmarks.run.dense_violation`).
    """
    from planner.api import plan
    from planner.interrupt import StopRequest

    popts = _plan_options(mission, changes)
    if cold:
        _clear_flat_cache()
    hit = {"cap": False}
    c0, w0 = time.process_time(), time.perf_counter()

    def watch(_it, _obj, _inf):
        if not hit["cap"] and time.process_time() - c0 > cpu_cap:
            hit["cap"] = True
            StopRequest.request()

    row = {"method_options": dict(changes), "cpu_cap_s": float(cpu_cap)}
    try:
        res = plan(mission, popts, progress=watch)
    except KeyboardInterrupt:
        if not hit["cap"]:
            raise
        res, row["status"], row["message"] = None, "cpu cap", f"stopped after {cpu_cap:g} s CPU"
    except (SolverError, InfeasibleError) as exc:
        res, row["status"] = None, str(getattr(exc, "status", None) or type(exc).__name__)
        row["message"] = str(exc).splitlines()[0]
    row["cpu_s"] = time.process_time() - c0
    row["wall_s"] = time.perf_counter() - w0
    if res is None:
        row.update(duration_s=math.nan, iterations=math.nan, max_violation=math.nan)
        return row
    viol, worst = dense_violation(res, mission)
    row.update(status="ok", message=res.message, duration_s=float(res.duration),
               iterations=int(res.stats.get("iterations", 0)), max_violation=viol,
               worst_constraint=worst, strategy=str(res.stats.get("strategy", "")))
    return row


def converged_collocation(mission, *, start: int = START_INTERVALS, max_levels: int = 5,
                          rel_tol: float = REL_TOL, cpu_cap: float = 900.0,
                          progress=None) -> dict:
    """Collocation refined (intervals per segment doubled) until the duration settles.

    Level ``k`` solves :func:`planner.collocation.plan_collocation` on ``start * 2**k``
    uniform intervals per segment without its own refinement, warm-started from level
    ``k - 1``; each level's Ipopt gets the CPU time left of ``cpu_cap``. The loop stops at the
    first level that :func:`converged_level` accepts, at ``max_levels`` levels, at the
    largest allowed mesh, when the CPU cap is reached or when a level fails.

    Each level's own dense check runs with ``check_tol = 0.05`` (so coarse levels still give
    a duration); the benchmark's dense check (:func:`benchmarks.run.dense_violation`, the one
    used for the flat plans) is recorded per level: a reference is valid when its level's
    ``max_violation <= 1e-3``.

    Returns
    -------
    dict
        ``levels`` (per level: intervals, status, duration_s, cpu_s, wall_s, iterations,
        max_violation), ``converged`` (bool), ``stop_reason``, ``duration_s`` (the
        converged level's duration, else the finest successful level's), ``cpu_s`` (all
        levels), ``change`` (relative change at the last pair of successful levels).
    """
    from planner.collocation import CollocationOptions, plan_collocation

    popts = _plan_options(mission, {})
    levels, guess, n = [], None, int(start)
    c0 = time.process_time()
    stop, conv = "level cap", None
    for _k in range(int(max_levels)):
        if n > MAX_INTERVALS:
            stop = f"mesh cap ({MAX_INTERVALS} intervals per segment)"
            break
        left = cpu_cap - (time.process_time() - c0)
        if left <= 1.0:
            stop = f"cpu cap ({cpu_cap:g} s)"
            break
        copts = CollocationOptions(intervals_per_segment=n, max_refinements=0, check_tol=0.05,
                                   max_cpu_time=left)
        lc, lw = time.process_time(), time.perf_counter()
        lev = {"intervals_per_segment": n}
        try:
            res = plan_collocation(mission, copts, plan_options=popts, initial_guess=guess)
        except (SolverError, InfeasibleError) as exc:
            res = None
            lev["status"] = str(getattr(exc, "status", None) or type(exc).__name__)
            lev["message"] = str(exc).splitlines()[0]
            lev["iterations"] = (getattr(exc, "stats", None) or {}).get("iterations", math.nan)
        lev["cpu_s"], lev["wall_s"] = time.process_time() - lc, time.perf_counter() - lw
        if res is None:
            lev.update(duration_s=math.nan, max_violation=math.nan)
            levels.append(lev)
            capped = lev["status"] in ("Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")
            stop = f"cpu cap ({cpu_cap:g} s)" if capped else f"level failed ({lev['status']})"
            _log(progress, f"[converged] {mission.name} collocation n = {n}: {stop}")
            break
        viol, worst = dense_violation(res, mission)
        lev.update(status="ok", duration_s=float(res.duration),
                   iterations=int(res.stats["iterations"]), max_violation=viol,
                   worst_constraint=worst, n_variables=int(res.stats["n_variables"]))
        levels.append(lev)
        _log(progress, f"[converged] {mission.name} collocation n = {n}: T = "
                       f"{res.duration:.4f} s, {lev['cpu_s']:.1f} s CPU, {lev['iterations']} it")
        conv = converged_level([lv["duration_s"] for lv in levels], rel_tol)
        if conv is not None:
            stop = f"converged (change < {100 * rel_tol:g} %)"
            break
        guess, n = res, 2 * n
    ok = [lv for lv in levels if lv["status"] == "ok"]
    ref = levels[conv] if conv is not None else (ok[-1] if ok else None)
    change = (abs(ok[-1]["duration_s"] - ok[-2]["duration_s"]) / ok[-2]["duration_s"]
              if len(ok) >= 2 else math.nan)
    return {"levels": levels, "converged": conv is not None, "stop_reason": stop,
            "duration_s": ref["duration_s"] if ref else math.nan,
            "reference_intervals": ref["intervals_per_segment"] if ref else None,
            "reference_max_violation": ref["max_violation"] if ref else math.nan,
            "cpu_s": time.process_time() - c0, "change": change, "rel_tol": rel_tol}


def _gap(t_flat: float, t_ref: float) -> float:
    """Relative duration gap ``(T_flat - T_ref) / T_ref`` (NaN when either is missing)."""
    if not (math.isfinite(t_flat) and math.isfinite(t_ref)) or t_ref <= 0:
        return math.nan
    return (t_flat - t_ref) / t_ref


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan


def compare_mission(label: str, mission, *, flat_cap: float = 300.0, colloc_cap: float = 900.0,
                    max_levels: int = 5, rel_tol: float = REL_TOL,
                    methods=tuple(FLAT_METHODS), progress=None) -> dict:
    """Both flat methods and the converged collocation on one mission, with gaps and ratios.

    ``gap`` is ``(T_flat - T_ref) / T_ref``; ``cpu_ratio`` is the collocation's CPU time
    (all levels) over the flat call's (cold solver cache), both in this process.
    """
    row = {"label": label, "mission": mission.name, "n_waypoints": len(mission.waypoints),
           "rotor_rows": mission.limits.rotor_thrust_max is not None, "flat": {}}
    for m in methods:
        if m not in FLAT_METHODS:
            raise InvalidInputError(f"unknown flat method {m!r}; allowed: "
                                    f"{', '.join(FLAT_METHODS)}")
        r = flat_run(mission, FLAT_METHODS[m], flat_cap)
        row["flat"][m] = r
        _log(progress, f"[converged] {label} {m}: {r['status']}, T = {r['duration_s']:.4f} s, "
                       f"{r['cpu_s']:.1f} s CPU")
    col = converged_collocation(mission, max_levels=max_levels, rel_tol=rel_tol,
                                cpu_cap=colloc_cap, progress=progress)
    row["collocation"] = col
    for r in row["flat"].values():
        r["gap"] = _gap(r["duration_s"], col["duration_s"])
        r["cpu_ratio"] = _ratio(col["cpu_s"], r["cpu_s"]) if r["status"] == "ok" else math.nan
    return row


def scaling_series(sizes=(2, 4, 8, 16, 32, 64), *, flat_cap: float = 300.0,
                   colloc_cap: float = 120.0, methods=tuple(FLAT_METHODS), collocation=True,
                   progress=None, on_row=None) -> dict:
    """Flat solve CPU time on the zig-zag series, log-log slopes, capped collocation.

    Per size: every flat method (cold cache, capped at ``flat_cap`` CPU s; after a method hits
    its cap the larger sizes are skipped for it) and, while it finishes, collocation on its
    default mesh with its own refinement (``CollocationOptions(max_cpu_time=colloc_cap)``;
    not the converged reference, which is out of reach beyond a few waypoints). The slope is
    the least-squares fit of log CPU s against log n over the sizes that finished; a capped
    or skipped size is excluded, so the slope is then a lower bound (``complete`` False).
    """
    from planner.collocation import CollocationOptions, plan_collocation

    from .cases import scaling_mission

    rows, stopped = [], {m: None for m in methods}
    stopped["collocation"] = None if collocation else "not run"
    for n in sizes:
        mission = scaling_mission(int(n))
        row = {"n_waypoints": int(n), "flat": {}}
        for m in methods:
            if stopped[m] is not None:
                row["flat"][m] = {"status": "skipped", "message": stopped[m]}
                continue
            r = flat_run(mission, FLAT_METHODS[m], flat_cap)
            row["flat"][m] = r
            _log(progress, f"[scaling] {n} wp {m}: {r['status']}, T = {r['duration_s']:.4f} s, "
                           f"{r['cpu_s']:.1f} s CPU")
            if r["status"] != "ok":
                stopped[m] = f"{n} waypoints: {r['status']}"
        if stopped["collocation"] is None:
            c0 = time.process_time()
            try:
                res = plan_collocation(mission, CollocationOptions(max_cpu_time=colloc_cap))
                c = {"status": "ok", "duration_s": float(res.duration),
                     "iterations": int(res.stats["iterations"])}
            except (SolverError, InfeasibleError) as exc:
                c = {"status": str(getattr(exc, "status", None) or type(exc).__name__),
                     "duration_s": math.nan, "message": str(exc).splitlines()[0]}
                stopped["collocation"] = f"{n} waypoints: {c['status']}"
            c["cpu_s"] = time.process_time() - c0
            _log(progress, f"[scaling] {n} wp collocation: {c['status']}, {c['cpu_s']:.1f} s CPU")
        else:
            c = {"status": "skipped", "message": stopped["collocation"]}
        row["collocation"] = c
        rows.append(row)
        if on_row is not None:
            on_row(rows)
    return {"rows": rows, "fit": series_fit(rows, methods), "flat_cap_s": flat_cap,
            "colloc_cap_s": colloc_cap if collocation else None}


def series_fit(rows, methods=tuple(FLAT_METHODS)) -> dict:
    """Per method (and ``collocation``): log-log slope of CPU s against waypoints.

    Least squares over the sizes whose run finished (``status == "ok"``); ``complete`` is
    False when a size of ``rows`` is missing (capped, failed or skipped), the slope is then a
    lower bound of the series' slope.
    """
    fit = {}
    for m in list(methods) + ["collocation"]:
        def get(r, m=m):
            return (r["flat"].get(m) if m != "collocation" else r.get("collocation")) or {}
        pts = [(r["n_waypoints"], get(r)["cpu_s"]) for r in rows
               if get(r).get("status") == "ok"]
        fit[m] = {"slope": loglog_slope([p[0] for p in pts], [p[1] for p in pts]),
                  "sizes": [p[0] for p in pts], "complete": len(pts) == len(rows)}
    return fit
