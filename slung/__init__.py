"""slung: the application layer over the science core (``dynamics``, ``planner``, ``controllers``).

Everything a user touches: the command line (:mod:`slung.cli`), files (:mod:`slung.io`:
mission TOML, trajectory CSV/JSON, the built-in example missions), closed-loop
verification (:mod:`slung.verify`) and plots (:mod:`slung.viz`). Dependencies point one
way: ``dynamics`` <- ``planner``, ``controllers`` <- ``slung``.

The public names below are imported lazily (PEP 562), so ``import slung`` and
``slung --help`` stay fast and do not load casadi until a plan is requested::

    from slung import load_mission, plan, write_plan, read_trajectory_files, verify_file
    result = plan(load_mission("mission.toml"))
    write_plan(result, "out.csv")           # out.csv + out.json, atomically
    report = verify_file("out.csv")
"""

from __future__ import annotations

import importlib
from typing import Any

from ._version import __version__

# public name -> module that defines it
_LAZY = {
    "Mission": "planner.mission", "Limits": "planner.mission", "Objective": "planner.mission",
    "Waypoint": "planner.mission", "Obstacle": "planner.mission",
    "mission_from_dict": "planner.mission", "mission_to_dict": "planner.mission",
    "load_mission": "slung.io.mission_toml", "mission_from_toml_string": "slung.io.mission_toml",
    "mission_to_toml_string": "slung.io.mission_toml",
    "CSV_COLUMNS": "slung.io.trajectory_files", "TrajectoryFile": "slung.io.trajectory_files",
    "write_trajectory_files": "slung.io.trajectory_files",
    "read_trajectory_files": "slung.io.trajectory_files",
    "write_plan": "slung.io.trajectory_files",
    "plan": "planner.api", "PlanResult": "planner.api", "PlanOptions": "planner.options",
    "list_examples": "slung.io.examples", "example_text": "slung.io.examples",
    "load_example": "slung.io.examples",
    "VerifyOptions": "slung.verify", "VerificationReport": "slung.verify",
    "verify": "slung.verify", "verify_file": "slung.verify", "verify_result": "slung.verify",
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'slung' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
