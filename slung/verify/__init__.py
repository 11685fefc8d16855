"""Closed-loop verification: fly a plan with the paper's geometric controllers (Section IV).

- :func:`verify` -- any flat reference (``FlatReference`` protocol) and vehicle;
- :func:`verify_file` -- a trajectory file OUT.csv + OUT.json;
- :func:`verify_result` -- a :class:`planner.result.PlanResult`;
- :func:`compare_engines` / :func:`compare_file` -- fly in both engines, compare load paths.
- :func:`load_flight_file` -- what :func:`verify_file` flies (load once, fly many times).

``VerifyOptions(engine="mujoco")`` flies in MuJoCo (:mod:`slung.verify.mujoco_engine`) instead of
the builtin hybrid simulator; the report is the same.
"""

from .closed_loop import (
    FIT_TOLERANCE,
    initial_state,
    load_flight_file,
    verify,
    verify_file,
    verify_result,
)
from .compare import EngineComparison, compare_engines, compare_file, load_path_difference
from .options import ENGINES, MujocoOptions, VerifyOptions
from .report import VERIFY_STATUSES, VerificationReport

__all__ = ["VerifyOptions", "MujocoOptions", "ENGINES", "VerificationReport", "VERIFY_STATUSES",
           "verify", "verify_file", "verify_result", "initial_state", "FIT_TOLERANCE",
           "EngineComparison", "compare_engines", "compare_file", "load_path_difference",
           "load_flight_file"]
