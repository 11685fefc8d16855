"""``python -m benchmarks.converged_reference``: the converged-collocation benchmark (issue 12).

Writes ``DIR/converged.json`` (every level and run; NaN as null) and ``DIR/converged.md``
(the tables), rewritten after every mission and scaling size so a stopped run keeps what it
measured. The measurements are in :mod:`benchmarks.converged`; see ``benchmarks/README.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

# before casadi is imported: single-threaded linear algebra, as python -m benchmarks
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from dynamics.errors import InvalidInputError  # noqa: E402
from slung.cli.common import run_tool  # noqa: E402

from . import converged as cv  # noqa: E402
from .run import _fmt, _json_safe  # noqa: E402

__all__ = ["main", "markdown", "whole_command_cpu", "merge"]


def whole_command_cpu(example: str = "rest_to_rest") -> dict:
    """CPU and wall time (s) of the whole ``python -m slung plan --example NAME`` command.

    Run in a child process (interpreter start, imports, planning, writing CSV + sidecar);
    CPU time is the child's user + system time (``RUSAGE_CHILDREN``).
    """
    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "slung", "plan", "--example", example,
                               "-o", os.path.join(tmp, "plan.csv")],
                              capture_output=True, text=True, check=False)
        wall = time.perf_counter() - w0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"command": f"python -m slung plan --example {example} -o OUT.csv",
            "exit_code": proc.returncode, "cpu_s": cpu, "wall_s": wall}


def _pct(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:+.2f} %"


def _num(x, spec=".4f") -> str:
    return _fmt(x if x is not None else math.nan, spec)


def _methods_ran(flat_dicts) -> list:
    """The flat methods present in any of ``flat_dicts``, in :data:`FLAT_METHODS` order."""
    seen = set()
    for f in flat_dicts:
        seen.update(f)
    return [m for m in cv.FLAT_METHODS if m in seen]


def markdown(results: dict) -> str:
    """The tables of a results dict (missions, collocation levels, scaling series)."""
    lines = ["# Flat planner vs converged full-state collocation (issue 12)", "",
             f"CPU time (`time.process_time`), one process per part; Python "
             f"{results['environment']['python']}, casadi {results['environment']['casadi']}; "
             f"collocation refined x2 per level from {cv.START_INTERVALS} intervals per "
             f"segment until the duration changes < {100 * cv.REL_TOL:g} %.", ""]
    missions = results.get("missions") or []
    if missions:
        ran = _methods_ran(row["flat"] for row in missions)
        head = "".join(f"{m.replace('_', ' ')} T s | gap | CPU s | colloc/flat CPU | "
                       for m in ran)
        lines += ["## Missions", "",
                  "| mission | rotor rows | collocation T s (intervals, converged) | colloc "
                  "CPU s | " + head, "|" + "---|" * (4 + 4 * len(ran))]
        for row in missions:
            c = row["collocation"]
            conv = ("converged" if c["converged"] else f"NOT converged: {c['stop_reason']}")
            cells = [row["label"].split("/")[0], "yes" if row["rotor_rows"] else "no",
                     f"{_num(c['duration_s'])} ({c['reference_intervals']}, {conv})",
                     _num(c["cpu_s"], ".1f")]
            for m in ran:
                r = row["flat"].get(m)
                if r is None:
                    cells += ["-"] * 4
                    continue
                t = _num(r["duration_s"]) if r["status"] == "ok" else r["status"]
                cells += [t, _pct(r.get("gap")), _num(r["cpu_s"], ".2f"),
                          _num(r.get("cpu_ratio"), ".3g")]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", "gap = (T_flat - T_colloc) / T_colloc; colloc/flat CPU = collocation CPU "
                  "of all levels / flat CPU of the cold `plan` call.", "",
                  "### Collocation levels", "",
                  "| mission | rotor rows | intervals/segment | status | T s | change | CPU s "
                  "| iterations | max viol |", "|" + "---|" * 9]
        for row in missions:
            prev = math.nan
            for lv in row["collocation"]["levels"]:
                t = lv["duration_s"]
                ch = abs(t - prev) / prev if math.isfinite(prev) and math.isfinite(t) else None
                lines.append("| " + " | ".join([
                    row["label"].split("/")[0], "yes" if row["rotor_rows"] else "no",
                    str(lv["intervals_per_segment"]), lv["status"], _num(t),
                    _pct(ch).lstrip("+") if ch is not None else "-", _num(lv["cpu_s"], ".1f"),
                    _num(lv.get("iterations"), ".0f"), _num(lv.get("max_violation"), ".2g")])
                    + " |")
                prev = t
        lines.append("")
    wc = results.get("whole_command")
    if wc:
        lines += [f"Whole command `{wc['command']}`: {wc['cpu_s']:.2f} s CPU, "
                  f"{wc['wall_s']:.2f} s wall (exit {wc['exit_code']}).", ""]
    sc = results.get("scaling")
    if sc:
        caps = {}
        for r in sc["rows"]:
            for m, f in r["flat"].items():
                if "cpu_cap_s" in f:
                    caps.setdefault(m, set()).add(f"{f['cpu_cap_s']:g}")
        cap_text = ", ".join(f"{m} {'/'.join(sorted(v))} s" for m, v in caps.items())
        sc_ran = _methods_ran(r["flat"] for r in sc["rows"])
        lines += ["## Scaling series (zig-zag, min_time, no rotor rows)", "",
                  f"CPU caps per flat call: {cap_text}; collocation (default mesh, its own "
                  f"refinement) capped at {_num(sc.get('colloc_cap_s'), 'g')} s CPU. After a "
                  "cap the "
                  "larger sizes are skipped for that method.", "",
                  "| waypoints | " + "".join(f"{m.replace('_', ' ')} T s | CPU s | "
                                             for m in sc_ran)
                  + "collocation (12/seg) T s | CPU s |", "|" + "---|" * (3 + 2 * len(sc_ran))]
        for r in sc["rows"]:
            cells = [str(r["n_waypoints"])]
            for m in sc_ran:
                f = r["flat"].get(m, {"status": "-"})
                ok = f["status"] == "ok"
                cells += [_num(f["duration_s"]) if ok else f["status"],
                          _num(f.get("cpu_s"), ".2f") if f["status"] != "skipped" else "-"]
            c = r["collocation"]
            cells += [_num(c["duration_s"]) if c["status"] == "ok" else c["status"],
                      _num(c.get("cpu_s"), ".1f") if c["status"] != "skipped" else "-"]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", "Log-log slope of CPU s against waypoints (least squares):", ""]
        for m, f in sc["fit"].items():
            note = "" if f["complete"] else " (capped/skipped sizes excluded: a lower bound)"
            lines.append(f"- {m}: {_fmt(f['slope'], '.2f')} over {f['sizes']}{note}")
        lines.append("")
    return "\n".join(lines)


def _write(results: dict, out_dir: str) -> None:
    try:
        os.makedirs(out_dir, exist_ok=True)
        for name, text in (("converged.json", json.dumps(_json_safe(results), indent=2,
                                                         allow_nan=False) + "\n"),
                           ("converged.md", markdown(results))):
            tmp = os.path.join(out_dir, name + ".tmp")
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, os.path.join(out_dir, name))
    except OSError as exc:
        raise InvalidInputError(f"cannot write results to {out_dir}: "
                                f"{exc.strerror or exc}") from None


def _merge_scaling(acc: dict, new: dict) -> dict:
    """Scaling rows of two runs by size: flat methods united (a run beats "skipped"), the
    later run's collocation when it ran."""
    rows = {r["n_waypoints"]: r for r in acc.get("rows", [])}
    for r in new.get("rows", []):
        old = rows.setdefault(r["n_waypoints"], {"n_waypoints": r["n_waypoints"], "flat": {},
                                                 "collocation": {"status": "skipped"}})
        for m, f in r["flat"].items():
            if f.get("status") != "skipped" or m not in old["flat"]:
                old["flat"][m] = f
        if r["collocation"].get("status") != "skipped":
            old["collocation"] = r["collocation"]
    ran = any(r["collocation"].get("status") != "skipped" for r in new.get("rows", []))
    out = {**acc, **{k: v for k, v in new.items()
                     if k != "rows" and (k != "colloc_cap_s" or (ran and _finite(v)))}}
    out["rows"] = [rows[n] for n in sorted(rows)]
    out["caps_by_run"] = acc.get("caps_by_run", []) + [
        {"flat_cap_s": new.get("flat_cap_s"), "colloc_cap_s": new.get("colloc_cap_s")}]
    return out


def merge(in_dirs, out_dir: str) -> dict:
    """Unite the ``converged.json`` of several runs: missions (ordered as
    :data:`benchmarks.converged.MISSIONS`, without rotor rows first), scaling rows by size
    (:func:`_merge_scaling`, slopes refitted), the first whole-command timing."""
    out, scaling = None, {}
    for d in in_dirs:
        try:
            with open(os.path.join(d, "converged.json"), encoding="utf-8") as fh:
                r = _nan_back(json.load(fh))
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"cannot read {d}/converged.json: {exc}") from None
        if out is None:
            out = {**r, "missions": [], "merged_from": []}
            out.pop("scaling", None)
        out["merged_from"].append(os.fspath(d))
        out["missions"] += r.get("missions") or []
        if r.get("scaling"):
            scaling = _merge_scaling(scaling, r["scaling"])
        if not out.get("whole_command") and r.get("whole_command"):
            out["whole_command"] = r["whole_command"]
    if out is None:
        raise InvalidInputError("--merge needs at least one directory")
    order = {m: i for i, m in enumerate(cv.MISSIONS)}
    out["missions"].sort(key=lambda row: (order.get(row["label"].split("/")[0], len(order)),
                                          row["rotor_rows"]))
    if scaling:
        methods = sorted({m for r in scaling["rows"] for m in r["flat"]},
                         key=list(cv.FLAT_METHODS).index)
        scaling["fit"] = cv.series_fit(scaling["rows"], methods)
        out["scaling"] = scaling
    _write(out, out_dir)
    return out


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _nan_back(obj):
    """JSON null back to NaN for the numeric fields the tables format."""
    if isinstance(obj, dict):
        return {k: _nan_back(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_back(v) for v in obj]
    return math.nan if obj is None else obj


def _list(text, conv, what):
    if text is None or text.strip().lower() == "none":
        return ()
    try:
        return tuple(conv(t.strip()) for t in text.split(",") if t.strip())
    except ValueError:
        raise InvalidInputError(f"--{what} must be a comma-separated list, got {text!r}") \
            from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.converged_reference",
                                description="flat planner vs converged full-state collocation")
    p.add_argument("--missions", default=",".join(cv.MISSIONS), metavar="LIST",
                   help="comma-separated missions (bundled examples, zigzag_N; 'none'); "
                        "default %(default)s")
    p.add_argument("--rotors", choices=("both", "on", "off"), default="both",
                   help="with the rotor rows, without, or both (default)")
    p.add_argument("--sizes", default="none", metavar="LIST",
                   help="waypoint counts of the scaling series, e.g. 2,4,8,16,32,64 "
                        "(default none)")
    p.add_argument("--methods", default=",".join(cv.FLAT_METHODS), metavar="LIST",
                   help="flat methods (default %(default)s)")
    p.add_argument("--flat-cap", type=float, default=300.0, metavar="S",
                   help="CPU cap of each flat call (default %(default)s s)")
    p.add_argument("--colloc-cap", type=float, default=900.0, metavar="S",
                   help="CPU cap of the whole collocation refinement of one mission "
                        "(default %(default)s s)")
    p.add_argument("--scaling-colloc-cap", type=float, default=120.0, metavar="S",
                   help="CPU cap of each collocation call of the scaling series "
                        "(default %(default)s s; 0 = no collocation)")
    p.add_argument("--max-levels", type=int, default=5, metavar="N",
                   help="most mesh levels (12, 24, 48, ...; default %(default)s)")
    p.add_argument("--whole-command", action="store_true",
                   help="also time 'python -m slung plan --example rest_to_rest' (child CPU)")
    p.add_argument("--merge", nargs="+", metavar="DIR", default=None,
                   help="only merge the converged.json of these runs into --out")
    p.add_argument("--out", default="benchmark_results", metavar="DIR",
                   help="output directory (default %(default)s)")
    return p


def run(args) -> dict:
    """Run what ``args`` selects, writing the outputs after every step; returns the results."""
    import casadi

    if args.merge:
        return merge(args.merge, args.out)
    for name in ("flat_cap", "colloc_cap"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise InvalidInputError(f"--{name.replace('_', '-')} must be > 0 s, got {v!r}")
    if not 1 <= args.max_levels <= 6:
        raise InvalidInputError(f"--max-levels must be in 1..6, got {args.max_levels}")
    methods = _list(args.methods, str, "methods")
    rotors = {"both": (False, True), "on": (True,), "off": (False,)}[args.rotors]
    missions = cv.reference_missions(_list(args.missions, str, "missions"), rotors)
    sizes = _list(args.sizes, int, "sizes")
    for s in sizes:
        if not 2 <= s <= 200:
            raise InvalidInputError(f"--sizes must be in 2..200, got {s}")

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    results = {"created_unix": time.time(), "argv": sys.argv[1:],
               "environment": {"python": platform.python_version(),
                               "casadi": casadi.__version__, "cpu_count": os.cpu_count()},
               "rel_tol": cv.REL_TOL, "missions": []}
    if args.whole_command:
        results["whole_command"] = whole_command_cpu()
        progress(f"[converged] whole command: {results['whole_command']['cpu_s']:.2f} s CPU")
    for label, mission in missions:
        results["missions"].append(cv.compare_mission(
            label, mission, flat_cap=args.flat_cap, colloc_cap=args.colloc_cap,
            max_levels=args.max_levels, methods=methods, progress=progress))
        _write(results, args.out)
    if sizes:
        def on_row(rows):
            results["scaling"] = {"rows": rows, "fit": {}, "flat_cap_s": args.flat_cap,
                                  "colloc_cap_s": args.scaling_colloc_cap or None}
            _write(results, args.out)

        results["scaling"] = cv.scaling_series(
            sizes, flat_cap=args.flat_cap, colloc_cap=max(args.scaling_colloc_cap, 1e-3),
            methods=methods, collocation=args.scaling_colloc_cap > 0, progress=progress,
            on_row=on_row)
    _write(results, args.out)
    return results


def main(argv=None) -> int:
    """Entry point; typed errors become one line on stderr (exit 3 input, 4 solver)."""
    args = _parser().parse_args(argv)

    def job():
        run(args)

    return run_tool("python -m benchmarks.converged_reference", job)


if __name__ == "__main__":
    sys.exit(main())
