"""Stopping a running Ipopt solve from a SIGINT handler (issue 14, Ctrl-C in ``plan()``).

casadi turns anything raised inside Ipopt's iteration callback into the status
User_Requested_Stop and swallows it (measured with casadi 3.8.2: a ``KeyboardInterrupt``
raised there never reaches the caller), so Ctrl-C cannot surface from inside a solve. Instead
:func:`planner.api.interruptible`'s handler calls :meth:`StopRequest.request`; the iteration
callback (:class:`planner.nlp.ProgressCallback`, a :class:`StopRequest`) then returns 1 at
the next iteration, which stops Ipopt, and the next assignment of its ``target`` -- made by
``solve_nlp`` right after the solver returns (``target = None``) and before every solve --
raises ``KeyboardInterrupt`` from plain Python code and clears the request: no state
outlives the interrupt.
"""

from __future__ import annotations

import threading

__all__ = ["StopRequest"]


class StopRequest:
    """Mixin of the Ipopt iteration callbacks: the stop request of the main thread.

    Signal handlers run in the main thread, so the request stops the solves of the main
    thread only (a solve in another thread is not affected).
    """

    #: ident of the thread whose solves are to stop, or None (class-level: every solver)
    _thread: int | None = None

    @classmethod
    def request(cls) -> None:
        """Make the calling thread's running solve stop at its next iteration (then raise,
        see above)."""
        StopRequest._thread = threading.get_ident()

    @classmethod
    def clear(cls) -> bool:
        """Clear the calling thread's request; returns whether one was pending."""
        pending = StopRequest._thread == threading.get_ident()
        if pending:
            StopRequest._thread = None
        return pending

    @staticmethod
    def stop_now() -> bool:
        """Whether the solve running in this thread is to stop (checked every iteration)."""
        return StopRequest._thread is not None and StopRequest._thread == threading.get_ident()

    @property
    def target(self):
        """The progress callable of the running solve (None when idle)."""
        return self.__dict__.get("_target")

    @target.setter
    def target(self, value) -> None:
        self.__dict__["_target"] = value
        if StopRequest.stop_now():
            self.__dict__["_target"] = None
            StopRequest.clear()
            raise KeyboardInterrupt("planning interrupted")
