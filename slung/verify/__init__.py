"""Closed-loop verification: fly a plan with the paper's geometric controllers (Section IV).

- :func:`verify` -- any flat reference (``FlatReference`` protocol) and vehicle;
- :func:`verify_file` -- a trajectory file OUT.csv + OUT.json;
- :func:`verify_result` -- a :class:`planner.result.PlanResult`.
"""

from .closed_loop import FIT_TOLERANCE, initial_state, verify, verify_file, verify_result
from .options import VerifyOptions
from .report import VERIFY_STATUSES, VerificationReport

__all__ = ["VerifyOptions", "VerificationReport", "VERIFY_STATUSES", "verify", "verify_file",
           "verify_result", "initial_state", "FIT_TOLERANCE"]
