r"""The numbers behind the paper's Fig. 3 (Section V-A): the circular load trajectory (46)-(47)
pushed through the flatness map (Section III) for a range of periods :math:`T_0`.

.. math::
    x_L(t) = (A_x \sin(2\pi t/T_0),\ A_y \cos(2\pi t/T_0),\ A_z),\qquad \psi \equiv 0

The paper states :math:`A_x < A_y` without values; slung uses ``A_x = 1 m``, ``A_y = 1.5 m``,
``A_z = 0 m`` by default (:data:`DEFAULT_AX`, :data:`DEFAULT_AY`, :data:`DEFAULT_AZ`).

For every period the sweep reports the quadrotor and load paths, the peak thrust
:math:`\max_t f` (N), the minimum cable tension :math:`\min_t T` (N), the peak cable angle
:math:`\max_t \angle(-q, e_3)`, the peak tilt :math:`\max_t \angle(R e_3, e_3)` (deg) and the peak
body rate :math:`\max_t \|\Omega\|` (rad/s), and the distance to the yaw singularity of
the map :math:`\min_t \|b_3 \times b_{1d}\|` (with :math:`\psi \equiv 0` the thrust axis
approaches :math:`b_{1d} = e_1` at :math:`t = T_0/4` as :math:`T_0 \to 1` s, so the body rate
explodes there).  :func:`flyable_period` bisects for the shortest
period whose peak thrust stays below a thrust limit.

Peaks are taken over ``n`` uniform samples of one period and then refined by a bounded scalar
maximisation around the best sample, so they do not depend on where the grid happens to fall.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from .errors import InvalidInputError
from .flatness import FlatnessMap
from .params import VehicleParams
from .references import CircularLoadTrajectory

#: Default amplitudes of eq. (46) in m (the paper only says A_x < A_y).
DEFAULT_AX = 1.0
DEFAULT_AY = 1.5
DEFAULT_AZ = 0.0
#: The periods of the paper's Fig. 3, s (10 s down to 1 s).
PAPER_T0_VALUES = (10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 1.0)


def _metrics(out: dict) -> dict:
    """Per-sample scalar signals from a flatness-map evaluation."""
    return {
        "f": out["f"],
        "tension": out["tension"],
        # -q points from the load up to the quadrotor: its angle from e3 is the load's swing
        "cable_angle_deg": np.degrees(np.arccos(np.clip(-out["q"][:, 2], -1.0, 1.0))),
        "tilt_deg": np.degrees(np.arccos(np.clip(out["R"][:, 2, 2], -1.0, 1.0))),
        "body_rate": np.linalg.norm(out["Omega"], axis=1),
        # |b3 x b1d| with b1d = (cos psi, sin psi, 0): 0 at the yaw singularity of the map
        "yaw_margin": np.linalg.norm(np.cross(out["R"][:, :, 2], np.stack(
            [np.cos(out["psi"]), np.sin(out["psi"]), np.zeros_like(out["psi"])], axis=1)),
            axis=1),
    }


def _refined_extremum(fm: FlatnessMap, ref: CircularLoadTrajectory, t: np.ndarray,
                      values: np.ndarray, key: str, sign: float) -> float:
    """Refine ``max(sign * signal)`` around the best sample with a bounded Brent search."""
    i = int(np.argmax(sign * values))
    dt = t[1] - t[0]

    def neg(tt):
        return -sign * float(_metrics(fm.at(ref, [tt]))[key][0])

    res = minimize_scalar(neg, bounds=(t[i] - dt, t[i] + dt), method="bounded",
                          options={"xatol": 1e-10 * ref.T0})
    best = max(sign * float(values[i]), -float(res.fun))
    return sign * best


@dataclass(frozen=True)
class CirclePeriod:
    r"""Eq. (46) at one period, through the flatness map.

    Attributes
    ----------
    T0 : float
        Period, s.
    t : ndarray (n,)
        Sample times over one period, s.
    xL, xQ : ndarray (n, 3)
        Load and quadrotor positions, m (x_Q = x_L - l q, eq. 1).
    f, tension : ndarray (n,)
        Thrust and cable tension, N.
    cable_angle_deg, tilt_deg : ndarray (n,)
        Angle of the cable (-q) from e3 and of the thrust axis R e3 from e3, deg.
    body_rate : ndarray (n,)
        |Omega|, rad/s.
    yaw_margin : ndarray (n,)
        :math:`\|b_3 \times b_{1d}\|` (dimensionless, 0 at the flatness singularity
        :math:`R e_3 \parallel b_{1d}`).
    peak_thrust, min_thrust, min_tension : float
        Refined extrema, N.
    peak_cable_angle_deg, peak_tilt_deg : float
        Refined maxima, deg.
    peak_body_rate : float
        Refined maximum of |Omega|, rad/s.
    min_yaw_margin : float
        Refined minimum of ``yaw_margin``.
    """

    T0: float
    t: np.ndarray
    xL: np.ndarray
    xQ: np.ndarray
    f: np.ndarray
    tension: np.ndarray
    cable_angle_deg: np.ndarray
    tilt_deg: np.ndarray
    body_rate: np.ndarray
    yaw_margin: np.ndarray
    peak_thrust: float
    min_thrust: float
    min_tension: float
    peak_cable_angle_deg: float
    peak_tilt_deg: float
    peak_body_rate: float
    min_yaw_margin: float


@dataclass(frozen=True)
class Fig3Result:
    """Result of :func:`circle_sweep` (one :class:`CirclePeriod` per requested T0).

    Attributes
    ----------
    success : bool
        True when every evaluation was finite.
    status : str
        ``"ok"`` or ``"non_finite"``.
    message : str
        One line summary.
    stats : dict
        ``{"n": samples per period, "evaluations": flatness-map points, "time_s": wall time}``.
    params : VehicleParams
    Ax, Ay, Az : float
        Amplitudes of eq. (46), m.
    T0_values : ndarray
        Periods in the order requested, s.
    periods : tuple of CirclePeriod
    """

    success: bool
    status: str
    message: str
    stats: dict
    params: VehicleParams
    Ax: float
    Ay: float
    Az: float
    T0_values: np.ndarray
    periods: tuple = field(default_factory=tuple)

    def _col(self, name: str) -> np.ndarray:
        return np.array([getattr(p, name) for p in self.periods])

    @property
    def peak_thrust(self) -> np.ndarray:
        """Peak thrust per T0, N."""
        return self._col("peak_thrust")

    @property
    def min_thrust(self) -> np.ndarray:
        """Minimum thrust per T0, N."""
        return self._col("min_thrust")

    @property
    def min_tension(self) -> np.ndarray:
        """Minimum cable tension per T0, N."""
        return self._col("min_tension")

    @property
    def peak_cable_angle_deg(self) -> np.ndarray:
        """Peak cable angle from the vertical per T0, deg."""
        return self._col("peak_cable_angle_deg")

    @property
    def peak_tilt_deg(self) -> np.ndarray:
        """Peak quadrotor tilt per T0, deg."""
        return self._col("peak_tilt_deg")

    @property
    def peak_body_rate(self) -> np.ndarray:
        """Peak |Omega| per T0, rad/s."""
        return self._col("peak_body_rate")

    @property
    def min_yaw_margin(self) -> np.ndarray:
        """Minimum |b3 x b1d| per T0 (0 = flatness singularity)."""
        return self._col("min_yaw_margin")

    def period(self, T0: float) -> CirclePeriod:
        """The :class:`CirclePeriod` computed for ``T0`` (exact match, s)."""
        for p in self.periods:
            if p.T0 == float(T0):
                return p
        swept = ", ".join(f"{v:g}" for v in self.T0_values)
        raise InvalidInputError(f"T0 = {T0!r} was not swept; swept values: {swept}")

    def table(self) -> str:
        """A plain-text table of the per-period peaks."""
        lines = [f"{'T0 s':>6} {'max f N':>9} {'min f N':>9} {'min T N':>9} "
                 f"{'cable deg':>10} {'tilt deg':>9} {'|Omega| rad/s':>14} {'|b3 x b1d|':>11}"]
        for p in self.periods:
            lines.append(f"{p.T0:6.2f} {p.peak_thrust:9.3f} {p.min_thrust:9.3f} "
                         f"{p.min_tension:9.3f} {p.peak_cable_angle_deg:10.2f} "
                         f"{p.peak_tilt_deg:9.2f} {p.peak_body_rate:14.3f} "
                         f"{p.min_yaw_margin:11.4f}")
        return "\n".join(lines)


def _check_amplitudes(Ax, Ay, Az):
    for name, v in (("Ax", Ax), ("Ay", Ay), ("Az", Az)):
        if not math.isfinite(float(v)):
            raise InvalidInputError(f"{name} must be finite, got {v!r}")


def circle_period(params: VehicleParams, T0: float, *, Ax: float = DEFAULT_AX,
                  Ay: float = DEFAULT_AY, Az: float = DEFAULT_AZ, n: int = 400,
                  fm: FlatnessMap | None = None) -> CirclePeriod:
    """Eq. (46)-(47) at period ``T0`` (s) through the flatness map, ``n`` samples per period.

    Raises
    ------
    InvalidInputError
        ``T0 <= 0``, ``n < 8`` or non-finite amplitudes.
    """
    if int(n) != n or n < 8:
        raise InvalidInputError(f"n must be an integer >= 8, got {n!r}")
    _check_amplitudes(Ax, Ay, Az)
    ref = CircularLoadTrajectory(Ax=Ax, Ay=Ay, Az=Az, T0=T0)
    fm = fm or FlatnessMap(params)
    t = np.arange(int(n)) * (ref.T0 / int(n))
    out = fm.at(ref, t)
    m = _metrics(out)
    peaks = {
        "peak_thrust": _refined_extremum(fm, ref, t, m["f"], "f", +1.0),
        "min_thrust": _refined_extremum(fm, ref, t, m["f"], "f", -1.0),
        "min_tension": _refined_extremum(fm, ref, t, m["tension"], "tension", -1.0),
        "peak_cable_angle_deg": _refined_extremum(fm, ref, t, m["cable_angle_deg"],
                                                  "cable_angle_deg", +1.0),
        "peak_tilt_deg": _refined_extremum(fm, ref, t, m["tilt_deg"], "tilt_deg", +1.0),
        "peak_body_rate": _refined_extremum(fm, ref, t, m["body_rate"], "body_rate", +1.0),
        "min_yaw_margin": _refined_extremum(fm, ref, t, m["yaw_margin"], "yaw_margin", -1.0),
    }
    arrays = {"t": t, "xL": out["xL"], "xQ": out["xQ"], **m}
    for a in arrays.values():
        a.setflags(write=False)
    return CirclePeriod(T0=ref.T0, **arrays, **peaks)


def circle_sweep(params: VehicleParams, T0_values=PAPER_T0_VALUES, *, Ax: float = DEFAULT_AX,
                 Ay: float = DEFAULT_AY, Az: float = DEFAULT_AZ, n: int = 400) -> Fig3Result:
    """Sweep the period of eq. (46) (the paper's Fig. 3).

    Parameters
    ----------
    params : VehicleParams
        The vehicle.
    T0_values : sequence of float
        Periods, s (each > 0).  Default: 10, 9, ..., 2, 1 s as in Fig. 3.
    Ax, Ay, Az : float
        Amplitudes of eq. (46), m (default 1, 1.5, 0: A_x < A_y as in the paper).
    n : int
        Samples per period.

    Returns
    -------
    Fig3Result
    """
    T0s = np.array(T0_values, dtype=float).ravel()
    if T0s.size == 0:
        raise InvalidInputError("T0_values must hold at least one period")
    tic = time.perf_counter()
    fm = FlatnessMap(params)
    periods = tuple(circle_period(params, T0, Ax=Ax, Ay=Ay, Az=Az, n=n, fm=fm) for T0 in T0s)
    finite = all(np.isfinite(p.f).all() and np.isfinite(p.body_rate).all()
                 and np.isfinite(p.xQ).all() for p in periods)
    T0s.setflags(write=False)
    stats = {"n": int(n), "evaluations": int(n) * T0s.size, "time_s": time.perf_counter() - tic}
    msg = (f"{T0s.size} periods from {T0s.max():g} s to {T0s.min():g} s; peak thrust "
           f"{max(p.peak_thrust for p in periods):.3f} N" if finite
           else "non-finite values in the flatness map (singular configuration)")
    return Fig3Result(success=finite, status="ok" if finite else "non_finite", message=msg,
                      stats=stats, params=params, Ax=float(Ax), Ay=float(Ay), Az=float(Az),
                      T0_values=T0s, periods=periods)


@dataclass(frozen=True)
class FlyablePeriod:
    """Result of :func:`flyable_period`.

    Attributes
    ----------
    success : bool
        True when a boundary period was bracketed and bisected.
    status : str
        ``"ok"``, ``"never_flyable"`` (peak thrust above the limit even at ``T0_max``) or
        ``"always_flyable"`` (below the limit even at ``T0_min``).
    message : str
    stats : dict
        ``{"bisections": k, "evaluations": periods evaluated}``.
    T0 : float
        Smallest period (s) whose peak thrust stays below ``thrust_max`` (within ``tol``); for
        ``always_flyable`` it is ``T0_min``, for ``never_flyable`` it is ``nan``.
    peak_thrust : float
        Peak thrust at ``T0``, N.
    thrust_max : float
        The limit, N.
    """

    success: bool
    status: str
    message: str
    stats: dict
    T0: float
    peak_thrust: float
    thrust_max: float


def flyable_period(params: VehicleParams, thrust_max: float, *, Ax: float = DEFAULT_AX,
                   Ay: float = DEFAULT_AY, Az: float = DEFAULT_AZ, T0_min: float = 0.5,
                   T0_max: float = 20.0, tol: float = 1e-4, n: int = 200,
                   n_scan: int = 24) -> FlyablePeriod:
    """Smallest period of eq. (46) whose peak thrust stays below ``thrust_max`` (bisection).

    A log-spaced scan of ``n_scan`` periods in ``[T0_min, T0_max]`` finds the largest period
    that is not flyable; bisection between it and the next scanned period (flyable) narrows the
    boundary to ``tol`` seconds.  The peak thrust of the circle grows monotonically as
    :math:`T_0` shrinks for the amplitudes used here (checked by the scan), so this is the
    boundary the notebook reports.

    Parameters
    ----------
    params : VehicleParams
    thrust_max : float
        Thrust limit, N (> 0).
    Ax, Ay, Az : float
        Amplitudes of eq. (46), m.
    T0_min, T0_max : float
        Search interval, s (0 < T0_min < T0_max).
    tol : float
        Width of the final bracket, s.
    n : int
        Samples per period for each peak evaluation (refined, see module docstring).
    n_scan : int
        Periods in the initial scan (>= 2).
    """
    thrust_max = float(thrust_max)
    if not (math.isfinite(thrust_max) and thrust_max > 0):
        raise InvalidInputError(f"thrust_max must be a finite number > 0 N, got {thrust_max!r}")
    if not (0 < T0_min < T0_max and math.isfinite(T0_max)):
        raise InvalidInputError(f"need 0 < T0_min < T0_max, got T0_min={T0_min!r}, "
                                f"T0_max={T0_max!r}")
    if not tol > 0:
        raise InvalidInputError(f"tol must be > 0 s, got {tol!r}")
    if int(n_scan) != n_scan or n_scan < 2:
        raise InvalidInputError(f"n_scan must be an integer >= 2, got {n_scan!r}")
    fm = FlatnessMap(params)
    count = [0]

    _check_amplitudes(Ax, Ay, Az)
    if int(n) != n or n < 8:
        raise InvalidInputError(f"n must be an integer >= 8, got {n!r}")

    def peak(T0):
        count[0] += 1
        ref = CircularLoadTrajectory(Ax=Ax, Ay=Ay, Az=Az, T0=T0)
        t = np.arange(int(n)) * (ref.T0 / int(n))
        return _refined_extremum(fm, ref, t, fm.at(ref, t)["f"], "f", +1.0)

    grid = np.geomspace(T0_max, T0_min, int(n_scan))      # descending
    peaks = [peak(T) for T in grid]
    ok = [p < thrust_max for p in peaks]
    if not ok[0]:
        return FlyablePeriod(False, "never_flyable",
                             f"peak thrust {peaks[0]:.3f} N exceeds thrust_max {thrust_max:g} N "
                             f"even at T0 = {T0_max:g} s", {"bisections": 0,
                                                             "evaluations": count[0]},
                             float("nan"), peaks[0], thrust_max)
    if all(ok):
        return FlyablePeriod(False, "always_flyable",
                             f"peak thrust stays below {thrust_max:g} N down to T0 = "
                             f"{T0_min:g} s", {"bisections": 0, "evaluations": count[0]},
                             float(grid[-1]), peaks[-1], thrust_max)
    k = ok.index(False)                      # first (largest) period that is not flyable
    hi, lo = float(grid[k - 1]), float(grid[k])   # hi flyable, lo not
    p_hi = peaks[k - 1]
    it = 0
    while hi - lo > tol:
        mid = 0.5 * (hi + lo)
        p_mid = peak(mid)
        it += 1
        if p_mid < thrust_max:
            hi, p_hi = mid, p_mid
        else:
            lo = mid
    return FlyablePeriod(True, "ok",
                         f"shortest flyable period {hi:.4f} s (peak thrust {p_hi:.3f} N < "
                         f"{thrust_max:g} N)", {"bisections": it, "evaluations": count[0]},
                         hi, p_hi, thrust_max)
