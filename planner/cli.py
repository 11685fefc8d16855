"""The ``slung`` command line.

Subcommands register through :data:`COMMANDS`, the ONLY place to touch when a
command is added: each entry is either a module name (imported when the parser
is built; skipped if that module does not exist yet) or an object, and each
provides

- ``add_parser(subparsers)`` -- add one or more subparsers (``subparsers.add_parser``);
- ``run(args) -> int``       -- execute; return the exit code.

Modules listed here must keep their top level light (no casadi/matplotlib
import): ``slung --help`` imports all of them. Import heavy things inside ``run``.

Errors are one line on stderr, ``slung: error: ...`` (``--debug`` shows the
traceback), with distinct exit codes (:data:`EXIT_CODES`):

====  ==================================================================
0     success
1     unexpected internal error (run again with --debug)
2     usage error (bad command line)
3     invalid input: mission, CSV, parameters, options, unwritable output
4     infeasible mission or solver failure (status and worst violation)
5     closed-loop verification failed (or its simulation could not run)
130   interrupted (Ctrl-C); no partial output files
====  ==================================================================
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import signal
import sys
import time
import traceback
from typing import Any, Callable, Iterator, Sequence

from dynamics.errors import (
    InfeasibleError,
    InvalidInputError,
    SimulationError,
    SlungError,
    SolverError,
)

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_INVALID = 3
EXIT_INFEASIBLE = 4
EXIT_VERIFY_FAILED = 5
EXIT_INTERRUPTED = 130

EXIT_CODES = {
    EXIT_OK: "success", EXIT_INTERNAL: "internal error", EXIT_USAGE: "usage error",
    EXIT_INVALID: "invalid input", EXIT_INFEASIBLE: "infeasible or solver failure",
    EXIT_VERIFY_FAILED: "verification failed", EXIT_INTERRUPTED: "interrupted",
}

PROG = "slung"


# ---------------------------------------------------------------------------
# output helpers
# ---------------------------------------------------------------------------

def one_line(text: Any) -> str:
    """Collapse any message onto one line."""
    return " ".join(str(text).split())


def error(message: Any) -> None:
    """Print ``slung: error: <message>`` (one line) on stderr."""
    print(f"{PROG}: error: {one_line(message)}", file=sys.stderr, flush=True)


def info(message: str) -> None:
    """A progress line on stderr."""
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def _violation_text(worst: Any) -> str:
    if not isinstance(worst, dict) or not worst:
        return ""
    parts = []
    if "constraint" in worst:
        parts.append(str(worst["constraint"]))
    if isinstance(worst.get("amount"), (int, float)):
        parts.append(f"by {worst['amount']:.3g}")
    if isinstance(worst.get("time"), (int, float)):
        parts.append(f"at t = {worst['time']:.3f} s")
    return " ".join(parts)


def _failure_message(exc: BaseException) -> str:
    msg = one_line(exc)
    status = getattr(exc, "status", None)
    worst = _violation_text(getattr(exc, "worst_violation", None))
    extra = []
    if status and str(status) not in msg:
        extra.append(f"status {status}")
    if worst and "worst violation" not in msg.lower():
        extra.append(f"worst violation: {worst}")
    return msg + (f" ({'; '.join(extra)})" if extra else "")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line ``slung: error: ...`` usage errors (exit 2)."""

    def error(self, message: str):  # noqa: D102 - argparse API
        hint = f" (see '{self.prog} --help')"
        self.exit(EXIT_USAGE, f"{PROG}: error: {one_line(message)}{hint}\n")


# ---------------------------------------------------------------------------
# plan
# ---------------------------------------------------------------------------

def _progress_printer(min_interval: float = 0.5) -> Callable[..., None]:
    """A ``progress`` callback for :func:`planner.api.plan`: ``progress(iteration, objective,
    inf_pr)`` (Ipopt's iteration, objective and primal infeasibility = worst constraint
    violation), printed as one stderr line at most every ``min_interval`` s (and always for
    iteration 0, the start of each solve).
    """
    last = [-math.inf]

    def progress(iteration: Any = None, objective: Any = None, violation: Any = None,
                 *_: Any, **__: Any) -> None:
        now = time.perf_counter()
        if iteration != 0 and now - last[0] < min_interval:
            return
        last[0] = now
        parts = [f"iter {iteration}"]
        if isinstance(objective, (int, float)):
            parts.append(f"objective {objective:.6g}")
        if isinstance(violation, (int, float)):
            parts.append(f"constraint violation {violation:.2e}")
        info(" ".join(parts))
    return progress


@contextlib.contextmanager
def _exit_on_interrupt() -> Iterator[None]:
    """While planning, Ctrl-C exits at once with code 130.

    Ipopt runs inside casadi, which swallows a ``KeyboardInterrupt`` raised in the
    iteration callback (the only Python code running during a solve) and carries on, so
    the default handler would only stop the process after the solve. Nothing is being
    written while planning (files are written afterwards, atomically), so exiting
    immediately leaves no partial output. Outside this block Ctrl-C raises
    ``KeyboardInterrupt`` as usual (the writer then removes its temporary files).
    """
    def handler(signum: int, frame: Any) -> None:
        error("interrupted")
        sys.stdout.flush()
        os._exit(EXIT_INTERRUPTED)

    try:
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
            yield  # started with SIGINT ignored (nohup, background job): keep it so
            return
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: keep the default behaviour
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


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
    from planner import examples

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
    """Save :func:`planner.plotting.plan_figure` next to the CSV as PNG (atomically)."""
    import tempfile

    import matplotlib
    matplotlib.use("Agg")  # the CLI never opens a window
    import matplotlib.pyplot as plt

    from planner.plotting import plan_figure

    png = os.path.splitext(csv_path)[0] + ".png"
    fig = plan_figure(result.samples(), result.sidecar(), obstacles=list(mission.obstacles))
    fd, tmp = tempfile.mkstemp(prefix=".slung-", suffix=".png",
                               dir=os.path.dirname(os.path.abspath(png)))
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120, format="png")
        os.replace(tmp, png)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    return png


def _plan_options(mission: Any) -> Any:
    """PlanOptions from the mission's ``[planner]`` table (errors name the table)."""
    from planner.options import PlanOptions

    if not mission.planner_options:
        return PlanOptions()
    try:
        return PlanOptions().replace(**mission.planner_options)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{mission.name}: [planner] {one_line(exc)}") from None
    except TypeError as exc:  # pragma: no cover - defensive
        raise InvalidInputError(f"{mission.name}: [planner] {one_line(exc)}") from None


def _summary(result: Any, mission: Any, files: list[str], wall: float) -> list[str]:
    import numpy as np

    s = result.samples()
    side = result.sidecar()
    solver = side.get("solver", {}) if isinstance(side, dict) else {}
    lim = mission.limits
    f = np.asarray(s["f"])
    ten = np.asarray(s["tension"])
    lines = [
        f"mission      {mission.name} ({mission.objective.mode})",
        f"duration     {float(result.duration):.4f} s ({len(f)} samples)",
        f"thrust       {f.min():.4g} .. {f.max():.4g} N (limits {lim.thrust_min:g} .. "
        f"{lim.thrust_max:g} N; planned bounds {lim.thrust_lower:.4g} .. "
        f"{lim.thrust_upper:.4g} N)",
        f"min tension  {ten.min():.4g} N (limit {lim.tension_min:g} N)",
    ]
    it = solver.get("iterations")
    st = solver.get("solve_time_s")
    status = solver.get("status", "")
    lines.append(f"solver       {status}" + (f", {it} iterations" if it is not None else "")
                 + (f", {st:.3f} s" if isinstance(st, (int, float)) else "")
                 + f" (wall {wall:.2f} s)")
    lines.append("files        " + ", ".join(files))
    return lines


def _verify(csv_path: str, args: argparse.Namespace) -> int:
    """Run the closed-loop verification of the written trajectory (controllers.verify)."""
    try:
        verify_mod = importlib.import_module("controllers.verify")
    except ModuleNotFoundError as exc:
        if exc.name in ("controllers.verify", "controllers"):
            raise SlungError("--verify needs controllers.verify, which is not available") from None
        raise
    fn = getattr(verify_mod, "verify_file", None) or getattr(verify_mod, "verify", None)
    if fn is None:
        raise SlungError("controllers.verify provides no verify function")
    report = fn(csv_path)
    ok = bool(getattr(report, "success", getattr(report, "passed", False)))
    summary = getattr(report, "summary", None)
    text = summary() if callable(summary) else (summary or getattr(report, "message", ""))
    if not args.quiet and text:
        print(str(text).rstrip())
    if not ok:
        error(f"verification failed: {getattr(report, 'message', text)}")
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
        src.add_argument("mission", nargs="?", metavar="MISSION.toml",
                         help="mission file (see the spec for the format)")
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

    @staticmethod
    def run(args: argparse.Namespace) -> int:
        if args.list_examples:
            return _print_examples()
        if args.mission is None and args.example is None:
            raise _UsageError("plan needs MISSION.toml or --example NAME")
        t0 = time.perf_counter()
        from planner.mission import load_mission
        if args.example is not None:
            _check_example(args.example)
            from planner.examples import load_example
            mission = load_example(args.example)
            default_out = f"{args.example}.csv"
        else:
            mission = load_mission(args.mission)
            default_out = os.path.splitext(os.path.basename(args.mission))[0] + ".csv"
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
        progress = _progress_printer() if not args.quiet else (lambda *a, **k: None)
        with _exit_on_interrupt():
            result = plan(mission, options, progress=progress)
        if getattr(result, "success", True) is False:
            raise SolverError(getattr(result, "message", "planning failed"),
                              status=getattr(result, "status", None))
        result.to_csv(csv_path)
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


class _UsageError(Exception):
    """A command-line combination argparse cannot express (exit 2)."""


#: The registered subcommands, in help order (module names are skipped while absent).
COMMANDS: tuple[Any, ...] = (
    PlanCommand,
    ExamplesCommand,
    "controllers.cli_verify",
    "planner.cli_plot",
    "benchmarks.cli",
)


def _load_command(entry: Any) -> Any | None:
    if not isinstance(entry, str):
        return entry
    try:
        return importlib.import_module(entry)
    except ModuleNotFoundError as exc:
        # only "this module is not written yet" is tolerated; a broken import inside it is not
        if exc.name is not None and entry.startswith(exc.name) and (
                exc.name == entry or entry.startswith(exc.name + ".")):
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    """The full ``slung`` parser with every registered subcommand."""
    from planner import __version__

    parser = _Parser(prog=PROG, description="Plan and verify aggressive trajectories for a "
                     "quadrotor with a cable-suspended load (Sreenath, Lee, Kumar 2013).",
                     epilog="exit codes: " + ", ".join(f"{k} {v}" for k, v in EXIT_CODES.items()))
    parser.add_argument("--version", action="version", version=f"{PROG} {_version(__version__)}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for entry in COMMANDS:
        try:
            cmd = _load_command(entry)
            if cmd is None:
                continue
            before = set(sub.choices)
            cmd.add_parser(sub)
            run = cmd.run
        except Exception as exc:
            name = entry if isinstance(entry, str) else getattr(entry, "__name__", repr(entry))
            raise RuntimeError(f"command module {name!r} failed to load: "
                               f"{type(exc).__name__}: {one_line(exc)}") from exc
        for name in sorted(set(sub.choices) - before):
            p = sub.choices[name]
            p.set_defaults(_run=run)
            try:
                p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                               help="show the full traceback on errors")
            except argparse.ArgumentError:
                pass  # the command defines its own --debug
    parser.slung_commands = tuple(sub.choices)  # type: ignore[attr-defined]
    return parser


def _version(fallback: str) -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version
        try:
            return version("slung")
        except PackageNotFoundError:
            return fallback
    except ImportError:  # pragma: no cover
        return fallback


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``slung`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help, --version (0) or a usage error (2)
            return int(exc.code) if isinstance(exc.code, int) else EXIT_USAGE
        debug = debug or bool(getattr(args, "debug", False))
        run = getattr(args, "_run", None)
        if run is None:
            names = ", ".join(parser.slung_commands)  # type: ignore[attr-defined]
            error(f"no command given; choose one of: {names} (see '{PROG} --help')")
            return EXIT_USAGE
        return int(run(args))
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        error("interrupted")
        return EXIT_INTERRUPTED
    except _UsageError as exc:
        error(f"{exc} (see '{PROG} --help')")
        return EXIT_USAGE
    except InvalidInputError as exc:
        if debug:
            traceback.print_exc()
        error(exc)
        return EXIT_INVALID
    except (InfeasibleError, SolverError) as exc:
        if debug:
            traceback.print_exc()
        kind = "infeasible" if isinstance(exc, InfeasibleError) else "solver failed"
        error(f"{kind}: {_failure_message(exc)}")
        return EXIT_INFEASIBLE
    except SimulationError as exc:
        if debug:
            traceback.print_exc()
        error(f"simulation failed: {one_line(exc)}")
        return EXIT_VERIFY_FAILED
    except BrokenPipeError:
        # stdout closed by the reader (e.g. `slung verify X.csv | head`): not an error
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the flush at exit
        except OSError:
            pass
        return EXIT_OK
    except OSError as exc:
        if debug:
            traceback.print_exc()
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        error(f"{exc.strerror or one_line(exc)}{where}")
        return EXIT_INVALID
    except SlungError as exc:
        if debug:
            traceback.print_exc()
        error(exc)
        return EXIT_INTERNAL
    except Exception as exc:  # noqa: BLE001 - the CLI's last line of defence
        if debug:
            traceback.print_exc()
        error(f"internal error: {type(exc).__name__}: {one_line(exc)} "
              f"(run again with --debug for the traceback)")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
