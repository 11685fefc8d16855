"""``slung plot`` and ``slung animate``: figures of a planned trajectory file.

- ``slung plot OUT.csv [-o OUT.png] [--dpi N]`` writes the dashboard of
  :func:`slung.viz.plan_figure` (3D load and quadrotor paths with the vehicle drawn at
  intervals, thrust/tension/angles/body rate/load speed against the limits of the sidecar).
  Default output: ``OUT.png`` next to the CSV.
- ``slung animate OUT.csv -o OUT.gif [--fps 20] [--speed 1.0]`` writes an animation of the
  flight (GIF through Pillow; ``.mp4`` needs ffmpeg).

Both read the CSV and its sidecar with :func:`slung.io.trajectory_files.read_trajectory_files`
(a bad file
is a one-line error, exit 3, and nothing is written) and write atomically (temporary file in the
target directory, then rename).  The module top level stays light: matplotlib is imported in
:func:`run` only.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

__all__ = ["add_parser", "run", "plot_file", "animate_file"]


def add_parser(subparsers: Any) -> None:
    """Register the ``plot`` and ``animate`` subcommands."""
    p = subparsers.add_parser(
        "plot", help="plot a trajectory file (OUT.csv + OUT.json) as a PNG dashboard",
        description="Write the dashboard of a planned trajectory: 3D load and quadrotor paths "
                    "with the vehicle and cable drawn at intervals, and thrust, tension, tilt, "
                    "cable angle, body rate and load speed against the sidecar's limits.")
    p.add_argument("csv", metavar="OUT.csv", help="trajectory CSV (its sidecar OUT.json next "
                                                  "to it)")
    p.add_argument("-o", "--output", metavar="OUT.png",
                   help="output PNG (default: the CSV's name with .png)")
    p.add_argument("--dpi", type=int, default=120, help="resolution (default 120)")
    p.add_argument("--snapshots", type=int, default=8, metavar="N",
                   help="vehicle snapshots drawn along the path (default 8)")
    p.set_defaults(_plot_action="plot")

    a = subparsers.add_parser(
        "animate", help="animate a trajectory file as a GIF (or MP4 with ffmpeg)",
        description="Animate the flight of a planned trajectory (quadrotor, cable, load).")
    a.add_argument("csv", metavar="OUT.csv", help="trajectory CSV (its sidecar OUT.json next "
                                                  "to it)")
    a.add_argument("-o", "--output", metavar="OUT.gif", required=True,
                   help="output animation, .gif (Pillow) or .mp4 (needs ffmpeg)")
    a.add_argument("--fps", type=int, default=20, help="frames per second (default 20)")
    a.add_argument("--speed", type=float, default=1.0,
                   help="playback speed, 1 = real time (default 1.0)")
    a.add_argument("--dpi", type=int, default=80, help="resolution (default 80)")
    a.set_defaults(_plot_action="animate")


def _read(csv_path: str):
    from slung.io.trajectory_files import read_trajectory_files

    return read_trajectory_files(csv_path)


def _warn_rows(traj) -> None:
    """One warning line on stderr when the CSV rows differ from the sidecar's exact spline
    (:func:`slung.io.row_check.check_rows`); the file is plotted as it is."""
    import sys

    from slung.io.row_check import RowMismatchError, check_rows

    try:
        check_rows(traj)
    except RowMismatchError as exc:
        print("slung: warning: " + " ".join(str(exc).split()), file=sys.stderr)


def _check_output(path: str, suffixes: tuple[str, ...]) -> str:
    from dynamics.errors import InvalidInputError

    if os.path.splitext(path)[1].lower() not in suffixes:
        raise InvalidInputError(f"output {path!r} must end in {' or '.join(suffixes)}")
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise InvalidInputError(f"output directory {d} does not exist")
    if not os.access(d, os.W_OK):
        raise InvalidInputError(f"output directory {d} is not writable")
    if os.path.isdir(path):
        raise InvalidInputError(f"output {path} is a directory")
    return path


def _check_dpi(dpi: int) -> int:
    from dynamics.errors import InvalidInputError

    if not 10 <= int(dpi) <= 600:
        raise InvalidInputError(f"--dpi must be in 10..600, got {dpi}")
    return int(dpi)


def plot_file(csv_path: str, output: str | None = None, *, dpi: int = 120,
              snapshots: int = 8) -> str:
    """Write the :func:`~slung.viz.plan_figure` dashboard of ``csv_path`` as PNG.

    Returns the PNG path (default: ``csv_path`` with ``.png``).  Raises
    :class:`~dynamics.errors.TrajectoryFileError` for a bad file (nothing is written).
    """
    from dynamics.errors import InvalidInputError
    from slung.io.atomic import write_atomically
    from slung.viz import plan_figure

    out = output or os.path.splitext(csv_path)[0] + ".png"
    _check_output(out, (".png",))
    dpi = _check_dpi(dpi)
    if snapshots < 0:
        raise InvalidInputError(f"--snapshots must be >= 0, got {snapshots}")
    traj = _read(csv_path)
    _warn_rows(traj)
    fig = plan_figure(traj.samples, traj.sidecar, n_vehicles=snapshots)
    write_atomically(out, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    return out


def animate_file(csv_path: str, output: str, *, fps: int = 20, speed: float = 1.0,
                 dpi: int = 80) -> str:
    """Write an animation of ``csv_path`` to ``output`` (see :func:`slung.viz.animate`)."""
    from slung.viz import ANIMATION_FORMATS, animate

    _check_output(output, ANIMATION_FORMATS)
    dpi = _check_dpi(dpi)
    traj = _read(csv_path)
    obstacles = traj.sidecar.get("obstacles") if isinstance(traj.sidecar, dict) else None
    return animate(traj.samples, output, fps=fps, speed=speed, dpi=dpi, obstacles=obstacles)


def run(args: argparse.Namespace) -> int:
    """Execute ``plot`` or ``animate``; return the exit code (0)."""
    import matplotlib

    matplotlib.use("Agg")   # the CLI never opens a window
    if args._plot_action == "plot":
        out = plot_file(args.csv, args.output, dpi=args.dpi, snapshots=args.snapshots)
    else:
        out = animate_file(args.csv, args.output, fps=args.fps, speed=args.speed, dpi=args.dpi)
    print(out)
    return 0
