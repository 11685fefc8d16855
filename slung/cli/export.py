"""``slung export PLAN.csv --format FORMAT [-o OUT]``: a trajectory file in another format.

Formats are the entries of :data:`FORMATS` (format name -> ``"module:function"`` writer and
default suffix); each writer is ``writer(trajectory_file, out_path) -> out_path`` with a
validated :class:`~slung.io.csv_format.TrajectoryFile`, writes atomically and imports its
optional packages itself (a missing one is a one-line
:class:`~dynamics.errors.MissingDependencyError`, exit 3, nothing written).

- ``mcap``: a Foxglove recording (3D scene, poses, plottable thrust/tension/rotor channels;
  :mod:`slung.io.mcap_export`, needs ``foxglove-sdk``);
- ``parquet``: the CSV's columns with the sidecar JSON in the file metadata
  (:mod:`slung.io.parquet_export`, needs ``pyarrow``).

The module top level stays light (no casadi/matplotlib, no writer imported).
"""

from __future__ import annotations

import argparse
import importlib
import os
from typing import Any

__all__ = ["add_parser", "run", "FORMATS", "export_file"]

#: format -> (writer "module:function", default output suffix). Add a format here.
FORMATS: dict[str, tuple[str, str]] = {
    "mcap": ("slung.io.mcap_export:write_mcap", ".mcap"),
    "parquet": ("slung.io.parquet_export:write_parquet", ".parquet"),
}


def add_parser(subparsers: Any) -> None:
    """Register ``slung export``."""
    p = subparsers.add_parser(
        "export", help="convert a trajectory file (OUT.csv + OUT.json) to another format",
        description="Write a planned trajectory in another tool's format: "
                    + "; ".join(f"{k} ({v[1]})" for k, v in FORMATS.items())
                    + ". Nothing is written on error (exit 3).")
    p.add_argument("csv", metavar="PLAN.csv", help="trajectory CSV (its sidecar PLAN.json "
                                                   "next to it)")
    p.add_argument("--format", "-f", required=True, choices=sorted(FORMATS),
                   help="output format")
    p.add_argument("-o", "--output", metavar="OUT",
                   help="output file (default: the CSV's name with the format's suffix)")


def _writer(fmt: str):
    target, _ = FORMATS[fmt]
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def _check_output(out: str, csv_path: str) -> None:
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

    if fmt not in FORMATS:
        raise InvalidInputError(f"unknown export format {fmt!r}; choose one of "
                                f"{', '.join(sorted(FORMATS))}")
    out = output or os.path.splitext(csv_path)[0] + FORMATS[fmt][1]
    _check_output(out, csv_path)
    writer = _writer(fmt)
    return writer(read_trajectory_files(csv_path), out)


def run(args: argparse.Namespace) -> int:
    """Execute ``slung export``; print the written path; return 0."""
    print(export_file(args.csv, args.format, args.output))
    return 0
