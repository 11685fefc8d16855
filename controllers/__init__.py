"""Geometric controllers of Sreenath, Lee, Kumar (2013), Section IV.

- :class:`AttitudeController` -- quadrotor attitude, eq. (21) (Prop. 1);
- :class:`LoadAttitudeController` -- load attitude, eqs. (25)-(32) (Prop. 2);
- :class:`LoadPositionController` -- load position, eqs. (36)-(38) (Prop. 3, Fig. 2);
- :class:`QuadPositionController` -- quadrotor position (Lee, Leok, McClamroch 2010), slack;
- :class:`HybridController` -- load position when taut, quadrotor position when slack;

Every controller is ONE SX ``casadi.Function`` ``law(t, x_full[30], taut, ref[24]) -> u[4]``
(:meth:`casadi_law`) with :meth:`reference_values`, so :func:`dynamics.simulate.simulate`
uses its fused fast path; ``controller(t, state)`` evaluates the same Function.
"""

import importlib

#: Public name -> submodule (imported lazily: ``import controllers`` does not load casadi).
_EXPORTS = {
    "AttitudeController": "attitude", "LoadAttitudeController": "load_attitude",
    "LoadPositionController": "load_position", "QuadPositionController": "quad_position",
    "HybridController": "hybrid",
    "AttitudeGains": "gains", "LoadAttitudeGains": "gains", "LoadPositionGains": "gains",
    "QuadPositionGains": "gains", "ControllerOptions": "gains",
}
__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
