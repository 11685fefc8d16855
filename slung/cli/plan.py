"""``slung plan`` and ``slung examples``: plan a mission, write OUT.csv + OUT.json."""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

from dynamics.errors import InvalidInputError, SolverError

from .common import (
    EXIT_OK,
    EXIT_VERIFY_FAILED,
    UsageError,
    error,
    exit_on_interrupt,
    info,
    one_line,
    progress_printer,
)
from .sweep import add_cluster_arguments


def _output_paths(out: str) -> tuple[str, str]:
    if not out.lower().endswith(".csv"):
        raise InvalidInputError(f"output file {out!r} must end in .csv (the sidecar is written "
                                "next to it as .json)")
    directory = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(directory):
        raise InvalidInputError(f"output directory {directory} does not exist")
    if not os.access(directory, os.W_OK):
        raise InvalidInputError(f"output directory {directory} is not writable")
    if os.path.isdir(out):
        raise InvalidInputError(f"output {out} is a directory")
    return out, os.path.splitext(out)[0] + ".json"


def _examples() -> list[tuple[str, str]]:
    """(name, description) of every built-in example; the description is the first
    comment line of its TOML."""
    from slung.io import examples

    out = []
    for name in examples.list_examples():
        desc = ""
        for line in examples.example_text(name).splitlines():
            if line.startswith("#"):
                desc = one_line(line.lstrip("#"))
                break
            if line.strip():
                break
        out.append((str(name), desc))
    return out


def _check_example(name: str) -> None:
    names = [n for n, _ in _examples()]
    if name not in names:
        import difflib
        close = difflib.get_close_matches(name, names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise InvalidInputError(f"unknown example {name!r}{hint}; available: {', '.join(names)}")


def _print_examples() -> int:
    for name, desc in _examples():
        print(f"{name:<24} {desc}".rstrip())
    return EXIT_OK


def _write_plot(result: Any, mission: Any, csv_path: str) -> str:
    """Save :func:`slung.viz.plan_figure` next to the CSV as PNG (atomically)."""
    import matplotlib
    matplotlib.use("Agg")  # the CLI never opens a window
    import matplotlib.pyplot as plt

    from slung.io.atomic import write_atomically
    from slung.viz import plan_figure

    png = os.path.splitext(csv_path)[0] + ".png"
    fig = plan_figure(result.samples(), result.sidecar(), obstacles=list(mission.obstacles))
    try:
        write_atomically(png, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    finally:
        plt.close(fig)
    return png


def _plan_options(mission: Any) -> Any:
    """PlanOptions from the mission's ``[planner]`` table (errors name the table)."""
    from slung.sweep.plans import plan_options

    return plan_options(mission)


def _batch_jobs(args: argparse.Namespace) -> tuple[list[dict], list[tuple[int, str, int]]]:
    """(jobs, failures (position, label, exit code)) of ``slung plan ... --out-dir``."""
    from slung.io.mission_toml import load_mission

    jobs, failures, stems = [], [], {}
    sources = [("example", args.example)] if args.example is not None else \
        [("file", m) for m in args.mission]
    for pos, (kind, src) in enumerate(sources):
        stem = src if kind == "example" else os.path.splitext(os.path.basename(src))[0]
        if stem in stems:
            raise InvalidInputError(f"{src} and {stems[stem]} would both write "
                                    f"{os.path.join(args.out_dir, stem)}.csv")
        stems[stem] = src
        try:
            if kind == "example":
                _check_example(src)
                from slung.io.examples import load_example
                mission = load_example(src)
            else:
                mission = load_mission(src)
            _plan_options(mission)
        except InvalidInputError as exc:
            error(exc)
            failures.append((pos, src, 3))
            continue
        jobs.append({"position": pos, "label": src, "mission": mission, "stem": stem,
                     "method": args.method, "plot": bool(args.plot),
                     "verify": bool(args.verify)})
    return jobs, failures


def _plan_batch(args: argparse.Namespace) -> int:
    """``slung plan A.toml B.toml ... --out-dir DIR``: every mission on Dask."""
    from slung.sweep.plans import plan_missions

    out_dir = args.out_dir
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InvalidInputError(f"--out-dir {out_dir} is not a directory")
    parent = os.path.dirname(os.path.abspath(out_dir))
    if not os.path.isdir(out_dir) and not os.path.isdir(parent):
        raise InvalidInputError(f"--out-dir: directory {parent} does not exist")
    jobs, failures = _batch_jobs(args)
    if jobs:
        os.makedirs(out_dir, exist_ok=True)
        if not os.access(out_dir, os.W_OK):
            raise InvalidInputError(f"--out-dir {out_dir} is not writable")
    total = len(jobs) + len(failures)

    def report(outcome: dict, written: list[str]) -> None:
        job = jobs[outcome["index"]]
        if outcome["verify_text"] and not args.quiet:
            print(outcome["verify_text"])
        if outcome["code"]:
            error(f"{job['label']}: {outcome['error']}")
            failures.append((job["position"], job["label"], outcome["code"]))
        if outcome["summary"] and not args.quiet:
            print(f"{job['mission'].name}: {outcome['summary']}"
                  + (f"; wrote {', '.join(written)}" if written else ""), flush=True)

    if jobs and not args.quiet:
        info(f"planning {len(jobs)} mission(s) on Dask"
             + (f" ({len(failures)} invalid)" if failures else ""))
    plan_missions(jobs, out_dir, scheduler=args.scheduler, workers=args.workers, report=report)
    if failures:
        failures.sort()
        if not args.quiet:
            info(f"{total - len(failures)}/{total} mission(s) planned; failed: "
                 + ", ".join(label for _, label, _ in failures))
        return failures[0][2]
    return EXIT_OK


def _summary(result: Any, mission: Any, files: list[str], wall: float) -> list[str]:
    import numpy as np

    # extremes chunk by chunk: a long mission's samples are not held in memory
    n, f_lo, f_hi, ten_lo, r_lo, r_hi, rotors = 0, np.inf, -np.inf, np.inf, np.inf, -np.inf, False
    for s in result.iter_samples():
        f = np.asarray(s["f"])
        n += f.size
        f_lo, f_hi = min(f_lo, f.min()), max(f_hi, f.max())
        ten_lo = min(ten_lo, np.asarray(s["tension"]).min())
        if "rotor_1" in s:
            rotors = True
            fi = np.column_stack([np.asarray(s[f"rotor_{i}"]) for i in range(1, 5)])
            r_lo, r_hi = min(r_lo, fi.min()), max(r_hi, fi.max())
    side = result.sidecar()
    solver = side.get("solver", {}) if isinstance(side, dict) else {}
    lim = mission.limits
    lines = [
        f"mission      {mission.name} ({mission.objective.mode})",
        f"duration     {float(result.duration):.4f} s ({n} samples)",
        f"thrust       {f_lo:.4g} .. {f_hi:.4g} N (limits {lim.thrust_min:g} .. "
        f"{lim.thrust_max:g} N; planned bounds {lim.thrust_lower:.4g} .. "
        f"{lim.thrust_upper:.4g} N)",
        f"min tension  {ten_lo:.4g} N (limit {lim.tension_min:g} N)",
    ]
    if rotors:
        rng = (f" (limits {lim.rotor_thrust_min:g} .. {lim.rotor_thrust_max:g} N; planned "
               f"bounds {lim.rotor_lower:.4g} .. {lim.rotor_upper:.4g} N)"
               if lim.has_rotor_limits else " (not limited)")
        lines.append(f"rotors       {r_lo:.4g} .. {r_hi:.4g} N{rng}")
    it = solver.get("iterations")
    st = solver.get("solve_time_s")
    status = solver.get("status", "")
    lines.append(f"solver       {status}" + (f", {it} iterations" if it is not None else "")
                 + (f", {st:.3f} s" if isinstance(st, (int, float)) else "")
                 + f" (wall {wall:.2f} s)")
    cands = getattr(result, "stats", {}).get("free_stage_candidates")
    if cands:                                 # [planner] free_stage_start = "both"
        lines.append(f"free stage   {result.stats['free_stage_start']} start kept ("
                     + ", ".join(f"{k} {v[0]:.4f} s" for k, v in cands.items()) + ")")
    lines.append("files        " + ", ".join(files))
    return lines


def _verify(csv_path: str, args: argparse.Namespace) -> int:
    """Run the closed-loop verification of the written trajectory (:mod:`slung.verify`)."""
    from slung.verify import verify_file

    report = verify_file(csv_path)
    if not args.quiet:
        print(report.summary().rstrip())
    if not report.success:
        error(f"verification failed: {report.message}")
        return EXIT_VERIFY_FAILED
    return EXIT_OK


class PlanCommand:
    """``slung plan``: plan a mission and write OUT.csv + OUT.json."""

    @staticmethod
    def add_parser(subparsers: Any) -> None:
        p = subparsers.add_parser(
            "plan", help="plan a trajectory for a mission and write OUT.csv + OUT.json",
            description="Plan a trajectory for MISSION.toml (or a built-in --example) and write "
                        "it as OUT.csv with the sidecar OUT.json (shared/spec/interfaces.md).")
        src = p.add_mutually_exclusive_group()
        src.add_argument("mission", nargs="*", default=[], metavar="MISSION.toml",
                         help="mission file (see the spec for the format); several with "
                              "--out-dir")
        src.add_argument("--example", metavar="NAME",
                         help="plan a built-in example instead (see --list-examples)")
        src.add_argument("--list-examples", action="store_true",
                         help="list the built-in examples and exit")
        p.add_argument("-o", "--output", metavar="OUT.csv",
                       help="output CSV (default: <mission or example name>.csv in the current "
                            "directory); the sidecar goes to OUT.json")
        p.add_argument("-q", "--quiet", action="store_true",
                       help="no progress lines on stderr, no summary on stdout")
        p.add_argument("--plot", action="store_true",
                       help="also write OUT.png: load and quadrotor paths, thrust and tension "
                            "against the limits")
        p.add_argument("--verify", action="store_true",
                       help="then verify the trajectory in closed loop (exit 5 if it fails)")
        p.add_argument("--method", choices=("flat", "collocation"), default="flat",
                       help="flat: polynomial spline over the flat outputs (default, fast); "
                            "collocation: full-state direct collocation (eqs. 5-10) baseline")
        b = p.add_argument_group(
            "batch planning", "with --out-dir, the missions are planned in parallel on Dask "
            "(each mission's files are written when it is done; a failure is one line and "
            "writes nothing; exit code: the first failed mission's)")
        b.add_argument("--out-dir", metavar="DIR",
                       help="write DIR/<mission>.csv (+ .json, .png) for every mission")
        add_cluster_arguments(b)

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        if args.list_examples:
            return _print_examples()
        if not args.mission and args.example is None:
            raise UsageError("plan needs MISSION.toml or --example NAME")
        if args.out_dir is not None:
            if args.output is not None:
                raise UsageError("-o/--output plans one mission; with --out-dir the files are "
                                 "DIR/<mission>.csv")
            return _plan_batch(args)
        if len(args.mission) > 1:
            raise UsageError("several missions need --out-dir DIR")
        if args.scheduler is not None or args.workers is not None:
            raise UsageError("--scheduler and --workers are for batch planning (--out-dir)")
        t0 = time.perf_counter()
        from slung.io.mission_toml import load_mission
        if args.example is not None:
            _check_example(args.example)
            from slung.io.examples import load_example
            mission = load_example(args.example)
            default_out = f"{args.example}.csv"
        else:
            mission = load_mission(args.mission[0])
            default_out = os.path.splitext(os.path.basename(args.mission[0]))[0] + ".csv"
        csv_path, json_path = _output_paths(args.output or default_out)
        options = _plan_options(mission)
        if args.method == "collocation":
            from planner.collocation import plan_collocation

            def plan(mission, options, progress=None):
                return plan_collocation(mission, progress=progress, plan_options=options)
        else:
            from planner.api import plan

        if not args.quiet:
            info(f"planning {mission.name}: {len(mission.waypoints)} waypoints, "
                 f"{len(mission.obstacles)} obstacles, {mission.objective.mode}, "
                 f"method {args.method}")
        # a progress callback also when quiet: it is the Python code that lets Ctrl-C act
        progress = progress_printer() if not args.quiet else (lambda *a, **k: None)
        with exit_on_interrupt():
            result = plan(mission, options, progress=progress)
        if getattr(result, "success", True) is False:
            raise SolverError(getattr(result, "message", "planning failed"),
                              status=getattr(result, "status", None))
        from slung.io.trajectory_files import write_plan

        write_plan(result, csv_path)
        files = [csv_path, json_path]
        if args.plot:
            files.append(_write_plot(result, mission, csv_path))
        if not args.quiet:
            for line in _summary(result, mission, files, time.perf_counter() - t0):
                print(line)
        if args.verify:
            return _verify(csv_path, args)
        return EXIT_OK


class ExamplesCommand:
    """``slung examples``: list the built-in example missions."""

    @staticmethod
    def add_parser(subparsers: Any) -> None:
        subparsers.add_parser("examples", help="list the built-in example missions",
                              description="List the built-in example missions "
                                          "(use with 'slung plan --example NAME').")

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        return _print_examples()
