"""Long fixed-time missions (issue 14): wall time and peak RSS of planning + writing the CSV.

Each mission is planned and written in a FRESH process (so the peak RSS is that mission's
alone), measured with ``/usr/bin/time -v`` when available (else ``resource.getrusage``)::

    python -m benchmarks.long_missions [--durations 60,600,3600] [--out DIR] [--cli]

The missions: a few waypoints spread over a distance that grows with the duration (a slow
survey-like flight at about 0.3 m/s average), ``fixed_time``, the reference vehicle with its
rotor model. ``--one SECONDS OUT.csv`` plans and writes one mission in this process (what the
child processes run). Prints a table: duration, rows, CSV size, wall s, CPU s, peak RSS MB.
Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

__all__ = ["long_mission_dict", "main"]


def long_mission_dict(duration: float, n_waypoints: int = 4) -> dict:
    """A ``fixed_time`` mission of ``duration`` s through ``n_waypoints`` waypoints.

    The waypoints zig-zag along x over 0.3 m per second of flight (so the speed stays
    moderate at any duration) and rise 0.5 m; the vehicle is the reference one with the
    rotor model of the bundled examples.
    """
    length = 0.3 * float(duration)
    pts = []
    for i in range(n_waypoints):
        s = i / (n_waypoints - 1)
        pts.append([length * s, (0.0 if i in (0, n_waypoints - 1) else (-1.0) ** i * 2.0),
                    0.5 * s])
    return {
        "vehicle": {"quad_mass": 0.5, "load_mass": 0.087, "cable_length": 1.0,
                    "inertia": [0.00232, 0.00232, 0.004], "arm_length": 0.17,
                    "rotor_layout": "x", "torque_coefficient": 0.016},
        "limits": {"thrust_min": 0.5, "thrust_max": 12.0, "rotor_thrust_min": 0.125,
                   "rotor_thrust_max": 3.0, "tension_min": 0.0, "control_reserve": 0.1,
                   "max_body_rate": 12.0},
        "objective": {"mode": "fixed_time", "duration": float(duration)},
        "waypoints": [{"position": p} for p in pts],
    }


def _one(duration: float, out: str) -> dict:
    """Plan and write one mission in this process; returns the measured figures."""
    import resource

    from planner.api import plan
    from slung.io.mission_toml import mission_from_dict
    from slung.io.trajectory_files import write_plan

    mission = mission_from_dict(long_mission_dict(duration), name=f"long_{duration:g}s")
    c0, t0 = time.process_time(), time.perf_counter()
    res = plan(mission)
    t_plan, c_plan = time.perf_counter() - t0, time.process_time() - c0
    write_plan(res, out)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    with open(out, "rb") as fh:
        rows = sum(1 for _ in fh) - 1
    return {"duration": duration, "rows": rows, "csv_mb": os.path.getsize(out) / 1e6,
            "plan_wall_s": t_plan, "plan_cpu_s": c_plan, "wall_s": wall, "cpu_s": cpu,
            "iterations": res.stats["iterations"],
            "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def _child(duration: float, out: str, timeout: float) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.long_missions", "--one", str(duration), out]
    timev = shutil.which("time") or ("/usr/bin/time" if os.path.exists("/usr/bin/time")
                                     else None)
    if timev:
        cmd = [timev, "-v"] + cmd
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"duration": duration, "error": f"timeout after {timeout:g} s"}
    wall = time.perf_counter() - t0
    rec: dict = {"duration": duration, "process_wall_s": wall}
    for line in p.stdout.splitlines():
        if line.startswith("{"):
            rec.update(json.loads(line))
    for line in p.stderr.splitlines():
        line = line.strip()
        if line.startswith("Maximum resident set size (kbytes):"):
            rec["peak_rss_mb"] = int(line.split(":")[1]) / 1024
        elif line.startswith("User time (seconds):"):
            rec["user_s"] = float(line.split(":")[1])
        elif line.startswith("System time (seconds):"):
            rec["sys_s"] = float(line.split(":")[1])
    if p.returncode != 0:
        tail = [ln for ln in p.stderr.splitlines() if ln.strip() and "\t" not in ln[:1]]
        rec["error"] = f"exit {p.returncode}: " + (tail[-1] if tail else "")
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.long_missions",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="60,600,3600",
                    help="comma-separated mission durations, s (default 60,600,3600)")
    ap.add_argument("--out", default=None, help="directory of the CSVs (default: a temp dir)")
    ap.add_argument("--timeout", type=float, default=900.0, help="per mission, s")
    ap.add_argument("--one", nargs=2, metavar=("SECONDS", "OUT.csv"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(_one(float(args.one[0]), args.one[1])), flush=True)
        return 0
    out_dir = args.out or tempfile.mkdtemp(prefix="slung-long-")
    os.makedirs(out_dir, exist_ok=True)
    rows = []
    print(f"{'duration s':>10} {'rows':>9} {'CSV MB':>8} {'plan s':>8} {'wall s':>8} "
          f"{'CPU s':>8} {'peak RSS MB':>12}")
    for d in (float(v) for v in args.durations.split(",")):
        rec = _child(d, os.path.join(out_dir, f"long_{d:g}.csv"), args.timeout)
        rows.append(rec)
        if "error" in rec:
            print(f"{d:>10g}  {rec['error']}  (peak RSS {rec.get('peak_rss_mb', float('nan')):.0f}"
                  " MB)", flush=True)
            continue
        cpu = rec.get("user_s", rec["cpu_s"]) + rec.get("sys_s", 0.0)
        print(f"{d:>10g} {rec['rows']:>9d} {rec['csv_mb']:>8.1f} {rec['plan_wall_s']:>8.2f} "
              f"{rec['process_wall_s']:>8.2f} {cpu:>8.2f} "
              f"{rec.get('peak_rss_mb', rec['ru_maxrss_mb']):>12.0f}", flush=True)
    with open(os.path.join(out_dir, "long_missions.json"), "w", encoding="utf-8") as fh:
        json.dump(rows, fh, indent=2)
    print(f"(files in {out_dir})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
