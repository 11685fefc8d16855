"""Closed-loop verification: fly a plan with the paper's geometric controllers (Section IV).

- :func:`verify` -- any flat reference (``FlatReference`` protocol) and vehicle;
- :func:`verify_file` -- a trajectory file OUT.csv + OUT.json;
- :func:`verify_result` -- a :class:`planner.result.PlanResult`;
- :func:`load_flight_file` -- what :func:`verify_file` flies (load once, fly many times).
"""

from .closed_loop import (
    FIT_TOLERANCE,
    initial_state,
    load_flight_file,
    verify,
    verify_file,
    verify_result,
)
from .options import VerifyOptions
from .report import VERIFY_STATUSES, VerificationReport

__all__ = ["VerifyOptions", "VerificationReport", "VERIFY_STATUSES", "verify", "verify_file",
           "verify_result", "load_flight_file", "initial_state", "FIT_TOLERANCE"]
