"""Hybrid simulator of the quadrotor with a cable-suspended load (paper Section II-C).

The implementation lives in :mod:`dynamics.simulate.run`; this package re-exports its public
names.
"""

from .run import CHUNK_STEPS as CHUNK_STEPS
from .run import EVENT_XTOL as EVENT_XTOL
from .run import (
           MAX_EVENTS_PER_STEP,
           STATUSES,
           Event,
           HybridState,
           SimulationResult,
           jit_cache_dir,
           simulate,
           step_function,
)
from .run import SINGLE_AFTER_INTERRUPT as SINGLE_AFTER_INTERRUPT
from .run import SLACK_TOL_REL as SLACK_TOL_REL

__all__ = ["HybridState", "Event", "SimulationResult", "simulate", "STATUSES",
           "MAX_EVENTS_PER_STEP", "step_function", "jit_cache_dir"]
