"""slung.dynamics: the quadrotor / cable-suspended-load model of Sreenath, Lee, Kumar (2013).

Submodules (imported lazily so that light-weight users such as the CLI's argument
parsing do not pay for casadi):

- :mod:`dynamics.params`     -- :class:`VehicleParams`
- :mod:`dynamics.errors`     -- exception hierarchy
- :mod:`dynamics.state`      -- state-vector layouts
- :mod:`dynamics.models`     -- taut (eqs. 5-10) and slack (12-14) dynamics, re-taut reset
- :mod:`dynamics.flatness`   -- differential-flatness map (Section III)
- :mod:`dynamics.references` -- analytic flat-output references (eq. 46, ...)
- :mod:`dynamics.simulate`   -- hybrid simulator
"""

from importlib import import_module

from .errors import (
    InfeasibleError,
    InvalidInputError,
    MissionError,
    SimulationError,
    SlungError,
    SolverError,
    TrajectoryFileError,
)
from .params import VehicleParams

_LAZY = {
    "FlatnessMap": "flatness", "flatness_function": "flatness", "params_vector": "flatness",
    "CircularLoadTrajectory": "references", "SumOfSinesTrajectory": "references",
    "HoverReference": "references", "simulate": "simulate", "SimulationResult": "simulate",
    "HybridState": "simulate",
}

__all__ = ["VehicleParams", "SlungError", "InvalidInputError", "MissionError",
           "TrajectoryFileError", "InfeasibleError", "SolverError", "SimulationError",
           *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
