"""``slung export PLAN.csv --format FORMAT -o OUT``: write a plan in another tool's format.

Formats are dispatched through :data:`FORMATS` (name -> (one-line description, runner)); a
runner takes the parsed arguments and returns the exit code. Options that belong to one
format default to ``None`` so that a runner can tell "not given" from a value and reject
options of another format.

- ``mcap``: a Foxglove recording (3D scene, poses, plottable thrust/tension/rotor channels;
  :mod:`slung.io.mcap_export`, needs ``foxglove-sdk``);
- ``parquet``: the CSV's columns with the sidecar JSON in the file metadata
  (:mod:`slung.io.parquet_export`, needs ``pyarrow``);
- ``crazyswarm`` (:mod:`slung.io.crazyswarm`): the Crazyswarm / uav_trajectories
polynomial CSV for the Crazyflie's high-level commander. Prints the pieces, the errors
(float64 and after float32 rounding, as the firmware evaluates them) and the memory needed;
one warning line when the pieces exceed the trajectory memory (``--split`` writes parts that
fit). Errors are one line, exit 3, and nothing is written.
The module top level stays light (no numpy/casadi import).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import Any, Callable

__all__ = ["add_parser", "run", "FORMATS", "export_file"]

#: file formats written by a plain writer: format -> (writer "module:function", suffix).
_WRITERS: dict[str, tuple[str, str]] = {
    "mcap": ("slung.io.mcap_export:write_mcap", ".mcap"),
    "parquet": ("slung.io.parquet_export:write_parquet", ".parquet"),
}

#: Crazyswarm-only options: (dest, flag, default).
_CRAZYSWARM_OPTIONS = (("body", "--body", "load"), ("tolerance", "--tolerance", 1e-3),
                       ("timescale", "--timescale", 1.0), ("split", "--split", False),
                       ("memory", "--memory", 4096))


def add_parser(subparsers: Any) -> None:
    """Register ``slung export``."""
    p = subparsers.add_parser(
        "export", help="write a plan in another tool's format (Crazyswarm polynomials)",
        description="Convert a planned trajectory (PLAN.csv + PLAN.json from 'slung plan') "
                    "into another tool's format. Formats: "
                    + "; ".join(f"{k}: {v[0]}" for k, v in FORMATS.items()) + ".")
    p.add_argument("csv", metavar="PLAN.csv", help="trajectory CSV (its sidecar PLAN.json "
                                                   "next to it, with the exact spline)")
    p.add_argument("--format", "-f", required=True, choices=tuple(FORMATS),
                   help="output format")
    p.add_argument("-o", "--output", metavar="OUT",
                   help="output file (crazyswarm, required: OUT.csv, with --split "
                        "OUT_part1.csv, ...; mcap/parquet: default PLAN.mcap / PLAN.parquet)")
    g = p.add_argument_group("crazyswarm options")
    g.add_argument("--body", choices=("load", "quadrotor"), default=None,
                   help="load (default): the load path, exact pieces, for a payload "
                        "controller (controller_lee_payload); quadrotor: x_Q = x_L - l q, "
                        "fitted, for the ordinary position controllers")
    g.add_argument("--tolerance", type=float, default=None, metavar="M",
                   help="largest error after float32 rounding, m (yaw: rad); default 0.001")
    g.add_argument("--timescale", type=float, default=None, metavar="S",
                   help="Crazyswarm timescale baked into the file: durations x S, "
                        "coefficient k / S^k (S > 1 flies the same path slower); default 1")
    g.add_argument("--split", action="store_true", default=None,
                   help="if the pieces exceed the trajectory memory, write consecutive parts "
                        "OUT_part1.csv, ... that each fit")
    g.add_argument("--memory", type=int, default=None, metavar="BYTES",
                   help="trajectory memory of the firmware, bytes (default 4096 = 31 pieces of "
                        "132 bytes); e.g. 2048 to upload the next part while one flies")


def _reject_foreign(args: argparse.Namespace, fmt: str, allowed: set[str]) -> None:
    from dynamics.errors import InvalidInputError

    for dest, flag, _ in _CRAZYSWARM_OPTIONS:
        if dest not in allowed and getattr(args, dest, None) is not None:
            raise InvalidInputError(f"{flag} does not apply to --format {fmt}")


def _check_output(out: str, plan_csv: str, suffix: str, n_parts: int = 1) -> list[str]:
    from dynamics.errors import InvalidInputError
    from slung.io.crazyswarm import part_paths

    if not out.lower().endswith(suffix):
        raise InvalidInputError(f"output file {out!r} must end in {suffix}")
    d = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(d):
        raise InvalidInputError(f"output directory {d} does not exist")
    if not os.access(d, os.W_OK):
        raise InvalidInputError(f"output directory {d} is not writable")
    plan = {os.path.abspath(plan_csv), os.path.abspath(os.path.splitext(plan_csv)[0] + ".json")}
    paths = part_paths(out, n_parts)
    for path in paths:
        if os.path.isdir(path):
            raise InvalidInputError(f"output {path} is a directory")
        if os.path.abspath(path) in plan:
            raise InvalidInputError(f"output {path} would overwrite the plan")
    return paths


def _warn(message: str) -> None:
    print(f"slung: warning: {message}", file=sys.stderr, flush=True)


def _writer(fmt: str):
    target, _ = _WRITERS[fmt]
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def _check_plain_output(out: str, csv_path: str) -> None:
    from dynamics.errors import InvalidInputError
    from slung.io.trajectory_files import sidecar_path

    absolute = os.path.abspath(out)
    if absolute in (os.path.abspath(csv_path), os.path.abspath(sidecar_path(csv_path))):
        raise InvalidInputError(f"output {out} would overwrite the input trajectory files")
    if os.path.isdir(out):
        raise InvalidInputError(f"output {out} is a directory")
    d = os.path.dirname(absolute)
    if not os.path.isdir(d):
        raise InvalidInputError(f"output directory {d} does not exist")
    if not os.access(d, os.W_OK):
        raise InvalidInputError(f"output directory {d} is not writable")


def export_file(csv_path: str, fmt: str, output: str | None = None) -> str:
    """Export ``csv_path`` (+ sidecar) as ``fmt``; returns the written path."""
    from dynamics.errors import InvalidInputError
    from slung.io.trajectory_files import read_trajectory_files

    if fmt not in _WRITERS:
        raise InvalidInputError(f"unknown export format {fmt!r}; choose one of "
                                f"{', '.join(sorted(_WRITERS))}")
    out = output or os.path.splitext(csv_path)[0] + _WRITERS[fmt][1]
    _check_plain_output(out, csv_path)
    writer = _writer(fmt)
    return writer(read_trajectory_files(csv_path), out)


def _run_plain(args: argparse.Namespace) -> int:
    print(export_file(args.csv, args.format, args.output))
    return 0


def _run_crazyswarm(args: argparse.Namespace) -> int:
    from dynamics.errors import InvalidInputError
    from slung.io.crazyswarm import BYTES_PER_PIECE, export_crazyswarm

    if args.output is None:
        raise InvalidInputError("--format crazyswarm needs -o OUT.csv")

    opts = {dest: (default if getattr(args, dest, None) is None else getattr(args, dest))
            for dest, _, default in _CRAZYSWARM_OPTIONS}
    _check_output(args.output, args.csv, ".csv")
    res = export_crazyswarm(args.csv, body=opts["body"], tolerance=opts["tolerance"],
                            timescale=opts["timescale"], split=opts["split"],
                            memory_bytes=opts["memory"])
    _check_output(args.output, args.csv, ".csv", len(res.parts))
    if not res.fits_memory and not res.split:
        _warn(f"{res.n_pieces} pieces need {res.bytes} bytes, more than the {res.memory_bytes}-"
              f"byte trajectory memory ({res.max_pieces} pieces); use --split to write parts "
              "that fit")
    files = res.write(args.output)
    kind = ("exact (the plan's spline)" if res.exact_position
            else f"fitted, C^3 joins, tolerance {res.tolerance:g} m")
    yaw = ("exact" if res.exact_yaw_pieces == res.n_pieces
           else f"exact on {res.exact_yaw_pieces} of {res.n_pieces} pieces, fitted elsewhere")
    lines = [
        f"format       crazyswarm (uav_trajectories CSV), body {res.body}: {kind}; yaw {yaw}",
        f"pieces       {res.n_pieces} over {res.duration:.4f} s (timescale {res.timescale:g})",
        f"max error    {res.max_error:.3g} m (float64); {res.max_error_float32:.3g} m after "
        f"float32 rounding (firmware arithmetic; {res.max_error_firmware:.3g} m with a float32 "
        "clock from the start)",
        f"yaw error    {res.max_yaw_error:.3g} rad (float64); {res.max_yaw_error_float32:.3g} "
        "rad (float32)",
        f"memory       {res.bytes} bytes ({BYTES_PER_PIECE} per piece); the trajectory memory "
        f"holds {res.memory_bytes} bytes = {res.max_pieces} pieces",
    ]
    if res.split:
        for part, path in zip(res.parts, files):
            lines.append(f"part {part.index:<7} {path}: start {part.start_time:.4f} s, "
                         f"{part.n_pieces} pieces, {part.duration:.4f} s, {part.bytes} bytes")
    elif opts["split"]:
        lines.append("split        not needed (the pieces fit the memory)")
    lines.append("files        " + ", ".join(files))
    print("\n".join(lines))
    return 0


#: ``--format`` name -> (description, runner). Add a format here (and in README.md).
FORMATS: dict[str, tuple[str, Callable[[argparse.Namespace], int]]] = {
    "mcap": ("Foxglove/rerun MCAP recording: 3D scene, poses, thrust/tension/rotor channels",
             _run_plain),
    "parquet": ("the CSV's columns with the sidecar in the Parquet metadata (pandas attrs)",
                _run_plain),
    "crazyswarm": ("Crazyswarm / uav_trajectories piecewise degree-7 polynomial CSV for the "
                   "Crazyflie high-level commander", _run_crazyswarm),
}

#: Which of the format-specific options each format accepts.
FORMAT_OPTIONS: dict[str, set[str]] = {
    "crazyswarm": {dest for dest, _, _ in _CRAZYSWARM_OPTIONS},
}


def run(args: argparse.Namespace) -> int:
    """Execute ``slung export``; returns the exit code."""
    _reject_foreign(args, args.format, FORMAT_OPTIONS.get(args.format, set()))
    return FORMATS[args.format][1](args)
