"""Shared pieces of the ``slung`` command line: exit codes, one-line messages, the parser.

Errors are one line on stderr, ``slung: error: ...`` (``--debug`` shows the
traceback), with distinct exit codes (:data:`EXIT_CODES`):

====  ==================================================================
0     success
1     unexpected internal error (run again with --debug)
2     usage error (bad command line)
3     invalid input: mission, CSV, parameters, options, unwritable output,
      an engine that cannot be imported (verify --engine mujoco without mujoco)
4     infeasible mission or solver failure (status and worst violation)
5     closed-loop verification failed (or its simulation could not run)
130   interrupted (Ctrl-C); no partial output files
====  ==================================================================
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import signal
import sys
import time
import warnings
from typing import Any, Callable, Iterator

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


class _InfoHandler(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        info(one_line(record.getMessage()))


@contextlib.contextmanager
def core_messages(quiet: bool = False) -> Iterator[None]:
    """Messages of the core on stderr as one ``slung: ...`` line each while a command runs:
    its ``slung.*`` log records at INFO (e.g. the one-time compile of
    :mod:`dynamics.native`), unless ``quiet``, and its warnings (always, as
    ``slung: warning: ...``, never Python's two-line form)."""
    logger = logging.getLogger("slung")
    handler = None
    if not quiet:
        handler = _InfoHandler(logging.INFO)
        logger.addHandler(handler)
    old_level = logger.level
    logger.setLevel(logging.INFO)
    old_show = warnings.showwarning

    def show(message: Any, category: Any, filename: Any, lineno: Any, file: Any = None,
             line: Any = None) -> None:
        text = one_line(message)
        text = text[len(PROG) + 2:] if text.startswith(f"{PROG}: ") else text
        print(f"{PROG}: warning: {text}", file=sys.stderr, flush=True)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = old_show
        logger.setLevel(old_level)
        if handler is not None:
            logger.removeHandler(handler)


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


def failure_message(exc: BaseException) -> str:
    msg = one_line(exc)
    status = getattr(exc, "status", None)
    worst = _violation_text(getattr(exc, "worst_violation", None))
    extra = []
    if status and str(status) not in msg:
        extra.append(f"status {status}")
    if worst and "worst violation" not in msg.lower():
        extra.append(f"worst violation: {worst}")
    return msg + (f" ({'; '.join(extra)})" if extra else "")


class Parser(argparse.ArgumentParser):
    """argparse with one-line ``slung: error: ...`` usage errors (exit 2)."""

    def error(self, message: str):  # noqa: D102 - argparse API
        hint = f" (see '{self.prog} --help')"
        self.exit(EXIT_USAGE, f"{PROG}: error: {one_line(message)}{hint}\n")


def progress_printer(min_interval: float = 0.5) -> Callable[..., None]:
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
def exit_on_interrupt() -> Iterator[None]:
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

    # (no yield inside the try below: an error of the block that subclasses ValueError, e.g.
    # InvalidInputError, would be caught there and the generator would yield twice)
    try:
        # started with SIGINT ignored (nohup, background job): keep it so
        install = signal.getsignal(signal.SIGINT) is not signal.SIG_IGN
        previous = signal.signal(signal.SIGINT, handler) if install else None
    except ValueError:  # not the main thread: keep the default behaviour
        install = False
    if not install:
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class UsageError(Exception):
    """A command-line combination argparse cannot express (exit 2)."""



def run_tool(prog: str, fn: Callable[[], Any]) -> int:
    """Run a tool's entry (``python -m benchmarks...``) with the exit-code table above.

    ``fn()`` returns an exit code (``None`` = :data:`EXIT_OK`); a typed input error becomes
    ``<prog>: error: <message>`` and :data:`EXIT_INVALID`, any other ``SlungError``
    :data:`EXIT_INFEASIBLE`, Ctrl-C ``<prog>: interrupted`` and :data:`EXIT_INTERRUPTED`.
    """
    from dynamics.errors import InvalidInputError, SlungError

    try:
        rc = fn()
    except InvalidInputError as exc:
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_INVALID
    except SlungError as exc:
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_INFEASIBLE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK if rc is None else int(rc)
