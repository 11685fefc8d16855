"""Public planning API: ``plan(mission, options=None, *, progress=None) -> PlanResult``.

``plan`` solves the spline NLP of :mod:`planner.nlp` over the flat outputs
(load position, yaw; paper Section III) with Ipopt, checks the result densely through the
flatness map, and returns a frozen :class:`PlanResult`; failures raise
:class:`dynamics.errors.InfeasibleError` or :class:`dynamics.errors.SolverError` carrying
Ipopt's status and the worst violated constraint.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

from . import solve as _solve
from .nlp import ProgressCallback
from .options import PlanOptions
from .result import PlanResult
from .trajectory import FlatTrajectory

__all__ = ["plan", "PlanOptions", "PlanResult", "FlatTrajectory"]


def plan(mission, options: PlanOptions | None = None, *, progress=None) -> PlanResult:
    """Plan a trajectory for ``mission`` (see the module docstring).

    Ctrl-C (SIGINT) during the call raises :class:`KeyboardInterrupt` within about one Ipopt
    iteration (:func:`interruptible`), also from inside a solve, where casadi would otherwise
    swallow it; the solver cache stays valid, so a later ``plan()`` works as usual.
    """
    with interruptible():
        return _solve.plan(mission, options, progress=progress)


def _inside_casadi(frame) -> bool:
    """Whether the interrupted Python code runs inside a casadi call (an Ipopt callback)."""
    while frame is not None:
        if str(frame.f_globals.get("__name__", "")).split(".")[0] == "casadi":
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGINT handling around a planning call (main thread only; the previous handler is
    restored on exit).

    Outside casadi the handler raises :class:`KeyboardInterrupt` at once (the default
    behaviour). Inside a casadi call (Ipopt's iteration or Hessian callbacks, the only
    Python code that runs during a solve) an exception would be swallowed, so the handler
    only asks the iteration callback to stop Ipopt (:meth:`ProgressCallback.request_stop`:
    status User_Requested_Stop at the next iteration); the interrupt is raised as soon as
    the solver returns. Not installed when SIGINT is ignored (``nohup``, background jobs) or
    outside the main thread (Ctrl-C then only reaches the solver after it returns).
    """
    def handler(signum, frame):
        if _inside_casadi(frame):
            ProgressCallback.request_stop()
            return
        ProgressCallback.clear_stop()
        raise KeyboardInterrupt

    ProgressCallback.clear_stop()          # nothing stale from an earlier call
    previous = None
    if threading.current_thread() is threading.main_thread():
        current = signal.getsignal(signal.SIGINT)
        if current is not signal.SIG_IGN:
            previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    except BaseException:
        # a stopped solve may have ended in a SolverError (or the solver returned before
        # the stop surfaced): the interrupt wins
        if ProgressCallback.clear_stop():
            raise KeyboardInterrupt from None
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if ProgressCallback.clear_stop():
        raise KeyboardInterrupt
