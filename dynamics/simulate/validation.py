"""Argument checks of :func:`dynamics.simulate.simulate` (initial state, options)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from ..errors import InvalidInputError
from ..models import slack_from_full, taut_from_full
from ..params import VehicleParams
from ..so3 import orthogonality_error, project_to_so3
from ..state import IDX_R, MODES, N_FULL, N_STATE, S_XL, S_XQ, T_OMEGA, T_Q, TAUT


def _check_positive(name: str, value: Any) -> float:
    """``float(value)`` for a finite number > 0, else :class:`InvalidInputError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidInputError(f"{name} must be a positive number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise InvalidInputError(f"{name} must be a finite number > 0, got {v!r}")
    return v


def _check_bool(name: str, value: Any) -> bool:
    if value not in (True, False):
        raise InvalidInputError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _initial_native(params: VehicleParams, x0: Any, mode0: Any) -> np.ndarray:
    """Native 24-state of ``mode0`` from ``x0`` (native or full layout), checked and projected.

    ``R`` must be a rotation to 1e-6 (re-projected onto SO(3)); taut: ``q`` a unit vector to
    1e-6 (re-normalised, the part of ``omega`` along ``q`` removed, keeping ``omega . q = 0`` of
    eqs. 5-10); slack: ``0 < |x_L - x_Q| <= l``.
    """
    if not isinstance(mode0, str) or mode0 not in MODES:
        raise InvalidInputError(f"mode0 must be one of {', '.join(MODES)}; got {mode0!r}")
    try:
        x = np.array(x0, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"x0 must be a numeric vector of length {N_STATE} (native layout of mode0) "
            f"or {N_FULL} (full layout)") from None
    if x.ndim != 1 or x.size not in (N_STATE, N_FULL):
        raise InvalidInputError(
            f"x0 must have shape ({N_STATE},) (native layout of mode0) or ({N_FULL},) "
            f"(full layout), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InvalidInputError("x0 has non-finite entries")
    if x.size == N_FULL:
        x = taut_from_full(x) if mode0 == TAUT else slack_from_full(x)
    R = x[IDX_R].reshape(3, 3)
    err = orthogonality_error(R)
    if err > 1e-6 or np.linalg.det(R) <= 0:
        raise InvalidInputError(
            f"x0: R must be a rotation matrix (||R^T R - I|| <= 1e-6, det > 0), "
            f"got ||R^T R - I|| = {err:.3g}")
    x[IDX_R] = project_to_so3(R).reshape(9)
    l = params.cable_length
    if mode0 == TAUT:
        nq = float(np.linalg.norm(x[T_Q]))
        if abs(nq - 1.0) > 1e-6:
            raise InvalidInputError(f"x0: q must be a unit vector (taut mode), got |q| = {nq:.9g}")
        q = x[T_Q] / nq
        x[T_Q] = q
        x[T_OMEGA] -= np.dot(x[T_OMEGA], q) * q     # only the part of omega normal to q moves q
    else:
        r = float(np.linalg.norm(x[S_XL] - x[S_XQ]))
        if r > l * (1.0 + 1e-9):
            raise InvalidInputError(
                f"x0: |x_L - x_Q| = {r:.9g} m exceeds the cable length l = {l:g} m (slack mode)")
        if r < 1e-9 * l:
            raise InvalidInputError("x0: load and quadrotor coincide (slack mode)")
    return x


class _Options(NamedTuple):
    """Checked scalar options of :func:`dynamics.simulate.simulate`."""

    t_final: float
    dt: float
    record_every: int
    divergence_limit: float
    use_fast: bool
    jit: bool
    allow_negative_thrust: bool


def _check_options(controller, t_final, dt, record_every, divergence_limit, progress, fast,
                   jit, allow_negative_thrust) -> _Options:
    """Check the controller and the scalar options of ``simulate`` (in signature order)."""
    if not callable(controller):
        raise InvalidInputError(
            f"controller must be callable as controller(t, state) -> u, got "
            f"{type(controller).__name__}")
    t_final = _check_positive("t_final", t_final)
    dt = _check_positive("dt", dt)
    if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)) \
            or record_every < 1:
        raise InvalidInputError(f"record_every must be an integer >= 1, got {record_every!r}")
    divergence_limit = _check_positive("divergence_limit", divergence_limit)
    if progress is not None and not callable(progress):
        raise InvalidInputError("progress must be None or a callable progress(t_sim, t_final)")
    if fast not in (None, True, False):
        raise InvalidInputError(f"fast must be None, True or False, got {fast!r}")
    jit = _check_bool("jit", jit)
    allow_negative_thrust = _check_bool("allow_negative_thrust", allow_negative_thrust)
    has_fast = callable(getattr(controller, "casadi_law", None)) and \
        callable(getattr(controller, "reference_values", None))
    if fast is True and not has_fast:
        raise InvalidInputError(
            "fast=True needs a controller with casadi_law() and reference_values(t) methods")
    use_fast = has_fast if fast is None else bool(fast)
    return _Options(t_final, dt, int(record_every), divergence_limit, use_fast, jit,
                    allow_negative_thrust)
