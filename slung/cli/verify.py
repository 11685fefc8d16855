"""``slung verify OUT.csv``: closed-loop verification of a planned trajectory file.

Reads the CSV and its sidecar (:func:`slung.io.trajectory_files.read_trajectory_files`),
rebuilds the exact
trajectory from the sidecar's ``"trajectory"`` entry, flies it with the hybrid geometric
controller (:func:`slung.verify.verify`) and prints the report. Exit 0 when every
tolerance holds, 5 otherwise (or when the simulation cannot complete), 3 for invalid input.

``--engine mujoco`` flies it in MuJoCo instead (:mod:`slung.verify.mujoco_engine`), ``--engine
both`` in both engines, printing both reports and the largest load path difference (exit 0 only
when both pass). When the mujoco package cannot be imported the command exits 3 (a setup
problem: nothing was flown, so it is not a verification verdict) with a one-line reason.
The module top level stays light (no casadi/matplotlib/mujoco import).
"""

from __future__ import annotations

import argparse
import os
from typing import Any

__all__ = ["add_parser", "run", "add_tolerance_arguments", "tolerance_options"]


def _floats3(text: str):
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a distance in m or three numbers 'dx,dy,dz', got {text!r}") from None
    if len(vals) == 1:
        return vals[0]
    if len(vals) == 3:
        return tuple(vals)
    raise argparse.ArgumentTypeError(
        f"expected a distance in m or three numbers 'dx,dy,dz', got {text!r}")


def _floats(n: int):
    def parse(text: str):
        parts = [p for p in text.replace(",", " ").split() if p]
        try:
            vals = tuple(float(p) for p in parts)
        except ValueError:
            vals = ()
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"expected {n} numbers separated by commas, "
                                             f"got {text!r}")
        return vals
    return parse


def add_tolerance_arguments(p: argparse.ArgumentParser) -> None:
    """Tolerance and controller options shared by ``slung verify`` and ``slung sweep``."""
    p.add_argument("--max-error", type=float, default=0.05, metavar="M",
                   help="tolerance on the max load position error, m (default 0.05)")
    p.add_argument("--final-error", type=float, default=None, metavar="M",
                   help="tolerance on the final load position error, m (default: none)")
    p.add_argument("--settle-time", type=float, default=0.0, metavar="S",
                   help="apply --max-error only after this time, s (default 0)")
    p.add_argument("--dt", type=float, default=1e-3, metavar="S",
                   help="simulation step, s (default 0.001)")
    p.add_argument("--derivatives", default="computed",
                   help="command derivatives: computed (default), nominal (paper), model")
    p.add_argument("--no-saturation", action="store_true",
                   help="do not clip the thrust (to the sidecar's limits, or f >= 0)")


def tolerance_options(args: argparse.Namespace) -> dict:
    """The :class:`~slung.verify.VerifyOptions` fields of :func:`add_tolerance_arguments`."""
    return {"max_error": args.max_error, "final_error": args.final_error,
            "settle_time": args.settle_time, "dt": args.dt, "saturate": not args.no_saturation,
            "derivatives": args.derivatives}


def add_parser(subparsers: Any) -> None:
    """Register ``slung verify``."""
    p = subparsers.add_parser(
        "verify", help="fly a trajectory file in closed loop and check the tracking",
        description="Fly OUT.csv (+ OUT.json) in the hybrid simulator (or MuJoCo: --engine) "
                    "with the geometric load-position controller (Sreenath, Lee, Kumar 2013, "
                    "Prop. 3; Lee et al. 2010 while the cable is slack) and check the load "
                    "position error. Exit 0 if within tolerances, 5 otherwise, 3 for invalid "
                    "input or when MuJoCo cannot be imported.")
    p.add_argument("csv", metavar="OUT.csv", help="trajectory CSV (its sidecar OUT.json next "
                                                  "to it)")
    p.add_argument("--load-mass-error", type=float, default=0.0, metavar="FRAC",
                   help="simulated load mass is (1 + FRAC) m_L; the controller uses m_L "
                        "(e.g. 0.2)")
    p.add_argument("--cable-length-error", type=float, default=0.0, metavar="FRAC",
                   help="simulated cable length is (1 + FRAC) l")
    p.add_argument("--inertia-error", type=float, default=0.0, metavar="FRAC",
                   help="simulated quadrotor inertia is (1 + FRAC) J_Q")
    p.add_argument("--position-offset", type=_floats3, default=0.0, metavar="M",
                   help="initial load position offset: a distance in m (random direction, "
                        "--seed) or 'dx,dy,dz'")
    p.add_argument("--attitude-offset-deg", type=float, default=0.0, metavar="DEG",
                   help="initial attitude offset about a random axis (--seed), deg")
    p.add_argument("--seed", type=int, default=0, help="seed of the random directions")
    add_tolerance_arguments(p)
    p.add_argument("--engine", choices=("builtin", "mujoco", "both"), default="builtin",
                   help="simulator: builtin (default, slung's hybrid simulator), mujoco "
                        "(MuJoCo: rotor or thrust + moment actuators, the cable as a one-sided "
                        "tendon), or both (fly both, report the largest load path difference)")
    p.add_argument("--cable-solref", type=_floats(2), default=None, metavar="TAU,ZETA",
                   help="MuJoCo cable tendon-limit solref: time constant s, damping ratio "
                        "(default 0.002,1; or -stiffness,-damping)")
    p.add_argument("--cable-solimp", type=_floats(5), default=None,
                   metavar="DMIN,DMAX,WIDTH,MID,POWER",
                   help="MuJoCo cable tendon-limit solimp (default 0.95,0.99,0.001,0.5,2)")
    p.add_argument("--mujoco-integrator", choices=("RK4", "Euler", "implicitfast"),
                   default=None, help="MuJoCo integrator (default RK4)")
    p.add_argument("--jit", action=argparse.BooleanOptionalAction, default=True,
                   help="builtin engine: compile the simulator's fused step to C (default; same "
                        "result to round-off, cached on disk; --no-jit: the casadi VM)")
    p.add_argument("--plot", metavar="PREFIX",
                   help="write PREFIX_errors.png and PREFIX_paths.png (with --engine both: "
                        "PREFIX_builtin_* and PREFIX_mujoco_*)")
    p.set_defaults(_verify_command=True)


def _save(fig, path: str) -> None:
    from slung.io.atomic import write_atomically

    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))


def _mujoco_options(args: argparse.Namespace):
    from slung.verify import MujocoOptions

    kw = {}
    if args.cable_solref is not None:
        kw["cable_solref"] = args.cable_solref
    if args.cable_solimp is not None:
        kw["cable_solimp"] = args.cable_solimp
    if args.mujoco_integrator is not None:
        kw["integrator"] = args.mujoco_integrator
    return MujocoOptions(**kw)


def _plots(report, prefix: str, csv: str) -> None:
    from slung.viz import paths_figure, tracking_error_figure

    tf_samples = None
    try:
        from slung.io.trajectory_files import read_trajectory_files
        tf_samples = read_trajectory_files(csv).samples
    except Exception:  # pragma: no cover - already read once by verify_file
        tf_samples = None
    _save(tracking_error_figure(report), prefix + "_errors.png")
    _save(paths_figure(report, planned_xQ=None if tf_samples is None
                       else tf_samples.get("xQ")), prefix + "_paths.png")
    print(f"wrote {prefix}_errors.png, {prefix}_paths.png")


def run(args: argparse.Namespace) -> int:
    """Execute ``slung verify``; returns the exit code (0 passed, 5 failed, 3 invalid input or
    MuJoCo unavailable)."""
    import sys

    from dynamics.errors import InvalidInputError
    from slung.verify import VerifyOptions, compare_file, verify_file

    engine = args.engine
    opts = VerifyOptions(load_mass_error=args.load_mass_error,
                         cable_length_error=args.cable_length_error,
                         inertia_error=args.inertia_error,
                         position_offset=args.position_offset,
                         attitude_offset_deg=args.attitude_offset_deg, seed=args.seed,
                         jit=args.jit, engine="builtin" if engine == "both" else engine,
                         mujoco=_mujoco_options(args), **tolerance_options(args))
    if args.plot:
        d = os.path.dirname(os.path.abspath(args.plot))
        if not os.path.isdir(d) or not os.access(d, os.W_OK):
            raise InvalidInputError(f"--plot: directory {d} does not exist or is not writable")
    if engine != "builtin":
        from slung.verify.mujoco_engine import load_mujoco
        load_mujoco()           # fail fast (exit 3, one line) before reading and flying the plan
    if engine == "both":
        cmp = compare_file(args.csv, opts)
        print(cmp.to_text())
        if args.plot:
            _plots(cmp.builtin, args.plot + "_builtin", args.csv)
            _plots(cmp.mujoco, args.plot + "_mujoco", args.csv)
        failed = [(name, r) for name, r in (("builtin", cmp.builtin), ("mujoco", cmp.mujoco))
                  if not r.success]
        if failed:
            print("slung: error: verification failed: " + "; ".join(
                f"{name}: {r.message}" for name, r in failed), file=sys.stderr)
            return 5
        return 0
    report = verify_file(args.csv, opts)
    print(report.to_text())
    if args.plot:
        _plots(report, args.plot, args.csv)
    if not report.success:
        print(f"slung: error: verification failed: {report.message}", file=sys.stderr)
        return 5
    return 0
