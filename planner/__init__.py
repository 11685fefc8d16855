"""slung.planner -- missions, the spline NLP planner, trajectory files and the CLI.

The public names below are imported lazily (PEP 562), so ``import planner`` and
``slung --help`` stay fast and do not load casadi until a plan is requested::

    from planner import load_mission, plan
    result = plan(load_mission("mission.toml"))
    result.to_csv("out.csv")           # out.csv + out.json

See ``shared/spec/interfaces.md`` for the file formats.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> submodule that defines it
_LAZY = {
    "Mission": "mission", "Limits": "mission", "Objective": "mission", "Waypoint": "mission",
    "Obstacle": "mission", "load_mission": "mission", "mission_from_toml_string": "mission",
    "mission_from_dict": "mission", "mission_to_dict": "mission",
    "mission_to_toml_string": "mission",
    "CSV_COLUMNS": "csvio", "TrajectoryFile": "csvio", "write_trajectory_files": "csvio",
    "read_trajectory_files": "csvio",
    "plan": "api", "PlanResult": "api",
    "PlanOptions": "options",
    "list_examples": "examples", "example_text": "examples", "load_example": "examples",
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'planner' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
