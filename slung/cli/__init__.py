"""The ``slung`` command line.

Subcommands register through :data:`COMMANDS`, the ONLY place to touch when a
command is added: each entry names a module (``"slung.cli.verify"``) or an object in
a module (``"slung.cli.plan:PlanCommand"``), one module per subcommand, imported
when the parser is built (a failing import is an error, never a silently missing
command), and each provides

- ``add_parser(subparsers)`` -- add one or more subparsers (``subparsers.add_parser``);
- ``run(args) -> int``       -- execute; return the exit code.

Modules listed here must keep their top level light (no casadi/matplotlib
import): ``slung --help`` imports all of them. Import heavy things inside ``run``.

Errors are one line on stderr, ``slung: error: ...`` (``--debug`` shows the
traceback), with the distinct exit codes of :mod:`slung.cli.common` (:data:`EXIT_CODES`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback
from typing import Any, Sequence

#: Set to 1 (unless the user set it) before numpy loads: numpy's OpenBLAS starts its thread
#: pool at import, which cost ~40 ms of CPU and ~80 ms of wall time of every command on the
#: 2-core machine (measured: ``import slung.cli`` 130-155 -> 82-100 ms CPU); the command
#: line's linear algebra is small, one thread is also what :mod:`planner.ipopt` pins for
#: CasADi's OpenBLAS under Ipopt (the same variable, ``planner.ipopt.BLAS_THREADS_ENV``),
#: and numpy's sums then do not depend on the core count either.
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"
os.environ.setdefault(BLAS_THREADS_ENV, "1")

from dynamics.errors import (  # noqa: E402 - after the thread count
    InfeasibleError,
    InvalidInputError,
    SimulationError,
    SlungError,
    SolverError,
)

from .common import (  # noqa: E402, F401 - the CLI's public helpers, re-exported
    EXIT_CODES,
    EXIT_INFEASIBLE,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_INVALID,
    EXIT_OK,
    EXIT_USAGE,
    EXIT_VERIFY_FAILED,
    PROG,
    Parser,
    UsageError,
    core_messages,
    error,
    failure_message,
    info,
    one_line,
)

#: The registered subcommands, in help order.
COMMANDS: tuple[Any, ...] = (
    "slung.cli.plan:PlanCommand",
    "slung.cli.plan:ExamplesCommand",
    "slung.cli.verify",
    "slung.cli.sweep",
    "slung.cli.plot",
    "slung.cli.export",
    "slung.cli.bench",
)


def _load_command(entry: Any) -> Any:
    if not isinstance(entry, str):
        return entry          # an object with add_parser/run (tests, plug-ins)
    module, _, attr = entry.partition(":")
    mod = importlib.import_module(module)
    return getattr(mod, attr) if attr else mod


def build_parser() -> argparse.ArgumentParser:
    """The full ``slung`` parser with every registered subcommand."""
    from slung import __version__

    parser = Parser(prog=PROG, description="Plan and verify aggressive trajectories for a "
                     "quadrotor with a cable-suspended load (Sreenath, Lee, Kumar 2013).",
                     epilog="exit codes: " + ", ".join(f"{k} {v}" for k, v in EXIT_CODES.items()))
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for entry in COMMANDS:
        try:
            cmd = _load_command(entry)
            before = set(sub.choices)
            cmd.add_parser(sub)
            run = cmd.run
        except Exception as exc:
            raise RuntimeError(f"command module {entry!r} failed to load: "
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
        with core_messages(bool(getattr(args, "quiet", False))):
            return int(run(args))
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        error("interrupted")
        return EXIT_INTERRUPTED
    except UsageError as exc:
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
        error(f"{kind}: {failure_message(exc)}")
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
