"""200 random missions through the whole pipeline: plan, write the CSV, re-check it densely.

Outside the test suite (issue 14, reliability)::

    python -m benchmarks.random_missions [--n 200] [--seed 2013] [--cap 120] [--out DIR]

The missions follow the distributions of ``tests/test_properties.py`` (random vehicle,
limits around feasibility, 2-3 waypoints in a 5 x 5 x 2 m box, min_time twice as often as
fixed_time); every odd-numbered mission also carries the reference rotor model (arm 0.17 m,
"x", torque coefficient 0.016, rotor thrust 0.125 .. 3.0 N per rotor).

Each mission runs in a worker process with a time cap (``--cap`` s of wall time; a mission
over the cap is killed and counted as ``timeout``). A returned plan is written with
:func:`slung.io.trajectory_files.write_plan`, read back, and checked

* on the written CSV rows (what a consumer of the file sees), and
* on a 1 ms grid between them, evaluated from the sidecar's exact spline,

against the sidecar's ``enforced_limits`` (the planned bounds: control reserve, default
tilt/cable limits, taut-cable tension) and the mission's physical limits, by the checks
written here (not the planner's own). A plan is "over a limit" when any value exceeds a
limit by more than ``TOL`` = 1e-3 of the limit's scale (the planner's ``check_tol``
promise); violations of any size are counted separately (``strict``).

Prints one line per mission and a summary; writes ``DIR/random_missions.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import tempfile
import time

import numpy as np

__all__ = ["random_mission_dict", "check_plan_files", "main"]

#: Relative tolerance of "over a limit" (of each limit's scale), the planner's check_tol.
TOL = 1e-3
ROTORS = {"arm_length": 0.17, "rotor_layout": "x", "torque_coefficient": 0.016}
#: Typed failures: rejected at validation (e.g. four 3 N rotors cannot lift a heavy random
#: vehicle), infeasible, solver failure.
_TYPED = ("MissionError", "InfeasibleError", "SolverError")
ROTOR_LIMITS = {"rotor_thrust_min": 0.125, "rotor_thrust_max": 3.0}


def random_mission_dict(seed: int, rotors: bool) -> dict:
    """One random mission as a dict (the ranges of ``tests/test_properties.missions``)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform
    mQ, mL, l, Jxy = u(0.3, 1.5), u(0.05, 0.5), u(0.5, 1.5), u(1e-3, 1e-2)
    g = 9.81
    hover = (mQ + mL) * g
    limits = {"thrust_min": hover * u(0.0, 0.4), "thrust_max": hover * u(1.05, 3.0),
              "control_reserve": u(0.0, 0.2),
              "tension_min": float(rng.choice([0.0, 0.2 * mL * g]))}
    if rng.random() < 0.5:
        limits["max_tilt_deg"] = u(30.0, 75.0)
    if rng.random() < 0.5:
        limits["max_body_rate"] = u(5.0, 20.0)
    n = int(rng.integers(2, 4))
    pts = [[0.0, 0.0, 0.0]]
    for _ in range(n - 1):
        step = [u(-2.5, 2.5), u(-2.5, 2.5), u(-1.0, 1.0)]
        if np.linalg.norm(step) < 0.3:
            step[0] += 0.5
        pts.append([p + s for p, s in zip(pts[-1], step)])
    mode = ["min_time", "min_time", "fixed_time"][int(rng.integers(0, 3))]
    objective = {"mode": mode}
    if mode == "fixed_time":
        objective["duration"] = u(2.0, 6.0)
    vehicle = {"quad_mass": mQ, "load_mass": mL, "cable_length": l,
               "inertia": [Jxy, Jxy, 1.7 * Jxy], "gravity": g}
    if rotors:
        vehicle.update(ROTORS)
        limits.update(ROTOR_LIMITS)
    return {"vehicle": vehicle, "limits": limits, "objective": objective,
            "waypoints": [{"position": p} for p in pts]}


def _violations(s: dict, side: dict) -> dict:
    """``{limit: worst relative violation}`` (>0 = over) of samples ``s`` (independent checks)."""
    enf = side["enforced_limits"]
    lim = side["limits"]
    veh = side["vehicle"]
    f = np.asarray(s["f"])
    span = float(enf["thrust_upper"])
    out = {"thrust_upper": float(np.max(f - enf["thrust_upper"]) / span),
           "thrust_lower": float(np.max(enf["thrust_lower"] - f) / span),
           "thrust_max (physical)": float(np.max(f - lim["thrust_max"]) / span),
           "thrust_min (physical)": float(np.max(lim["thrust_min"] - f) / span)}
    weight = veh["load_mass"] * veh["gravity"]
    ten = np.asarray(s["tension"])
    out["tension_min"] = float(np.max(enf["tension_min"] - ten) / weight)
    out["taut"] = float(np.max(-ten) / weight) if np.any(ten <= 0) else -1.0
    R, q = np.asarray(s["R"]), np.asarray(s["q"])
    if "max_tilt_deg" in enf:
        out["tilt"] = float(np.max(math.cos(math.radians(enf["max_tilt_deg"])) - R[:, 2, 2]))
    if "max_cable_angle_deg" in enf:
        out["cable_angle"] = float(np.max(math.cos(math.radians(enf["max_cable_angle_deg"]))
                                          + q[:, 2]))
    if "max_body_rate" in enf:
        w = np.linalg.norm(np.asarray(s["Omega"]), axis=1)
        out["body_rate"] = float(np.max(w - enf["max_body_rate"]) / enf["max_body_rate"])
    if "max_load_speed" in enf:
        v = np.linalg.norm(np.asarray(s["vL"]), axis=1)
        out["load_speed"] = float(np.max(v - enf["max_load_speed"]) / enf["max_load_speed"])
    if "rotor_upper" in enf:
        fi = np.column_stack([np.asarray(s[f"rotor_{i}"]) for i in range(1, 5)])
        rs = float(lim["rotor_thrust_max"])
        out["rotor_upper"] = float(np.max(fi - enf["rotor_upper"]) / rs)
        out["rotor_lower"] = float(np.max(enf["rotor_lower"] - fi) / rs)
        out["rotor_max (physical)"] = float(np.max(fi - lim["rotor_thrust_max"]) / rs)
        out["rotor_min (physical)"] = float(np.max(lim["rotor_thrust_min"] - fi) / rs)
    return out


def check_plan_files(csv_path: str, dt: float = 1e-3) -> dict:
    """Worst violations on the CSV rows and on a ``dt`` grid of the sidecar's spline."""
    from planner.trajectory import FlatTrajectory
    from slung.io.trajectory_files import read_trajectory_files

    tf = read_trajectory_files(csv_path)
    rows = _violations(tf.samples, tf.sidecar)
    traj = FlatTrajectory.from_dict(tf.sidecar["trajectory"])
    T = traj.duration
    t = np.linspace(0.0, T, max(int(math.ceil(T / dt)), 1) + 1)
    dense = _violations(traj.sample(t, tf.vehicle), tf.sidecar)
    return {"rows": rows, "dense": dense, "n_rows": int(tf.t.size), "n_dense": int(t.size)}


def _run_one(idx: int, seed: int, out_dir: str) -> dict:
    from dynamics.errors import InfeasibleError, MissionError, SlungError, SolverError
    from planner.api import plan
    from slung.io.mission_toml import mission_from_dict
    from slung.io.trajectory_files import write_plan

    rotors = idx % 2 == 1
    d = random_mission_dict(seed, rotors)
    rec = {"index": idx, "seed": seed, "rotors": rotors, "mode": d["objective"]["mode"],
           "n_waypoints": len(d["waypoints"])}
    t0 = time.process_time()
    try:
        mission = mission_from_dict(d, name=f"random_{idx}")
        res = plan(mission)
    except (InfeasibleError, SolverError, MissionError) as exc:
        rec.update(outcome=type(exc).__name__, message=" ".join(str(exc).split())[:200])
        rec["cpu_s"] = time.process_time() - t0
        return rec
    except SlungError as exc:
        rec.update(outcome=f"other {type(exc).__name__}", message=str(exc)[:200])
        return rec
    rec["cpu_s"] = time.process_time() - t0
    path = os.path.join(out_dir, f"random_{idx}.csv")
    write_plan(res, path)
    chk = check_plan_files(path)
    os.unlink(path)
    os.unlink(os.path.splitext(path)[0] + ".json")
    worst_rows = max(chk["rows"].values())
    worst_dense = max(chk["dense"].values())
    worst = max(worst_rows, worst_dense)
    which = max({**{f"rows:{k}": v for k, v in chk["rows"].items()},
                 **{f"dense:{k}": v for k, v in chk["dense"].items()}}.items(),
                key=lambda kv: kv[1])
    rec.update(outcome="written", duration=res.duration, worst=worst, worst_rows=worst_rows,
               worst_dense=worst_dense, worst_limit=which[0], n_rows=chk["n_rows"],
               over=bool(worst > TOL), strict=bool(worst > 0.0))
    return rec


def _worker(tasks, results, out_dir):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    while True:
        item = tasks.get()
        if item is None:
            return
        idx, seed = item
        try:
            rec = _run_one(idx, seed, out_dir)
        except BaseException as exc:  # noqa: BLE001 - recorded, not hidden
            rec = {"index": idx, "seed": seed, "outcome": f"crash {type(exc).__name__}",
                   "message": " ".join(str(exc).split())[:200]}
        results.put(rec)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.random_missions",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2013)
    ap.add_argument("--cap", type=float, default=120.0, help="wall-time cap per mission, s")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    out_dir = args.out or tempfile.mkdtemp(prefix="slung-random-")
    os.makedirs(out_dir, exist_ok=True)
    ctx = mp.get_context("fork")
    records = []

    def start():
        tq, rq = ctx.Queue(), ctx.Queue()
        p = ctx.Process(target=_worker, args=(tq, rq, out_dir), daemon=True)
        p.start()
        return p, tq, rq

    proc, tq, rq = start()
    t_all = time.perf_counter()
    for i in range(args.n):
        seed = args.seed * 1000 + i
        tq.put((i, seed))
        try:
            rec = rq.get(timeout=args.cap)
        except Exception:  # queue.Empty: over the cap
            proc.kill()
            proc.join()
            rec = {"index": i, "seed": seed, "rotors": i % 2 == 1, "outcome": "timeout"}
            proc, tq, rq = start()
        records.append(rec)
        extra = (f"worst {rec['worst']:.2e} ({rec['worst_limit']})"
                 if rec["outcome"] == "written" else rec.get("message", ""))
        print(f"{i:3d} rotors={int(bool(rec.get('rotors')))} {rec.get('mode', ''):10s} "
              f"{rec['outcome']:18s} {extra}", flush=True)
    tq.put(None)
    proc.join(timeout=10)
    written = [r for r in records if r["outcome"] == "written"]
    summary = {
        "missions": len(records),
        "written": len(written),
        "typed_failures": sum(r["outcome"] in _TYPED for r in records),
        "mission_rejected": sum(r["outcome"] == "MissionError" for r in records),
        "infeasible": sum(r["outcome"] == "InfeasibleError" for r in records),
        "solver_error": sum(r["outcome"] == "SolverError" for r in records),
        "timeouts": sum(r["outcome"] == "timeout" for r in records),
        "other": sum(r["outcome"] not in ("written", "timeout", *_TYPED) for r in records),
        "written_over_limit": sum(r["over"] for r in written),
        "written_any_violation": sum(r["strict"] for r in written),
        "worst_written": max((r["worst"] for r in written), default=None),
        "with_rotors": {"missions": sum(bool(r.get("rotors")) for r in records),
                        "written": sum(bool(r.get("rotors")) for r in written),
                        "over_limit": sum(bool(r.get("rotors")) and r["over"]
                                          for r in written)},
        "wall_s": time.perf_counter() - t_all, "tolerance": TOL, "cap_s": args.cap,
    }
    with open(os.path.join(out_dir, "random_missions.json"), "w", encoding="utf-8") as fh:
        json.dump({"summary": summary, "records": records}, fh, indent=2)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
