r"""Adapters from a planned :class:`~planner.trajectory.FlatTrajectory` to other tools.

Nothing here imports a third-party simulator at module level: the adapters are plain
numpy/scipy objects that follow the other tool's conventions, and :func:`to_drake` imports
``pydrake`` only when called (a one-line :class:`~dynamics.errors.MissingDependencyError`
when it is missing).

- :class:`RotorpyTrajectory` -- rotorpy's trajectory protocol: ``update(t)`` returns the
  flat outputs ``x .. x_ddddot`` (position to snap) and ``yaw, yaw_dot, yaw_ddot`` of the
  quadrotor (default) or of the load. The quadrotor's jerk and snap are exact:
  :math:`x_Q^{(k)} = x_L^{(k)} - l q^{(k)}` with :math:`q^{(3)}, q^{(4)}` from the jet operator
  of the flatness map (:func:`dynamics.flatness.quadrotor_jet_function`).
- :class:`UdaanSetpoint` -- udaan's setpoint protocol: ``get(t) -> (pos, vel, acc)`` of the
  load (what udaan's controllers call as ``setpoint(t)``), and ``get_jet(t, order)``: the dict
  ``{"x", "dx", "d2x", ..., "d6x"}`` that ``udaan.utils.flat2state.Flat2State.quadrotor_payload``
  reads, plus the yaw jet ``"yaw", "dyaw", "d2yaw"``.
- :func:`to_scipy` -- the load spline as a ``scipy.interpolate.BSpline`` in seconds (same
  coefficients, knots scaled by the duration).
- :func:`to_drake` -- the load spline as a ``pydrake.trajectories.BsplineTrajectory``.

Time handling of the two setpoint adapters: ``t`` is clamped to ``[0, duration]`` (before the
start: the start; after the end: the end point, as sampled there) and ``t = +inf`` is the
final hover point: the end position and yaw with every derivative exactly zero (rotorpy
calls ``update(np.inf)`` to find where the flight ends). NaN is an
:class:`~dynamics.errors.InvalidInputError`.
"""

from __future__ import annotations

import math

import numpy as np

from dynamics.errors import InvalidInputError, import_optional

__all__ = ["RotorpyTrajectory", "UdaanSetpoint", "to_scipy", "to_drake", "BODIES"]

#: Bodies whose path :class:`RotorpyTrajectory` follows.
BODIES = ("quadrotor", "load")
#: Highest load derivative the flat trajectory provides (and :meth:`UdaanSetpoint.get_jet`).
MAX_LOAD_ORDER = 6


def _time(t, duration: float) -> tuple[float, bool]:
    """(clamped t, is_final_hover) for a scalar time."""
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise InvalidInputError(f"time must be a number of seconds, got {t!r}") from None
    if math.isnan(t):
        raise InvalidInputError("time must be a number of seconds, got nan")
    if t == math.inf:
        return duration, True
    return min(max(t, 0.0), duration), False


class RotorpyTrajectory:
    """A plan as a rotorpy trajectory (``rotorpy.trajectories`` protocol).

    Parameters
    ----------
    trajectory : FlatTrajectory
        The plan's flat outputs.
    params : VehicleParams or None
        The vehicle (needed for ``body="quadrotor"``: cable length and gravity).
    body : {"quadrotor", "load"}
        Whose path ``update`` returns.

    ``update(t)`` returns ``{"x", "x_dot", "x_ddot", "x_dddot", "x_ddddot"}`` as (3,) arrays
    (m, m/s, ..., m/s^4) and ``{"yaw", "yaw_dot", "yaw_ddot"}`` as floats (the plan's yaw
    flat output psi and its derivatives).
    """

    def __init__(self, trajectory, params=None, body: str = "quadrotor"):
        if body not in BODIES:
            raise InvalidInputError(f"body must be one of {', '.join(BODIES)}, got {body!r}")
        if body == "quadrotor" and params is None:
            raise InvalidInputError("body='quadrotor' needs the vehicle parameters (params=...)")
        self.trajectory = trajectory
        self.params = params
        self.body = body
        self.duration = float(trajectory.duration)
        self._map = None
        if body == "quadrotor":
            from dynamics.flatness import FlatnessMap

            self._map = FlatnessMap(params)

    def jet(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Position derivatives 0..4 (N, 3, 5) and yaw derivatives 0..2 (N, 3) at times ``t``
        (clamped to [0, duration], no hover substitution)."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        X, P = self.trajectory.flat_derivatives(t)
        if self._map is None:
            return np.asarray(X)[:, :, :5].copy(), np.asarray(P)
        return self._map.quadrotor_jet(X, P)["xQ_d"], np.asarray(P)

    def update(self, t) -> dict:
        """rotorpy's ``flat_output`` dict at time ``t`` (s)."""
        t, hover = _time(t, self.duration)
        X, P = self.jet(t)
        X, P = X[0], P[0]
        if hover:
            X = np.concatenate([X[:, :1], np.zeros((3, 4))], axis=1)
            P = np.array([P[0], 0.0, 0.0])
        keys = ("x", "x_dot", "x_ddot", "x_dddot", "x_ddddot")
        out = {k: X[:, i].copy() for i, k in enumerate(keys)}
        out.update(yaw=float(P[0]), yaw_dot=float(P[1]), yaw_ddot=float(P[2]))
        return out


class UdaanSetpoint:
    """A plan as an udaan setpoint of the load (payload) position.

    udaan's controllers call ``setpoint(t) -> (pos, vel, acc)``: assign ``sp.get`` (or ``sp``
    itself, which is callable) to e.g. ``QuadCSPayloadController.setpoint``. For udaan's
    flatness map, ``get_jet(t)`` gives the dict that
    ``Flat2State.quadrotor_payload(traj, mQ, mL, cable_len, J)`` reads: ``"x"`` (m),
    ``"dx"`` ... ``"d6x"`` (m/s^k), each a (3,) array, plus ``"yaw"``, ``"dyaw"``,
    ``"d2yaw"`` (floats; udaan itself holds ``b1d = e1``, i.e. yaw 0).
    """

    def __init__(self, trajectory):
        self.trajectory = trajectory
        self.duration = float(trajectory.duration)

    def _derivs(self, t):
        t, hover = _time(t, self.duration)
        X, P = self.trajectory.flat_derivatives(t)
        X, P = np.asarray(X)[0], np.asarray(P)[0]
        if hover:
            X = np.concatenate([X[:, :1], np.zeros((3, X.shape[1] - 1))], axis=1)
            P = np.array([P[0], 0.0, 0.0])
        return X, P

    def get(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pos, vel, acc)`` of the load at time ``t`` (s), each a (3,) array."""
        X, _ = self._derivs(t)
        return X[:, 0].copy(), X[:, 1].copy(), X[:, 2].copy()

    __call__ = get

    def get_jet(self, t, order: int = MAX_LOAD_ORDER) -> dict:
        """Load derivatives 0..``order`` (udaan keys ``x, dx, d2x, ...``) and the yaw jet."""
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or \
                not 0 <= int(order) <= MAX_LOAD_ORDER:
            raise InvalidInputError(
                f"order must be an integer in 0..{MAX_LOAD_ORDER}, got {order!r}")
        X, P = self._derivs(t)
        names = ["x", "dx"] + [f"d{k}x" for k in range(2, MAX_LOAD_ORDER + 1)]
        out = {names[k]: X[:, k].copy() for k in range(int(order) + 1)}
        out.update(yaw=float(P[0]), dyaw=float(P[1]), d2yaw=float(P[2]))
        return out


def _spline_data(trajectory):
    T = float(trajectory.duration)
    knots = np.asarray(trajectory.knots, dtype=float) * T   # 0 and 1 map exactly to 0 and T
    return knots, np.array(trajectory.control_points, dtype=float)


def to_scipy(trajectory):
    r"""The load path :math:`x_L(t)` as ``scipy.interpolate.BSpline`` (t in s, values in m).

    The same control points as coefficients on the knots scaled by the duration, so
    ``spl(t, nu=k)`` equals ``flat_derivatives(t)[0][..., k]`` to rounding;
    ``extrapolate=False`` (NaN outside [0, duration]). Yaw is not part of it.
    """
    from scipy.interpolate import BSpline

    knots, coeffs = _spline_data(trajectory)
    return BSpline(knots, coeffs, int(trajectory.degree), extrapolate=False)


def to_drake(trajectory):
    r"""The load path as ``pydrake.trajectories.BsplineTrajectory`` (needs ``drake``).

    ``BsplineTrajectory(BsplineBasis(order=degree + 1, knots), control_points)`` with the
    knots in seconds and each control point a (3, 1) array; ``value(t)`` is (3, 1) and
    ``EvalDerivative(t, k)`` the k-th derivative.
    """
    import_optional("pydrake", "drake", "to_drake()")
    from pydrake.math import BsplineBasis
    from pydrake.trajectories import BsplineTrajectory

    knots, coeffs = _spline_data(trajectory)
    basis = BsplineBasis(int(trajectory.degree) + 1, [float(k) for k in knots])
    return BsplineTrajectory(basis, [c.reshape(3, 1) for c in coeffs])
