"""Public planning API: ``plan(mission, options=None, *, progress=None) -> PlanResult``.

``plan`` solves the spline NLP of :mod:`planner.nlp` over the flat outputs
(load position, yaw; paper Section III) with Ipopt, checks the result densely through the
flatness map, and returns a frozen :class:`PlanResult`; failures raise
:class:`dynamics.errors.InfeasibleError` or :class:`dynamics.errors.SolverError` carrying
Ipopt's status and the worst violated constraint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
from typing import Iterator

from . import solve as _solve
from .interrupt import StopRequest
from .ipopt import pin_blas_threads
from .options import PlanOptions
from .result import PlanResult
from .trajectory import FlatTrajectory

__all__ = ["plan", "PlanOptions", "PlanResult", "FlatTrajectory"]


def plan(mission, options: PlanOptions | None = None, *, progress=None) -> PlanResult:
    """Plan a trajectory for ``mission``: the load path (:func:`planner.solve.plan`), then,
    with ``options.yaw == "min_torque"``, the yaw stage (:func:`planner.yaw.plan_yaw`: the yaw
    re-planned for the least yaw torque on the planned load path; if that solve or its dense
    check fails the profile yaw is kept; ``stats["yaw"]`` reports it).

    Ctrl-C (SIGINT) during the call raises :class:`KeyboardInterrupt` within about one Ipopt
    iteration (:func:`interruptible`), also from inside a solve, where casadi would otherwise
    swallow it; the solver cache stays valid, so a later ``plan()`` works as usual.
    """
    _check_grid_size(mission, options)
    pin_blas_threads()
    with interruptible():
        res = _solve.plan(mission, options, progress=progress)
        opts = res.options
        if opts.yaw != "min_torque":      # "joint": planned inside the NLP already
            return res
        from .yaw import plan_yaw

        traj, report = plan_yaw(res, opts)
    stats = dict(res.stats, yaw=report)
    if traj is None:
        return dataclasses.replace(res, stats=stats)
    if "dense_check_margins" in report:
        stats["dense_check_margins"] = report["dense_check_margins"]
    return dataclasses.replace(res, trajectory=traj, stats=stats)


def _check_grid_size(mission, options) -> None:
    """Refuse, before solving, a fixed duration whose CSV (``sample_dt``) or dense check
    (``dense_dt``) grid would be unreasonably large (:func:`sample_grid_error`); the solve
    itself does not grow with the duration (its samples follow the spline's knot spans)."""
    from dynamics.errors import InvalidInputError

    from .result_base import sample_grid_error

    try:
        opts = options
        if opts is None:
            extra = dict(getattr(mission, "planner_options", None) or {})
            opts = PlanOptions().replace(**extra) if extra else PlanOptions()
        obj = mission.objective
        T = obj.duration if obj.mode == "fixed_time" else mission.waypoints[-1].time
        T, sample_dt, dense_dt = float(T), float(opts.sample_dt), float(opts.dense_dt)
    except (AttributeError, IndexError, TypeError, ValueError, InvalidInputError):
        return          # not a fixed duration, or invalid input that plan() reports itself
    msg = sample_grid_error(T, sample_dt, dense_dt) if T > 0 else None
    if msg:
        raise InvalidInputError(f"{getattr(mission, 'name', 'mission')}: {msg}")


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
    only asks the iteration callback to stop Ipopt (:class:`planner.interrupt.StopRequest`:
    status User_Requested_Stop at the next iteration); the interrupt is raised as soon as
    the solver returns. Not installed when SIGINT is ignored (``nohup``, background jobs) or
    outside the main thread (Ctrl-C then only reaches the solver after it returns).
    """
    def handler(signum, frame):
        if _inside_casadi(frame):
            StopRequest.request()
            return
        StopRequest.clear()
        raise KeyboardInterrupt

    StopRequest.clear()          # nothing stale from an earlier call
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
        if StopRequest.clear():
            raise KeyboardInterrupt from None
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if StopRequest.clear():
        raise KeyboardInterrupt
