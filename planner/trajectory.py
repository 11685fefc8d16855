r"""The planned flat-output trajectory: an exact spline representation (FlatReference).

:class:`FlatTrajectory` holds the load-position B-spline in normalised time
:math:`\tau = t/T` (control points in m), the duration ``T`` (s) and the yaw profile
(breakpoints in :math:`\tau`, values in rad). It implements the ``FlatReference``
protocol of ``ARCHITECTURE.md`` (``duration``, ``flat_derivatives(t)``) and serialises
losslessly to a JSON-safe dict (floats written with ``repr`` round-trip exactly), so a
trajectory rebuilt from a sidecar JSON reproduces every sample bit-for-bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynamics.errors import TrajectoryFileError

from .spline import (
    basis_matrix,
    clamped_uniform_knots,
    deboor_derivatives,
    derivative_gram,
    yaw_profile,
)

__all__ = ["FlatTrajectory"]

#: ``type`` tag written by :meth:`FlatTrajectory.to_dict`.
TRAJECTORY_TYPE = "bspline_tau"

#: Largest yaw misfit (rad) accepted when a CSV's yaw is fitted (0.06 deg: far below what
#: the tracking tolerances can notice; a planner's smooth yaw fits to ~1e-9 rad).
YAW_FIT_TOLERANCE = 1e-3


def _ro(a) -> np.ndarray:
    # C-contiguous copy: numpy's summation order (hence the last bit) can depend on the
    # memory layout, and from_dict must reproduce every sample bit-for-bit
    a = np.array(a, dtype=float, order="C", copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class FlatTrajectory:
    r"""Load position :math:`x_L(t)` and yaw :math:`\psi(t)` on :math:`[0, T]`.

    Parameters
    ----------
    duration : float
        :math:`T` in s, > 0.
    degree : int
        B-spline degree (>= 7 so that :math:`x_L \in C^6`).
    knots : ndarray, shape (n_ctrl + degree + 1,)
        Clamped knot vector on [0, 1] (normalised time).
    control_points : ndarray, shape (n_ctrl, 3)
        Control points in m; :math:`x_L^{(k)}(t) = T^{-k} \sum_i P_i B_i^{(k)}(t/T)`.
    yaw_breaks : ndarray, shape (K,)
        Normalised times of the yaw breakpoints (0 first, 1 last).
    yaw_values : ndarray, shape (K,)
        Yaw in rad at the breakpoints (C^2 quintic-smoothstep profile between them,
        :func:`planner.spline.yaw_profile`).
    yaw_control_points : ndarray, shape (n_ctrl,), optional
        When given, the yaw is a B-spline on the same knots and degree as :math:`x_L`,
        :math:`\psi^{(k)}(t) = T^{-k} \sum_i c_i B_i^{(k)}(t/T)` (rad), and the breakpoints
        only record its end values (a free yaw, or one fitted to a CSV).
    """

    duration: float
    degree: int
    knots: np.ndarray
    control_points: np.ndarray
    yaw_breaks: np.ndarray
    yaw_values: np.ndarray
    yaw_control_points: np.ndarray | None = None

    def __post_init__(self) -> None:
        T = float(self.duration)
        if not (math.isfinite(T) and T > 0):
            raise TrajectoryFileError(f"trajectory duration must be finite and > 0, got {T!r}")
        object.__setattr__(self, "duration", T)
        d = int(self.degree)
        if d < 7:
            raise TrajectoryFileError(f"spline degree must be >= 7 (C^6 load path), got {d}")
        object.__setattr__(self, "degree", d)
        k = _ro(self.knots)
        P = _ro(self.control_points)
        if P.ndim != 2 or P.shape[1] != 3 or k.ndim != 1 or k.size != P.shape[0] + d + 1:
            raise TrajectoryFileError(
                f"inconsistent spline: {k.size} knots, control points {P.shape}, degree {d}")
        if np.any(np.diff(k) < 0) or k[0] != 0.0 or k[-1] != 1.0:
            raise TrajectoryFileError("spline knots must be non-decreasing from 0 to 1")
        yb, yv = _ro(self.yaw_breaks), _ro(self.yaw_values)
        if yb.ndim != 1 or yb.shape != yv.shape or yb.size < 1:
            raise TrajectoryFileError("yaw_breaks and yaw_values must be equal-length lists")
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(yv))):
            raise TrajectoryFileError("trajectory contains non-finite numbers")
        object.__setattr__(self, "knots", k)
        object.__setattr__(self, "control_points", P)
        object.__setattr__(self, "yaw_breaks", yb)
        object.__setattr__(self, "yaw_values", yv)
        if self.yaw_control_points is not None:
            c = _ro(self.yaw_control_points)
            if c.shape != (P.shape[0],) or not np.all(np.isfinite(c)):
                raise TrajectoryFileError(
                    f"yaw_control_points must be {P.shape[0]} finite numbers (one per control "
                    f"point of x_L), got shape {c.shape}")
            object.__setattr__(self, "yaw_control_points", c)

    # ------------------------------------------------------------ FlatReference ---------
    def flat_derivatives(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Flat outputs and derivatives at times ``t`` (s; clipped to [0, duration]).

        Returns
        -------
        xL_derivs : ndarray, shape (N, 3, 7)
            ``[:, :, k]`` is :math:`x_L^{(k)}` in m/s^k.
        psi_derivs : ndarray, shape (N, 3)
            :math:`(\\psi, \\dot\\psi, \\ddot\\psi)`.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        T = self.duration
        tau = np.clip(t / T, 0.0, 1.0)
        D = deboor_derivatives(self.knots, self.degree, self.control_points, tau, 7)
        X = np.empty((tau.size, 3, 7))
        for k in range(7):                                            # tau-derivatives
            X[:, :, k] = D[k] * T ** -k
        if self.yaw_control_points is None:
            Y = yaw_profile(self.yaw_breaks, self.yaw_values, tau)
        else:
            Y = np.ascontiguousarray(
                deboor_derivatives(self.knots, self.degree, self.yaw_control_points, tau, 3).T)
        Y = Y * (T ** -np.arange(3.0))[None, :]
        return X, Y

    def flat_derivatives_fast(self, t) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`flat_derivatives` (kept for the dense check's callers: the one evaluation is
        already local de Boor, :func:`planner.spline.deboor_derivatives`)."""
        return self.flat_derivatives(t)

    def sample(self, t, params) -> dict:
        """Every flatness-map output at times ``t`` for vehicle ``params`` (VehicleParams).

        Keys as :meth:`dynamics.flatness.FlatnessMap.evaluate` plus ``t`` and ``psi``.
        """
        from dynamics.flatness import FlatnessMap

        return FlatnessMap(params).at(self, t)

    @classmethod
    def fit_samples(cls, t, xL, vL, aL, psi, *, degree: int = 7,
                    rows_per_ctrl: int = 3,
                    snap_weight: float = 1e-10) -> tuple["FlatTrajectory", float]:
        r"""Least-squares C^6 spline through sampled load states (for CSVs of other tools).

        Fits a clamped B-spline of ``degree`` with about one control point per
        ``rows_per_ctrl`` rows to :math:`x_L, v_L, a_L` (each weighted by :math:`T^k`, so
        the three residuals are in metres of normalised time), with a small snap penalty
        ``snap_weight * rows * tr(P^T G_4 P)`` so that data that is not C^6 (e.g. a
        collocation plan, whose acceleration has kinks) does not produce wild 5th/6th
        derivatives (measured: the collocation rest-to-rest CSV diverged in closed loop
        without it, flew to 7.7 mm with it). A time-varying yaw is fitted the same way on
        the same knots (:attr:`yaw_control_points`); its misfit must stay below
        :data:`YAW_FIT_TOLERANCE`.

        Returns
        -------
        (FlatTrajectory, float)
            The spline and its largest position misfit on the samples, m.

        Raises
        ------
        TrajectoryFileError
            Too few rows, a time grid not starting at 0, or a yaw that no spline fits.
        """
        t = np.asarray(t, dtype=float)
        if t.size < 4 * (degree + 1) or t[0] != 0.0 or not t[-1] > 0:
            raise TrajectoryFileError(
                f"cannot fit a degree-{degree} spline to {t.size} rows (need >= "
                f"{4 * (degree + 1)} rows from t = 0)")
        psi = np.asarray(psi, dtype=float)
        T = float(t[-1])
        n = max(degree + 1, t.size // rows_per_ctrl)
        knots = clamped_uniform_knots(n, degree)
        tau = t / T
        A = np.vstack([basis_matrix(knots, degree, tau, k) for k in range(3)])
        Y = np.vstack([np.asarray(xL, float), np.asarray(vL, float) * T,
                       np.asarray(aL, float) * T ** 2])
        G = derivative_gram(knots, degree, 4)
        P = np.linalg.solve(A.T @ A + snap_weight * A.shape[0] * G, A.T @ Y)
        B0 = basis_matrix(knots, degree, tau, 0)
        yaw_c = None
        if np.ptp(psi) > 1e-9:
            # a much lighter snap penalty than the position's: the yaw enters the map only up to
            # its 2nd derivative (b1d), so its fit need not damp higher ones
            yaw_c = np.linalg.solve(B0.T @ B0 + 1e-4 * snap_weight * B0.shape[0] * G, B0.T @ psi)
            yaw_miss = float(np.max(np.abs(B0 @ yaw_c - psi)))
            if yaw_miss > YAW_FIT_TOLERANCE:
                raise TrajectoryFileError(
                    f"cannot rebuild the yaw from the CSV: a C^6 spline fit misses it by "
                    f"{yaw_miss:.3g} rad (> {YAW_FIT_TOLERANCE:g} rad); the sidecar needs the "
                    "exact 'trajectory' entry written by 'slung plan'")
        traj = cls(duration=T, degree=degree, knots=knots, control_points=P,
                   yaw_breaks=np.array([0.0, 1.0]), yaw_values=np.array([psi[0], psi[-1]]),
                   yaw_control_points=yaw_c)
        misfit = float(np.max(np.abs(B0 @ P - xL)))
        return traj, misfit

    # ------------------------------------------------------------ interop (planner.interop) -
    def rotorpy_trajectory(self, body: str = "quadrotor", params=None):
        """A rotorpy trajectory (``update(t)`` -> flat-output dict) of the quadrotor or load.

        ``body="quadrotor"`` needs the vehicle ``params`` (VehicleParams);
        see :class:`planner.interop.RotorpyTrajectory`.
        """
        from .interop import RotorpyTrajectory

        return RotorpyTrajectory(self, params, body)

    def udaan_setpoint(self):
        """An udaan load setpoint (``get(t)``, ``get_jet(t, order)``);
        see :class:`planner.interop.UdaanSetpoint`."""
        from .interop import UdaanSetpoint

        return UdaanSetpoint(self)

    def to_scipy(self):
        """The load spline as ``scipy.interpolate.BSpline`` in seconds.

        See :func:`planner.interop.to_scipy`.
        """
        from .interop import to_scipy

        return to_scipy(self)

    def to_drake(self):
        """The load spline as ``pydrake`` ``BsplineTrajectory``.

        See :func:`planner.interop.to_drake` (needs the optional ``drake`` package).
        """
        from .interop import to_drake

        return to_drake(self)

    # ------------------------------------------------------------ serialisation ---------
    def to_dict(self) -> dict:
        """JSON-safe lossless dict (plain Python floats; ``json`` writes them with repr)."""
        return {"type": TRAJECTORY_TYPE,
                "duration": float(self.duration),
                "degree": int(self.degree),
                "knots": [float(v) for v in self.knots],
                "control_points": [[float(v) for v in row] for row in self.control_points],
                "yaw_breaks": [float(v) for v in self.yaw_breaks],
                "yaw_values": [float(v) for v in self.yaw_values],
                **({} if self.yaw_control_points is None else
                   {"yaw_control_points": [float(v) for v in self.yaw_control_points]})}

    @classmethod
    def from_dict(cls, d) -> "FlatTrajectory":
        """Inverse of :meth:`to_dict`; raises ``TrajectoryFileError`` on malformed input."""
        if not isinstance(d, dict):
            raise TrajectoryFileError(f"trajectory must be a JSON object, got {type(d).__name__}")
        if d.get("type", TRAJECTORY_TYPE) != TRAJECTORY_TYPE:
            raise TrajectoryFileError(
                f"unknown trajectory type {d.get('type')!r}; allowed: {TRAJECTORY_TYPE}")
        keys = ("duration", "degree", "knots", "control_points", "yaw_breaks", "yaw_values")
        missing = [k for k in keys if k not in d]
        if missing:
            raise TrajectoryFileError(f"trajectory is missing key {missing[0]!r}")
        try:
            return cls(duration=float(d["duration"]), degree=int(d["degree"]),
                       knots=np.array(d["knots"], dtype=float),
                       control_points=np.array(d["control_points"], dtype=float),
                       yaw_breaks=np.array(d["yaw_breaks"], dtype=float),
                       yaw_values=np.array(d["yaw_values"], dtype=float),
                       yaw_control_points=(None if d.get("yaw_control_points") is None else
                                           np.array(d["yaw_control_points"], dtype=float)))
        except (TypeError, ValueError) as exc:
            if isinstance(exc, TrajectoryFileError):
                raise
            raise TrajectoryFileError(f"malformed trajectory: {exc}") from None
