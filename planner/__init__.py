"""planner -- the problem (mission, limits) and the two planning methods.

- :mod:`planner.mission`     -- validated mission dataclasses (the problem);
- :mod:`planner.limits`      -- THE table of limits: key, default, formula, scale;
- :mod:`planner.api`         -- :func:`plan`: the flat-output spline NLP (Ipopt);
- :mod:`planner.collocation` -- the full-state collocation baseline;
- :mod:`planner.result`      -- :class:`PlanResult`, the one result type of both.

The public names are imported lazily (PEP 562) so that ``import planner`` does not
load casadi. Reading and writing files is the application layer's (``slung.io``).
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> submodule that defines it
_LAZY = {
    "Mission": "mission", "Limits": "mission", "Objective": "mission", "Waypoint": "mission",
    "Obstacle": "mission", "mission_from_dict": "mission", "mission_to_dict": "mission",
    "plan": "api", "PlanResult": "api",
    "PlanOptions": "options",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'planner' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
