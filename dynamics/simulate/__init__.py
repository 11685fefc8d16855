"""Hybrid simulator of the quadrotor with a cable-suspended load (paper Section II-C).

The state lives in the native 24-vector of its mode (taut :math:`X_n`, eqs. 5-10, or slack
:math:`X_z`, eqs. 12-14; layouts in :mod:`dynamics.state`). Integration is fixed-step classical
RK4 with the input held constant over each step (zero-order hold, evaluated at the step start, as
a digital controller), followed by a projection onto the manifold:

- taut: ``q <- q/|q|``, ``omega <- omega - (omega . q) q`` (keeps ``omega . q = 0``);
- both: ``R`` replaced by its orthogonal polar factor (Newton-Schulz iterations,
  :func:`dynamics.so3.project_to_so3_ca`), so ``| |q| - 1 |`` and ``||R^T R - I||`` stay at
  machine precision.

Mode switches (guards of the paper's hybrid model) are located *inside* the step by root finding
(Brent's method) on the sub-step length ``s`` of an RK4 step taken from the step start:

- taut -> slack when the tension ``T(x, u)`` (:func:`dynamics.models.taut_tension`, ``u`` held)
  crosses 0; identity map;
- slack -> taut when ``|x_L - x_Q|`` crosses ``l`` while separating; inelastic impulse along the
  cable (:func:`dynamics.models.retaut_reset`).

The rest of the step is integrated in the new mode with the same held input. At most
``MAX_EVENTS_PER_STEP`` switches are processed per step (chattering guard).

Controllers are callables ``u = controller(t, state)`` with ``state`` a :class:`HybridState`.
If the controller also provides ``casadi_law()`` and ``reference_values(t)``, a fast path fuses
controller, RK4 step and projection into one casadi Function evaluated in chunks with
``mapaccum`` (see :func:`simulate`). A negative thrust command raises
:class:`dynamics.errors.SimulationError` unless ``simulate(..., allow_negative_thrust=True)``.

Modules:

- :mod:`.result`     -- :class:`HybridState`, :class:`Event`, :class:`SimulationResult`;
- :mod:`.steps`      -- casadi RK4 step / projection / guard expressions, :func:`step_function`,
  full-state conversion;
- :mod:`.core`       -- single-step hybrid advance: event location and mode switching;
- :mod:`.fused`      -- fast path: fused controller + step Functions, their bounded cache
  (:class:`~dynamics.simulate.fused.FusedLawCache`) and the JIT compilation;
- :mod:`.validation` -- argument checks;
- :mod:`.run`        -- the generic and fast loops and :func:`simulate`.
"""

from .core import EVENT_XTOL as EVENT_XTOL
from .core import MAX_EVENTS_PER_STEP
from .core import SLACK_TOL_REL as SLACK_TOL_REL
from .fused import jit_cache_dir
from .result import STATUSES, Event, HybridState, SimulationResult
from .run import CHUNK_STEPS as CHUNK_STEPS
from .run import SINGLE_AFTER_INTERRUPT as SINGLE_AFTER_INTERRUPT
from .run import simulate
from .steps import BufferedFunction, step_function

# The tuning constants CHUNK_STEPS, SINGLE_AFTER_INTERRUPT, SLACK_TOL_REL and EVENT_XTOL stay
# importable from here (explicit re-exports above), as before the split, outside __all__.
__all__ = ["HybridState", "Event", "SimulationResult", "simulate", "STATUSES", "BufferedFunction",
           "MAX_EVENTS_PER_STEP", "step_function", "jit_cache_dir"]
