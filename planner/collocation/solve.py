r"""Full-state direct collocation planner: the baseline the flat-spline planner is measured against.

This module transcribes the *full* taut-cable dynamics (paper eqs. 5-10) into an NLP, instead of
planning the flat output :math:`x_L(t)` and recovering everything else through the flatness map
(Section III) as :func:`planner.api.plan` does.  It solves the same missions under the same
constraints (:func:`planner.constraints.resolve_limits` with the flat planner's default
:class:`planner.options.PlanOptions`), so the two methods can be compared case by case
(``python -m benchmarks``).

State and inputs
----------------
The collocated state (23) is the taut state of :mod:`dynamics.state` with the attitude written as a
unit quaternion, augmented with the thrust and the moment::

    y = [x_L (3), v_L (3), q (3), omega (3), quat (4, Hamilton w,x,y,z), Omega (3), f, M (3)]

and the NLP input is their rate ``v = (f', M')``, piecewise constant on each mesh interval, so that
``f`` and ``M`` are continuous (piecewise linear) and every output column is continuous.  The
dynamics are those of :func:`dynamics.models.taut_dynamics` (eqs. 5-10, evaluated with
``R = R(quat)``), with the quaternion kinematics ``quat' = quat (x) (0, Omega) / 2`` in place of
eq. 9 and ``f' = v_0``, ``M' = v_{1:3}``.  ``R(quat)`` uses the homogeneous formula (divided by
``|quat|^2``), which is an exact rotation for every non-zero quaternion.

Transcription
-------------
Legendre-Gauss collocation of degree ``d`` (default 3, order ``2d`` at the mesh points, stage
order ``d``) on ``intervals_per_segment`` uniform intervals per waypoint segment; each segment has
its own duration variable, and waypoint ``i`` is the mesh node at the end of segment ``i``.

Invariants: ``|q| = 1``, ``|quat| = 1`` and ``omega . q = 0`` are *quadratic* first integrals of
the continuous dynamics (``q . (omega x q) = 0``, ``quat . (quat (x) (0, Omega)) = 0``,
``d/dt(omega . q) = -q . (q x F)/(m_Q l) + omega . (omega x q) = 0``), and Gauss-Legendre
collocation conserves quadratic first integrals exactly at the mesh nodes (Hairer, Lubich, Wanner,
*Geometric Numerical Integration*, Thm. IV.2.1).  They are therefore imposed once, at the start node
(whose state is fixed), and hold at every node to the NLP's feasibility tolerance; imposing them at
every node as well would add linearly dependent equality constraints (an LICQ failure that
degrades Ipopt).  For the same reason the rest conditions at the goal fix only the independent
components (``q_x = q_y = 0``, ``omega_x = omega_y = 0``, ``quat_x = quat_y = 0`` plus the yaw).
The residual norms at every node are reported in ``stats`` (``max_unit_q_error``,
``max_unit_quat_error``, ``max_omega_dot_q``).

Objectives
----------
``min_time``
    :math:`\min\ \sum_s T_s + w\,\int_0^T (\dot f/s_f)^2 + |\dot M/s_M|^2\,dt / T_0` with a small
    ``regularization`` weight ``w`` (default 1e-4) that only removes the singular arcs of the
    linear-in-input problem.  The min-time optimum has bang-bang-like arcs, so the collocated
    duration depends on the mesh far more than on ``w``: on the ``rest_to_rest`` example it is
    2.035 s at 12, 1.800 s at 24, 1.721 s at 48 and 1.706 s at 96 intervals (measured; see
    ``benchmarks`` "mesh study"), against 2.029 s for the flat spline planner, whose duration is
    bounded by its spline space rather than by the physics.
``fixed_time``
    :math:`\min\ \int_0^T (\dot f/s_f)^2 + |\dot M/s_M|^2\,dt` with :math:`\sum_s T_s = T`.
    The flat planner minimises :math:`\int |x_L^{(4)}|^2 dt` (snap).  In full-state terms the
    thrust vector :math:`f R e_3` is affine in the load snap (eqs. 6, 8: ``f R e3 =
    (m_Q+m_L)(a_L + g e3) - m_Q l q''`` with ``q''`` containing ``x_L^(4)``), so ``f`` is a
    4th-derivative quantity, ``f'`` and ``Omega`` 5th, ``M`` 6th and ``M'`` 7th; penalising the
    input rates is therefore a *smoother* (higher-order) objective than snap, chosen because it
    keeps every output column continuous and is quadratic in the NLP variables.  The two
    methods therefore do not produce the same fixed-time trajectory (only the same
    constraints); the benchmark compares their solve times.

The scales are :math:`s_f = (m_Q+m_L) g/\tau` and :math:`s_M = 10\,J_{max} g/l/\tau` with the
pendulum time :math:`\tau = \sqrt{l/g}`.

Constraints
-----------
Exactly the flat planner's list (:mod:`planner.constraints`): thrust inside
``[limits.thrust_lower, limits.thrust_upper]``, tension ``T = m_L/(m_Q+m_L)(m_Q l |omega x q|^2 -
q . f R e3) >= tension_min`` (eq. 6; the flat planner's taut margin when the mission sets 0), body
rate, tilt, cable angle and load speed limits (with the same defaults), and every obstacle sphere
(+ margin) clear of the whole cable segment from ``x_Q = x_L - l q`` to ``x_L``.  They are imposed
at every mesh node, collocation point and midpoint between consecutive points (interpolated),
tightened by the same relative ``backoff``, and checked after the solve on a dense uniform grid
with :func:`planner.constraints.check_samples`; when that check fails the mesh is doubled and the
NLP solved again from the previous solution (``max_refinements``).

Output
------
:meth:`CollocationResult.sample` evaluates the collocation polynomials (no re-simulation): the
state at ``t`` is the interval's Lagrange interpolant through the node and collocation values;
``q`` and ``quat`` are normalised, ``R = R(quat)``, ``x_Q = x_L - l q``, ``v_Q = v_L - l omega x
q``, ``a_L`` from eq. 6, the tension from eq. 6.  ``psi`` is the flat yaw of ``R``: the angle of
the horizontal ``b1d`` orthogonal to ``b2 = R e2`` (so ``b2 = b3 x b1d / |b3 x b1d|``).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable, Optional

import casadi as ca
import numpy as np

from dynamics.errors import InfeasibleError, InvalidInputError, SolverError
from dynamics.models import params_vector, taut_dynamics

from ..nlp import ProgressCallback
from ..options import _LINEAR_SOLVERS, _check, validated_replace

__all__ = ["CollocationOptions", "CollocationResult", "plan_collocation",
           "collocation_dynamics", "quat_to_rot_ca", "NX", "NV"]

# ------------------------------------------------------------------------ layout -------------
NX = 23
NV = 4
I_XL = slice(0, 3)
I_VL = slice(3, 6)
I_Q = slice(6, 9)
I_W = slice(9, 12)
I_QUAT = slice(12, 16)
I_OM = slice(16, 19)
I_F = 19
I_M = slice(20, 23)

_SCHEMES = ("legendre",)


@dataclass(frozen=True)
class CollocationOptions:
    """Options of :func:`plan_collocation` (validated on construction).

    Parameters
    ----------
    intervals_per_segment : int
        Uniform mesh intervals per waypoint segment, default 12.
    degree : int
        Degree of the Legendre-Gauss collocation polynomials (1..6), default 3.
    regularization : float
        Weight ``w`` of the input-rate regulariser in ``min_time`` (see module doc), default 1e-4.
    sample_dt : float
        Step (s) of :meth:`CollocationResult.samples` when called without ``dt``, default 0.01.
    dense_dt : float
        Step (s) of the post-solve constraint check, default 0.005.
    check_tol : float
        Relative tolerance of that check, default 1e-3 (as the flat planner).
    backoff : float
        Relative tightening of every inequality at the collocation points, default 2e-3.
    tol : float
        Ipopt ``tol``, default 1e-6.
    max_iter : int
        Ipopt ``max_iter``, default 1000.
    max_cpu_time, max_wall_time : float or None
        Ipopt time limits (s) for the whole call: the time of earlier refinement levels and
        of assembling the current level's expressions is deducted from each Ipopt run's limit
        (casadi's ``nlpsol`` derivative generation, which happens after the limit is fixed,
        is not); ``None`` = no limit.
    print_level : int
        Ipopt ``print_level`` (0..12), default 0.
    linear_solver : str
        Ipopt linear solver; allowed: ``"mumps"``.
    expand : bool
        Expand the MX problem graph to SX before solving (faster evaluation), default True.
    scheme : str
        Collocation points; allowed: ``"legendre"`` (see the module doc for why Radau is not).
    max_refinements : int
        How many times the mesh may be doubled after a failed dense check (0..4), default 2.
    """

    intervals_per_segment: int = 12
    degree: int = 3
    regularization: float = 1e-4
    sample_dt: float = 0.01
    dense_dt: float = 0.005
    check_tol: float = 1e-3
    backoff: float = 2e-3
    tol: float = 1e-6
    max_iter: int = 1000
    max_cpu_time: Optional[float] = None
    max_wall_time: Optional[float] = None
    print_level: int = 0
    linear_solver: str = "mumps"
    expand: bool = True
    scheme: str = "legendre"
    max_refinements: int = 2

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("linear_solver", "scheme"):
                continue
            if f.name == "expand":
                _check(isinstance(v, bool), f"option expand must be True or False, got {v!r}")
                continue
            if v is None and f.name in ("max_cpu_time", "max_wall_time"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InvalidInputError(f"option {f.name} must be a finite number, got {v!r}")
        for name in ("intervals_per_segment", "degree", "max_iter", "print_level",
                     "max_refinements"):
            v = getattr(self, name)
            _check(float(v).is_integer(), f"option {name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        _check(4 <= self.intervals_per_segment <= 400,
               f"option intervals_per_segment must be in 4..400, got {self.intervals_per_segment}")
        _check(1 <= self.degree <= 6, f"option degree must be in 1..6, got {self.degree}")
        _check(0 <= self.regularization <= 1,
               f"option regularization must be in [0, 1], got {self.regularization}")
        _check(0 < self.sample_dt <= 1.0,
               f"option sample_dt must be in (0, 1] s, got {self.sample_dt}")
        _check(0 < self.dense_dt <= 0.01,
               f"option dense_dt must be in (0, 0.01] s, got {self.dense_dt}")
        _check(0 < self.check_tol < 0.1,
               f"option check_tol must be in (0, 0.1), got {self.check_tol}")
        _check(0 <= self.backoff < 0.05,
               f"option backoff must be in [0, 0.05), got {self.backoff}")
        _check(0 < self.tol < 1e-2, f"option tol must be in (0, 1e-2), got {self.tol}")
        _check(1 <= self.max_iter <= 100000,
               f"option max_iter must be in 1..100000, got {self.max_iter}")
        _check(0 <= self.print_level <= 12,
               f"option print_level must be in 0..12, got {self.print_level}")
        for name in ("max_cpu_time", "max_wall_time"):
            v = getattr(self, name)
            _check(v is None or v > 0, f"option {name} must be > 0 s or None, got {v!r}")
        _check(0 <= self.max_refinements <= 4,
               f"option max_refinements must be in 0..4, got {self.max_refinements}")
        _check(self.linear_solver in _LINEAR_SOLVERS,
               f"option linear_solver must be one of {', '.join(_LINEAR_SOLVERS)}, "
               f"got {self.linear_solver!r}")
        _check(self.scheme in _SCHEMES,
               f"option scheme must be one of {', '.join(_SCHEMES)}, got {self.scheme!r}")

    def replace(self, **changes) -> "CollocationOptions":
        """A validated copy with some options changed (unknown names raise)."""
        return validated_replace(self, changes)


# ------------------------------------------------------------------ symbolic model ----------

def quat_to_rot_ca(qt):
    """Rotation matrix (body to world) of a Hamilton quaternion ``(w, x, y, z)``, any norm > 0.

    Homogeneous form ``R = (...)/|quat|^2``: an exact rotation for every non-zero quaternion.
    """
    w, x, y, z = qt[0], qt[1], qt[2], qt[3]
    n = w * w + x * x + y * y + z * z
    return ca.vertcat(
        ca.horzcat(w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z),
    ) / n


def _quat_to_rot_np(qt: np.ndarray) -> np.ndarray:
    """Numpy version of :func:`quat_to_rot_ca` for quaternions ``(N, 4)`` -> ``(N, 3, 3)``."""
    w, x, y, z = qt[:, 0], qt[:, 1], qt[:, 2], qt[:, 3]
    n = w * w + x * x + y * y + z * z
    R = np.empty((qt.shape[0], 3, 3))
    R[:, 0, 0] = w * w + x * x - y * y - z * z
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = w * w - x * x + y * y - z * z
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = w * w - x * x - y * y + z * z
    return R / n[:, None, None]


def _rot_to_quat_np(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(N, 4)`` of rotations ``(N, 3, 3)`` (Shepperd), sign-continuous in N."""
    R = np.asarray(R, dtype=float)
    n = R.shape[0]
    out = np.empty((n, 4))
    tr = np.trace(R, axis1=1, axis2=2)
    cand = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    for i in range(n):
        r = R[i]
        if k[i] == 0:
            w = 0.5 * math.sqrt(max(1.0 + tr[i], 0.0))
            out[i] = [w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                      (r[1, 0] - r[0, 1]) / (4 * w)]
        else:
            a = k[i] - 1
            b, c = (a + 1) % 3, (a + 2) % 3
            x = 0.5 * math.sqrt(max(1.0 + r[a, a] - r[b, b] - r[c, c], 0.0))
            v = np.empty(4)
            v[0] = (r[c, b] - r[b, c]) / (4 * x)
            v[1 + a] = x
            v[1 + b] = (r[b, a] + r[a, b]) / (4 * x)
            v[1 + c] = (r[c, a] + r[a, c]) / (4 * x)
            out[i] = v
        if i and np.dot(out[i], out[i - 1]) < 0:
            out[i] = -out[i]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _row_major(R):
    return ca.vertcat(R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2],
                      R[2, 0], R[2, 1], R[2, 2])


def _taut_state(y):
    """Taut layout (24) of :mod:`dynamics.state` from the collocated state ``y`` (23)."""
    R = quat_to_rot_ca(y[I_QUAT])
    return ca.vertcat(y[0:12], _row_major(R), y[I_OM])


@functools.lru_cache(maxsize=None)
def collocation_dynamics() -> ca.Function:
    """Right-hand side of the collocated system.

    Returns
    -------
    casadi.Function
        ``'collocation_dynamics'``: ``(y[23], v[4], p[10]) -> (ydot[23])``.  Eqs. 5-8 and 10
        come from :func:`dynamics.models.taut_dynamics` with ``R = R(quat)`` and ``u = (f, M)``;
        ``quat' = quat (x) (0, Omega)/2`` replaces eq. 9; ``(f', M') = v``.
    """
    y = ca.SX.sym("y", NX)
    v = ca.SX.sym("v", NV)
    p = ca.SX.sym("p", 10)
    x24 = _taut_state(y)
    u = ca.vertcat(y[I_F], y[I_M])
    xdot = taut_dynamics()(x24, u, p)
    w, x, yy, z = y[12], y[13], y[14], y[15]
    ox, oy, oz = y[16], y[17], y[18]
    dquat = 0.5 * ca.vertcat(-x * ox - yy * oy - z * oz,
                             w * ox + yy * oz - z * oy,
                             w * oy + z * ox - x * oz,
                             w * oz + x * oy - yy * ox)
    ydot = ca.vertcat(xdot[0:12], dquat, xdot[21:24], v)
    return ca.Function("collocation_dynamics", [y, v, p], [ydot], ["y", "v", "p"], ["ydot"])


@functools.lru_cache(maxsize=None)
def _path_function(n_obstacles: int) -> ca.Function:
    """Path-constraint quantities at one point: ``(y, p, centers[3 x K]) -> g``.

    ``g = [T (eq. 6), |Omega|^2, R_33, -q_z, |v_L|^2, dist^2(c_k, cable segment) for k]``.
    """
    y = ca.SX.sym("y", NX)
    p = ca.SX.sym("p", 10)
    C = ca.SX.sym("c", 3, max(n_obstacles, 1))
    mQ, mL, l = p[0], p[1], p[2]
    q, w = y[I_Q], y[I_W]
    R = quat_to_rot_ca(y[I_QUAT])
    F = y[I_F] * R[:, 2]
    dq = ca.cross(w, q)
    T = mL / (mQ + mL) * (mQ * l * ca.dot(dq, dq) - ca.dot(q, F))
    Om, vL, xL = y[I_OM], y[I_VL], y[I_XL]
    g = [T, ca.dot(Om, Om), R[2, 2], -q[2], ca.dot(vL, vL)]
    xQ = xL - l * q
    for k in range(n_obstacles):
        c = C[:, k]
        # closest point of the segment x_Q + s l q, s in [0, 1] (distance^2 is C^1 in y)
        s = ca.fmin(1.0, ca.fmax(0.0, ca.dot(c - xQ, q) / (l * ca.dot(q, q))))
        r = c - xQ - s * l * q
        g.append(ca.dot(r, r))
    return ca.Function(f"collocation_path_{n_obstacles}", [y, p, C], [ca.vertcat(*g)],
                       ["y", "p", "c"], ["g"])


@functools.lru_cache(maxsize=None)
def _gauss_tables(degree: int):
    """``tau`` (d+1: 0 and the Legendre roots), ``C`` (d+1 x d+1 derivative), ``D`` (end)."""
    tau = np.concatenate([[0.0], ca.collocation_points(degree, "legendre")])
    d = degree
    C = np.zeros((d + 1, d + 1))
    D = np.zeros(d + 1)
    for r in range(d + 1):
        coeff = np.array([1.0])
        for m in range(d + 1):
            if m != r:
                coeff = np.convolve(coeff, [1.0, -tau[m]]) / (tau[r] - tau[m])
        D[r] = np.polyval(coeff, 1.0)
        dcoeff = np.polyder(coeff)
        for j in range(d + 1):
            C[r, j] = np.polyval(dcoeff, tau[j])
    return tau, C, D


def _lagrange_basis(tau: np.ndarray, s) -> np.ndarray:
    """Lagrange basis through the points ``tau`` evaluated at ``s``: shape (len(s), len(tau))."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    L = np.ones((s.size, tau.size))
    for r in range(tau.size):
        for m in range(tau.size):
            if m != r:
                L[:, r] *= (s - tau[m]) / (tau[r] - tau[m])
    return L


@functools.lru_cache(maxsize=None)
def _interval_function(degree: int) -> ca.Function:
    """One mesh interval: ``(y0, Yc[23 x d], v, h, p, s) -> (defects[23 x d], y_end)``.

    ``defects_j = (sum_r C_rj Y_r - h f(Y_j, v)) / s`` (scaled by the state scales ``s``).
    """
    tau, C, D = _gauss_tables(degree)
    y0 = ca.SX.sym("y0", NX)
    Yc = ca.SX.sym("Yc", NX, degree)
    v = ca.SX.sym("v", NV)
    h = ca.SX.sym("h")
    p = ca.SX.sym("p", 10)
    s = ca.SX.sym("s", NX)
    dyn = collocation_dynamics()
    Y = [y0] + [Yc[:, j] for j in range(degree)]
    defects = []
    for j in range(1, degree + 1):
        dy = sum(C[r, j] * Y[r] for r in range(degree + 1))
        defects.append((dy - h * dyn(Y[j], v, p)) / s)
    yend = sum(D[r] * Y[r] for r in range(degree + 1))
    return ca.Function(f"collocation_interval_{degree}", [y0, Yc, v, h, p, s],
                       [ca.horzcat(*defects), yend],
                       ["y0", "Yc", "v", "h", "p", "s"], ["defects", "y_end"])


# ---------------------------------------------------------------------- result -------------

@dataclass(frozen=True, eq=False)
class CollocationResult:
    """A solved full-state collocation plan (same public surface as ``PlanResult``).

    Attributes
    ----------
    success : bool
        Ipopt converged and the dense constraint check passed.
    status : str
        Ipopt return status.
    message : str
        One line for humans.
    stats : dict
        ``iterations``, ``solve_time_s``, ``setup_time_s``, ``objective``, ``n_variables``,
        ``n_constraints``, ``max_violation`` (dense check, relative), ``worst_constraint``,
        invariant errors at the nodes, ``method = "collocation"``.
    duration : float
        Planned duration in s.
    mission : Mission
    mesh_t : ndarray (N+1,)
        Mesh node times (s).
    values : ndarray (N, d+1, 23)
        Per interval the state at ``tau = 0`` and at the ``d`` collocation points.
    degree : int
        Collocation degree ``d``.
    sample_dt : float
        Default step (s) of :meth:`samples`.
    limits_dict : dict
        The mission's limits as echoed in the sidecar.
    waypoint_times : tuple of float
        When the load passes each waypoint (s).
    """

    success: bool
    status: str
    message: str
    stats: dict
    duration: float
    mission: Any
    mesh_t: np.ndarray
    values: np.ndarray
    degree: int
    sample_dt: float = 0.01
    limits_dict: dict = field(default_factory=dict)
    waypoint_times: tuple = field(default_factory=tuple)

    # ------------------------------------------------------------ evaluation ------------
    def state(self, t) -> np.ndarray:
        """Collocated state ``y`` (N, 23) at times ``t`` (s, clipped to [0, duration])."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        tau, _, _ = _gauss_tables(self.degree)
        n_int = self.values.shape[0]
        k = np.clip(np.searchsorted(self.mesh_t, t, side="right") - 1, 0, n_int - 1)
        h = self.mesh_t[k + 1] - self.mesh_t[k]
        L = _lagrange_basis(tau, (t - self.mesh_t[k]) / h)
        return np.einsum("nr,nrx->nx", L, self.values[k])

    def sample(self, t) -> dict:
        """Every output column at times ``t`` (s), evaluated on the collocation polynomials.

        Returns
        -------
        dict
            ``'t'`` (N,), ``'xL' 'vL' 'aL' 'xQ' 'vQ' 'q' 'omega' 'Omega' 'M'`` (N, 3),
            ``'R'`` (N, 3, 3), ``'f' 'tension' 'psi'`` (N,); SI units.
        """
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        y = self.state(t)
        veh = self.mission.vehicle
        mQ, mL, l, g = veh.quad_mass, veh.load_mass, veh.cable_length, veh.gravity
        q = y[:, I_Q] / np.linalg.norm(y[:, I_Q], axis=1, keepdims=True)
        w = y[:, I_W]
        R = _quat_to_rot_np(y[:, I_QUAT])
        f = y[:, I_F]
        F = f[:, None] * R[:, :, 2]
        dq = np.cross(w, q)
        qF = np.einsum("ij,ij->i", q, F)
        dq2 = np.einsum("ij,ij->i", dq, dq)
        T = mL / (mQ + mL) * (mQ * l * dq2 - qF)                            # eq. 6
        aL = ((qF - mQ * l * dq2) / (mQ + mL))[:, None] * q - g * np.array([0, 0, 1.0])  # (6)
        b2 = R[:, :, 1]
        psi = np.unwrap(np.arctan2(-b2[:, 0], b2[:, 1]))
        return {"t": t, "xL": y[:, I_XL], "vL": y[:, I_VL], "aL": aL,
                "xQ": y[:, I_XL] - l * q, "vQ": y[:, I_VL] - l * dq,
                "q": q, "omega": w, "R": R, "Omega": y[:, I_OM], "f": f, "M": y[:, I_M],
                "tension": T, "psi": psi}

    def samples(self, dt: Optional[float] = None) -> dict:
        """:meth:`sample` on the uniform grid ``t = 0..duration`` (step <= ``dt``)."""
        return self.sample(self.sample_times(dt))

    def sample_times(self, dt: Optional[float] = None) -> np.ndarray:
        """Uniform grid ``0..duration`` with step <= ``dt`` (default ``sample_dt``)."""
        dt = self.sample_dt if dt is None else dt
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (
                math.isfinite(dt) and dt > 0):
            raise InvalidInputError(f"dt must be a positive number of seconds, got {dt!r}")
        n = max(int(math.ceil(self.duration / dt - 1e-9)), 1)
        return np.linspace(0.0, self.duration, n + 1)

    def sidecar(self) -> dict:
        """Sidecar JSON dict (spec ``interfaces.md``) with ``"method": "collocation"``."""
        st = self.stats
        m = self.mission
        obj = m.objective
        return {"name": m.name,
                "vehicle": m.vehicle.to_dict(),
                "limits": dict(self.limits_dict),
                "duration": float(self.duration),
                "solver": {"status": self.status, "success": bool(self.success),
                           "iterations": int(st.get("iterations", 0)),
                           "solve_time_s": float(st.get("solve_time_s", 0.0)),
                           "setup_time_s": float(st.get("setup_time_s", 0.0)),
                           "objective": float(st.get("objective", float("nan"))),
                           "method": "collocation"},
                "method": "collocation",
                "objective": {"mode": obj.mode,
                              "duration": None if obj.duration is None else float(obj.duration)},
                "waypoints": [{"position": [float(v) for v in np.asarray(w.position).reshape(3)],
                               "time": float(t)}
                              for w, t in zip(m.waypoints, self.waypoint_times, strict=True)],
                "collocation": {"degree": self.degree, "scheme": "legendre",
                                "intervals": int(self.values.shape[0]),
                                "mesh_t": [float(v) for v in self.mesh_t]}}

    def to_csv(self, path, dt: Optional[float] = None):
        """Write ``path`` (CSV) and its sidecar JSON (``planner.csvio.write_trajectory_files``)."""
        from planner.csvio import write_trajectory_files

        return write_trajectory_files(path, self.samples(dt), self.sidecar())


# ---------------------------------------------------------------------- planner ------------

def _yaw_quat(psi: float) -> np.ndarray:
    return np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])


def _min_jerk_inverse(a: float) -> float:
    """sigma in [0, 1] with 10 s^3 - 15 s^4 + 6 s^5 = a (bisection; monotone)."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if 10 * mid ** 3 - 15 * mid ** 4 + 6 * mid ** 5 < a:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass
class _Context:
    """Mission data shared by every refinement level."""

    mission: Any
    opts: CollocationOptions
    lim: Any
    p: np.ndarray
    P: np.ndarray
    seg_len: np.ndarray
    yaws: list
    f_hover: float
    S: np.ndarray
    Sv: np.ndarray
    mode: str
    T_total: Optional[float]


def _context(mission, opts, lim) -> _Context:
    veh = mission.vehicle
    mQ, mL, l, g = veh.quad_mass, veh.load_mass, veh.cable_length, veh.gravity
    f_hover = (mQ + mL) * g
    tau0 = math.sqrt(l / g)
    J_max = float(np.max(np.abs(veh.inertia)))
    wps = mission.waypoints
    if len(wps) < 2:
        raise InvalidInputError(f"a mission needs at least 2 waypoints, got {len(wps)}")
    P = np.array([np.asarray(w.position, dtype=float).reshape(3) for w in wps])
    # yaw at every waypoint, the flat planner's rule: a missing yaw repeats the previous one,
    # the start takes the first given yaw, 0 when none is given
    given = [w.yaw for w in wps if w.yaw is not None]
    last = float(given[0]) if given else 0.0
    yaws = []
    for w in wps:
        if w.yaw is not None:
            last = float(w.yaw)
        yaws.append(last)
    S = np.ones(NX)
    S[I_XL] = max(1.0, float(np.max(np.abs(P))))
    S[I_VL] = 2.0
    S[I_W] = 2.0
    S[I_OM] = 5.0
    S[I_F] = f_hover
    S[I_M] = 10.0 * J_max * g / l
    Sv = np.array([f_hover / tau0] + [10.0 * J_max * g / l / tau0] * 3)
    mode = mission.objective.mode
    if mode not in ("min_time", "fixed_time"):
        raise InvalidInputError(f"objective.mode must be min_time or fixed_time, got {mode!r}")
    T_total = float(mission.objective.duration) if mode == "fixed_time" else None
    if mode == "min_time" and wps[-1].time is not None:
        mode, T_total = "fixed_time", float(wps[-1].time)   # the goal's time fixes T
    return _Context(mission=mission, opts=opts, lim=lim, p=params_vector(veh), P=P,
                    seg_len=np.linalg.norm(np.diff(P, axis=0), axis=1), yaws=yaws,
                    f_hover=f_hover, S=S, Sv=Sv, mode=mode, T_total=T_total)


def _initial_guess(ctx: _Context):
    """Segment durations (s) and a state function ``t -> y (N, 23)``.

    Load moving along the waypoint polyline with a minimum-jerk arc-length profile over a
    duration from the thrust margin (or the fixed/waypoint times), cable hanging, hover thrust,
    zero moment, yaw interpolated between the waypoint yaws.
    """
    wps = ctx.mission.waypoints
    veh = ctx.mission.vehicle
    n_seg = len(wps) - 1
    seg_len = ctx.seg_len
    total_len = float(np.sum(seg_len))
    a_guess = 0.25 * min((ctx.lim.thrust_upper - ctx.f_hover) / veh.total_mass, veh.gravity)
    if not a_guess > 0:
        a_guess = 0.1 * veh.gravity
    if ctx.T_total is not None:
        T0 = ctx.T_total
    else:
        T0 = max(1.0, 2.6 * math.sqrt(max(total_len, 1e-3) / a_guess))
    times = [0.0] + [None if w.time is None else float(w.time) for w in wps[1:]]
    if ctx.T_total is not None:
        times[-1] = ctx.T_total
    if any(t is not None for t in times[1:]):
        if times[-1] is None:
            times[-1] = max(T0, 1.2 * max(t for t in times if t is not None))
        known = [i for i, t in enumerate(times) if t is not None]
        Tg = np.zeros(n_seg)
        for a, b in zip(known[:-1], known[1:], strict=True):
            w = np.sqrt(seg_len[a:b]) + 1e-3
            Tg[a:b] = (times[b] - times[a]) * w / w.sum()
    else:
        cum = np.concatenate([[0.0], np.cumsum(seg_len)]) / max(total_len, 1e-12)
        Tg = np.diff(T0 * np.array([_min_jerk_inverse(a) for a in cum]))
        Tg = np.maximum(Tg, 0.05 * T0 / n_seg)
    t_wp = np.concatenate([[0.0], np.cumsum(Tg)])
    T0 = float(t_wp[-1])
    P = ctx.P

    def guess(t):
        t = np.asarray(t, dtype=float)
        y = np.zeros((t.size, NX))
        seg = np.clip(np.searchsorted(t_wp, t, side="right") - 1, 0, n_seg - 1)
        u = np.clip((t - t_wp[seg]) / Tg[seg], 0.0, 1.0)
        y[:, I_XL] = _detour(P[seg] + u[:, None] * (P[seg + 1] - P[seg]),
                             P[seg + 1] - P[seg], ctx)
        y[:, I_VL] = (P[seg + 1] - P[seg]) / Tg[seg][:, None] * (6 * u * (1 - u))[:, None]
        y[:, I_Q] = [0.0, 0.0, -1.0]
        yaw_t = np.interp(t, t_wp, ctx.yaws)
        y[:, 12] = np.cos(yaw_t / 2)
        y[:, 15] = np.sin(yaw_t / 2)
        y[:, I_F] = ctx.f_hover
        return y

    return Tg, guess


def _guess_from_plan(plan) -> tuple:
    """Segment durations and state function from a solved plan (``sample(t)``, ``waypoint_times``).

    Any result with the ``PlanResult`` surface works (the flat planner's or a collocation
    result): the full state is read off its exact samples (``R`` converted to a quaternion).
    """
    wt = np.asarray(plan.waypoint_times, dtype=float)
    Tg = np.maximum(np.diff(wt), 1e-3)

    def guess(t):
        t = np.clip(np.asarray(t, dtype=float), 0.0, plan.duration)
        s = plan.sample(t)
        y = np.zeros((t.size, NX))
        y[:, I_XL], y[:, I_VL] = s["xL"], s["vL"]
        y[:, I_Q], y[:, I_W] = s["q"], s["omega"]
        y[:, I_QUAT] = _rot_to_quat_np(s["R"])
        y[:, I_OM], y[:, I_F], y[:, I_M] = s["Omega"], s["f"], s["M"]
        return y

    return Tg, guess


def _detour(x: np.ndarray, direction: np.ndarray, ctx: _Context) -> np.ndarray:
    """Initial-guess load positions pushed sideways around the obstacles.

    Where the hanging system (vertical cable from ``x`` to ``x + l e3``) would come within
    ``1.2 (radius + margin)`` of an obstacle centre, ``x`` moves horizontally, perpendicular to
    the segment direction, to that distance (to the side away from the centre; +left on a tie),
    so the guess does not sit on the symmetric saddle through the obstacle.
    """
    lim = ctx.lim
    if lim.n_obstacles == 0:
        return x
    x = x.copy()
    l = ctx.mission.vehicle.cable_length
    e3 = np.array([0.0, 0.0, 1.0])
    for k in range(lim.n_obstacles):
        c, r = lim.obstacle_centers[k], 1.2 * lim.obstacle_clearance[k]
        dh = direction.copy()
        dh[:, 2] = 0.0
        nh = np.linalg.norm(dh, axis=1, keepdims=True)
        dh = np.where(nh > 1e-9, dh / np.maximum(nh, 1e-12), np.array([[1.0, 0.0, 0.0]]))
        nvec = np.cross(e3, dh)
        h = x - c
        h[:, 2] = 0.0
        along = np.einsum("ij,ij->i", h, dh)
        side = np.einsum("ij,ij->i", h, nvec)
        vert = (c[2] >= x[:, 2] - r) & (c[2] <= x[:, 2] + l + r)
        need = vert & (along ** 2 + side ** 2 < r * r)
        sgn = np.where(side >= 0.0, 1.0, -1.0)
        delta = sgn * np.sqrt(np.maximum(r * r - along ** 2, 0.0)) - side
        x[need] += delta[need, None] * nvec[need]
    return x


def _solve_level(ctx: _Context, n: int, Tg: np.ndarray, guess, progress,
                 spent: float = 0.0) -> dict:
    """Build and solve the NLP with ``n`` intervals per segment; returns a dict of numbers.

    ``spent`` (s) is the time already used by earlier refinement levels: the Ipopt time limits
    apply to the whole :func:`plan_collocation` call.
    """
    t_setup0 = time.perf_counter()
    opts, lim, S, Sv = ctx.opts, ctx.lim, ctx.S, ctx.Sv
    wps = ctx.mission.waypoints
    n_seg = len(wps) - 1
    d = opts.degree
    N = n_seg * n
    f_hover = ctx.f_hover
    b = opts.backoff

    # ----------------------------------------------------------- variables (scaled) -------
    Ym_s = ca.MX.sym("Ym", NX, N + 1)
    Yc_s = ca.MX.sym("Yc", NX, N * d)
    V_s = ca.MX.sym("V", NV, N)
    Tseg = ca.MX.sym("Tseg", n_seg)
    Sdm = ca.DM(S)
    Ym = Ym_s * ca.repmat(Sdm, 1, N + 1)
    Yc = Yc_s * ca.repmat(Sdm, 1, N * d)
    V = V_s * ca.repmat(ca.DM(Sv), 1, N)
    E = np.zeros((n_seg, N))
    for s in range(n_seg):
        E[s, s * n:(s + 1) * n] = 1.0 / n
    H = ca.mtimes(Tseg.T, ca.DM(E))                                       # 1 x N, s

    # ----------------------------------------------------------- collocation equations ----
    F_int = _interval_function(d).map(N, "serial")
    defects, yend = F_int(Ym[:, :N], Yc, V, H, ca.DM(ctx.p), Sdm)
    g_list = [ca.vec(defects), ca.vec((Ym[:, 1:] - yend) / ca.repmat(Sdm, 1, N))]
    lbg = [np.zeros(NX * d * N), np.zeros(NX * N)]
    ubg = [np.zeros(NX * d * N), np.zeros(NX * N)]

    # ----------------------------------------------------------- path constraints ---------
    K = lim.n_obstacles
    centers = lim.obstacle_centers.T if K else np.zeros((3, 1))
    # evaluated at the mesh nodes, the collocation points and the midpoints between them
    # (interpolated: linear in the interval's values), so that the polynomials between the
    # points stay inside the limits (the dense check) without refining the mesh
    tau_pts, _, _ = _gauss_tables(d)
    tau_mid = 0.5 * (np.concatenate([tau_pts, [1.0]])[1:] + tau_pts)
    Lmid = _lagrange_basis(tau_pts, tau_mid)                            # (n_mid, d+1)
    pts = [Ym, Yc]
    for e in range(tau_mid.size):
        Ye = Lmid[e, 0] * Ym[:, :N]
        for j in range(d):
            Ye = Ye + Lmid[e, j + 1] * Yc[:, ca.Slice(j, N * d, d)]
        pts.append(Ye)
    n_pts = N + 1 + N * d + N * tau_mid.size
    G = _path_function(K).map(n_pts, "serial")(ca.horzcat(*pts), ca.DM(ctx.p), ca.DM(centers))
    rows = [(0, lim.tension_min + b * lim.tension_scale, math.inf, lim.tension_scale)]
    if math.isfinite(lim.max_body_rate):
        rows.append((1, -math.inf, (lim.max_body_rate * (1 - b)) ** 2, lim.max_body_rate ** 2))
    if lim.tilt_deg is not None:
        rows.append((2, lim.cos_tilt + b, math.inf, 1.0))
    if lim.cable_deg is not None:
        rows.append((3, lim.cos_cable + b, math.inf, 1.0))
    if math.isfinite(lim.max_load_speed):
        rows.append((4, -math.inf, (lim.max_load_speed * (1 - b)) ** 2, lim.max_load_speed ** 2))
    for k in range(K):
        c = lim.obstacle_clearance[k] * (1 + b)
        rows.append((5 + k, c * c, math.inf, c * c))
    for r, lo, hi, sc in rows:
        g_list.append(G[r, :].T / sc)
        lbg.append(np.full(n_pts, lo / sc))
        ubg.append(np.full(n_pts, hi / sc))

    # yaw where given (interior waypoints) and at the goal: b2 . b1d = 0 (the flat yaw, spec)
    for i, w in enumerate(wps[1:-1], start=1):
        if w.yaw is not None:
            R = quat_to_rot_ca(Ym[I_QUAT, i * n])
            g_list.append(R[0, 1] * math.cos(w.yaw) + R[1, 1] * math.sin(w.yaw))
            lbg.append(np.zeros(1))
            ubg.append(np.zeros(1))
    qg = Ym[I_QUAT, N]
    psi_g = ctx.yaws[-1]
    g_list.append(math.sin(psi_g / 2) * qg[0] - math.cos(psi_g / 2) * qg[3])
    lbg.append(np.zeros(1))
    ubg.append(np.zeros(1))

    # waypoint times and the fixed total duration (linear in Tseg)
    cum = ca.cumsum(Tseg)
    for i, w in enumerate(wps[1:], start=1):
        if w.time is not None:
            g_list.append(cum[i - 1])
            lbg.append(np.array([float(w.time)]))
            ubg.append(np.array([float(w.time)]))
    if ctx.mode == "fixed_time" and wps[-1].time is None:
        g_list.append(cum[n_seg - 1])
        lbg.append(np.array([ctx.T_total]))
        ubg.append(np.array([ctx.T_total]))

    # ----------------------------------------------------------- bounds -------------------
    lbY = np.full((NX, N + 1), -np.inf)
    ubY = np.full((NX, N + 1), np.inf)
    lbC = np.full((NX, N * d), -np.inf)
    ubC = np.full((NX, N * d), np.inf)
    # f is linear on each interval (f' piecewise constant): bounds at the points hold everywhere
    for B in (lbY, lbC):
        B[I_F, :] = lim.thrust_lower + b * lim.thrust_upper
    for B in (ubY, ubC):
        B[I_F, :] = lim.thrust_upper * (1 - b)

    def fix(col, sl, val):
        lbY[sl, col] = val
        ubY[sl, col] = val

    def at_rest(w, col, psi, full):
        vel = np.zeros(3) if w.velocity is None else np.asarray(w.velocity, dtype=float)
        fix(col, I_XL, np.asarray(w.position, dtype=float))
        fix(col, I_VL, vel)
        fix(col, I_OM, 0.0)
        fix(col, I_F, f_hover)
        fix(col, I_M, 0.0)
        if full:
            fix(col, I_Q, np.array([0.0, 0.0, -1.0]))
            fix(col, I_W, 0.0)
            fix(col, I_QUAT, _yaw_quat(psi))
        else:   # independent components only (norms and omega.q are conserved, module doc)
            fix(col, slice(6, 8), 0.0)
            fix(col, slice(9, 11), 0.0)
            fix(col, slice(13, 15), 0.0)

    at_rest(wps[0], 0, ctx.yaws[0], True)
    at_rest(wps[-1], N, ctx.yaws[-1], False)
    for i, w in enumerate(wps[1:-1], start=1):
        fix(i * n, I_XL, np.asarray(w.position, dtype=float))
        if w.velocity is not None:
            fix(i * n, I_VL, np.asarray(w.velocity, dtype=float))

    # ----------------------------------------------------------- initial guess ------------
    t_wp = np.concatenate([[0.0], np.cumsum(Tg)])
    mesh0 = np.concatenate([[0.0]] + [t_wp[s] + Tg[s] * np.arange(1, n + 1) / n
                                       for s in range(n_seg)])
    h0 = np.diff(mesh0)
    tc0 = (mesh0[:-1, None] + h0[:, None] * tau_pts[None, 1:]).ravel()
    Ym0 = guess(mesh0).T / S[:, None]
    Yc0 = guess(tc0).T / S[:, None]
    fm = Ym0 * S[:, None]
    V0 = np.vstack([np.diff(fm[I_F, :]) / h0, np.diff(fm[I_M, :], axis=1) / h0]) / Sv[:, None]

    # ----------------------------------------------------------- objective ----------------
    T_ref = float(np.sum(Tg))
    reg = ca.sum2(H * ca.sum1(V_s * V_s))                                 # int |v/Sv|^2 dt
    if ctx.mode == "min_time":
        J = ca.sum1(Tseg) / T_ref + opts.regularization * reg / T_ref
    else:
        J = reg / ctx.T_total

    w = ca.veccat(Ym_s, Yc_s, V_s, Tseg)
    lbw = np.concatenate([(lbY / S[:, None]).ravel("F"), (lbC / S[:, None]).ravel("F"),
                          np.full(NV * N, -np.inf), np.full(n_seg, 0.02)])
    ubw = np.concatenate([(ubY / S[:, None]).ravel("F"), (ubC / S[:, None]).ravel("F"),
                          np.full(NV * N, np.inf), np.full(n_seg, 1e3)])
    w0 = np.clip(np.concatenate([Ym0.ravel("F"), Yc0.ravel("F"), V0.ravel("F"), Tg]), lbw, ubw)
    gg = ca.vertcat(*g_list)
    lbg_a = np.concatenate(lbg)
    ubg_a = np.concatenate(ubg)

    # measured on this machine (rest-to-rest, 1.1k variables): mumps_scaling = 0 (the default
    # 77 stalls at ~1e-6 steps: 670 iterations), AMD ordering (pivot_order 0) 2-3x faster
    # than MUMPS' automatic choice on the banded collocation KKT matrix.
    ipopt = {"tol": opts.tol, "max_iter": opts.max_iter, "print_level": opts.print_level,
             "linear_solver": opts.linear_solver, "mumps_scaling": 0,
             "mumps_pivot_order": 0, "sb": "yes", "mu_strategy": "adaptive"}
    spent += time.perf_counter() - t_setup0
    if opts.max_cpu_time is not None:
        ipopt["max_cpu_time"] = max(float(opts.max_cpu_time) - spent, 1e-3)
    if opts.max_wall_time is not None:
        ipopt["max_wall_time"] = max(float(opts.max_wall_time) - spent, 1e-3)
    nlp_opts = {"ipopt": ipopt, "print_time": False, "expand": opts.expand,
                "error_on_fail": False}
    cb = None
    if progress is not None:
        cb = ProgressCallback(w.numel(), gg.numel(), name="collocation_progress")
        cb.target, cb.lbg, cb.ubg = progress, lbg_a, ubg_a
        nlp_opts["iteration_callback"] = cb
        nlp_opts["iteration_callback_ignore_errors"] = True
    solver = ca.nlpsol("collocation", "ipopt", {"x": w, "f": J, "g": gg}, nlp_opts)
    setup_time = time.perf_counter() - t_setup0

    t0 = time.perf_counter()
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=lbg_a, ubg=ubg_a)
    solve_time = time.perf_counter() - t0
    st = solver.stats()

    wopt = np.asarray(sol["x"]).ravel()
    o = NX * (N + 1)
    Ym_v = wopt[:o].reshape((NX, N + 1), order="F") * S[:, None]
    Yc_v = wopt[o:o + NX * N * d].reshape((NX, N * d), order="F") * S[:, None]
    Tv = wopt[o + NX * N * d + NV * N:]
    mesh_t = np.concatenate([[0.0]] + [np.sum(Tv[:s]) + Tv[s] * np.arange(1, n + 1) / n
                                        for s in range(n_seg)])
    values = np.empty((N, d + 1, NX))
    values[:, 0, :] = Ym_v[:, :N].T
    values[:, 1:, :] = Yc_v.T.reshape(N, d, NX)
    g_val = np.asarray(sol["g"]).ravel()
    infeas = float(np.max(np.concatenate([np.maximum(lbg_a - g_val, 0.0),
                                          np.maximum(g_val - ubg_a, 0.0)])))
    return {"status": str(st.get("return_status", "unknown")),
            "success": bool(st.get("success", False)),
            "iterations": int(st.get("iter_count", 0)), "solve_time_s": solve_time,
            "setup_time_s": setup_time, "objective": float(sol["f"]),
            "n_variables": int(w.numel()), "n_constraints": int(gg.numel()),
            "intervals": N, "nlp_infeasibility": infeas, "mesh_t": mesh_t, "values": values,
            "Ym": Ym_v, "Tseg": Tv}


def _prechecks(mission, lim) -> None:
    """Necessary conditions at the rest start/goal (the flat planner's checks, eqs. 5-10 at rest).

    Hover ``f = (m_Q + m_L) g`` inside the planned thrust bounds, hanging tension ``m_L g >=
    tension_min``, the hanging cable (``x_L`` to ``x_L + l e3``) clear of every obstacle.
    """
    from planner.constraints import segment_distance

    veh = mission.vehicle
    hover = veh.hover_thrust
    if not lim.thrust_lower <= hover <= lim.thrust_upper:
        which = "thrust_upper" if hover > lim.thrust_upper else "thrust_lower"
        raise InfeasibleError(
            f"hover thrust (m_Q + m_L) g = {hover:.4g} N is outside the usable thrust "
            f"[{lim.thrust_lower:.4g}, {lim.thrust_upper:.4g}] N (after control_reserve)",
            worst_violation={"constraint": which, "time": 0.0,
                             "amount": max(hover - lim.thrust_upper, lim.thrust_lower - hover)
                             / lim.thrust_upper})
    hang = veh.load_mass * veh.gravity
    if hang < lim.tension_min:
        raise InfeasibleError(
            f"the hanging load's tension m_L g = {hang:.4g} N is below tension_min = "
            f"{lim.tension_min:.4g} N at rest",
            worst_violation={"constraint": "tension", "time": 0.0,
                             "amount": (lim.tension_min - hang) / lim.tension_scale})
    wps = mission.waypoints
    for k in range(lim.n_obstacles):
        c, r = lim.obstacle_centers[k], lim.obstacle_clearance[k]
        for i in (0, len(wps) - 1):
            a = np.asarray(wps[i].position, dtype=float).reshape(1, 3)
            dist = float(segment_distance(c, a + np.array([[0.0, 0.0, veh.cable_length]]), a)[0])
            if dist < r:
                which = "start" if i == 0 else "goal"
                raise InfeasibleError(
                    f"the {which} (load, cable, quadrotor hanging) is within obstacle {k} "
                    f"(distance {dist:.3g} m < radius + margin {r:.3g} m)",
                    worst_violation={"constraint": f"obstacle_{k}", "time": 0.0,
                                     "amount": (r - dist) / r})


def plan_collocation(mission, options: Optional[CollocationOptions] = None, *,
                     progress: Optional[Callable[[int, float, float], None]] = None,
                     plan_options=None, initial_guess=None) -> CollocationResult:
    """Plan ``mission`` by full-state direct collocation (eqs. 5-10, see the module doc).

    Parameters
    ----------
    mission : planner.mission.Mission
    options : CollocationOptions, optional
    progress : callable(iteration, objective, inf_pr), optional
        Called at every Ipopt iteration (the flat planner's progress signature).
    plan_options : planner.options.PlanOptions, optional
        Source of the default safety limits and obstacle margin (the flat planner's defaults
        when omitted), so both methods enforce identical constraints.
    initial_guess : PlanResult or CollocationResult, optional
        Start from this solved plan of the same mission (its exact samples and waypoint times)
        instead of the built-in guess: e.g. polish a flat plan by full-state collocation.

    Returns
    -------
    CollocationResult
        ``success`` is True (failures raise).  When the dense check fails, the mesh is refined
        (intervals doubled, warm-started from the previous solution) up to
        ``options.max_refinements`` times; ``stats`` sums iterations and times over all levels.

    Raises
    ------
    InvalidInputError
        Bad options or mission.
    InfeasibleError
        The mission fails the pre-checks, or Ipopt detected local infeasibility.
    SolverError
        Ipopt stopped without converging (iteration/time limit, restoration failure), or the
        dense check still fails after the refinements; status, worst violation, ``stats``.
    """
    from planner.constraints import check_samples, resolve_limits, worst_of
    from planner.mission import Mission
    from planner.options import PlanOptions

    t_start = time.perf_counter()
    if not isinstance(mission, Mission):
        raise InvalidInputError(
            f"mission must be a planner.mission.Mission, got {type(mission).__name__}")
    opts = CollocationOptions() if options is None else options
    if not isinstance(opts, CollocationOptions):
        raise InvalidInputError(
            f"options must be a CollocationOptions, got {type(opts).__name__}")
    if progress is not None and not callable(progress):
        raise InvalidInputError("progress must be callable(iteration, objective, inf_pr)")
    popts = PlanOptions() if plan_options is None else plan_options
    lim = resolve_limits(mission, popts)
    _prechecks(mission, lim)
    ctx = _context(mission, opts, lim)
    if initial_guess is None:
        Tg, guess = _initial_guess(ctx)
    else:
        if not (callable(getattr(initial_guess, "sample", None))
                and len(getattr(initial_guess, "waypoint_times", ())) == len(mission.waypoints)):
            raise InvalidInputError(
                "initial_guess must be a solved plan of this mission (sample(t) and one "
                f"waypoint time per waypoint), got {type(initial_guess).__name__}")
        Tg, guess = _guess_from_plan(initial_guess)
    n = opts.intervals_per_segment
    stats = {"method": "collocation", "iterations": 0, "solve_time_s": 0.0,
             "setup_time_s": 0.0, "refinements": 0}
    for level in range(opts.max_refinements + 1):
        out = _solve_level(ctx, n, Tg, guess, progress, time.perf_counter() - t_start)
        stats["iterations"] += out["iterations"]
        stats["solve_time_s"] += out["solve_time_s"]
        stats["setup_time_s"] += out["setup_time_s"]
        stats["refinements"] = level
        for k in ("objective", "n_variables", "n_constraints", "intervals", "nlp_infeasibility"):
            stats[k] = out[k]
        stats["intervals_per_segment"] = n
        stats["degree"] = opts.degree
        Ym = out["Ym"]
        stats["max_unit_q_error"] = float(np.max(np.abs(np.linalg.norm(Ym[I_Q], axis=0) - 1)))
        stats["max_unit_quat_error"] = float(
            np.max(np.abs(np.linalg.norm(Ym[I_QUAT], axis=0) - 1)))
        stats["max_omega_dot_q"] = float(np.max(np.abs(np.einsum("ij,ij->j", Ym[I_W], Ym[I_Q]))))
        res = CollocationResult(success=False, status=out["status"], message="", stats=stats,
                                duration=float(out["mesh_t"][-1]), mission=mission,
                                mesh_t=out["mesh_t"], values=out["values"], degree=opts.degree,
                                sample_dt=opts.sample_dt, limits_dict=mission.limits.to_dict(),
                                waypoint_times=tuple(float(v) for v in np.concatenate(
                                    [[0.0], np.cumsum(out["Tseg"])])))
        margins = check_samples(res.samples(opts.dense_dt), lim)
        worst = worst_of(margins)
        stats["max_violation"] = float(worst["amount"])
        stats["worst_constraint"] = worst["constraint"]
        stats["dense_check_margins"] = {k: v[0] for k, v in margins.items()}
        status, iters = out["status"], out["iterations"]
        if not out["success"]:
            stats["total_time_s"] = time.perf_counter() - t_start
            msg = (f"collocation solve failed: Ipopt {status} after {iters} iterations "
                   f"({out['solve_time_s']:.2f} s, {out['n_variables']} variables); worst "
                   f"violation {worst['constraint']} {worst['amount']:.3g} at "
                   f"t = {worst['time']:.3f} s")
            if status == "Infeasible_Problem_Detected":
                raise InfeasibleError(msg, status=status, worst_violation=worst)
            raise SolverError(msg, status=status, worst_violation=worst, stats=dict(stats))
        if worst["amount"] <= opts.check_tol:
            break
        if level == opts.max_refinements:
            stats["total_time_s"] = time.perf_counter() - t_start
            raise SolverError(
                f"collocation dense check failed: {worst['constraint']} violated by "
                f"{worst['amount']:.3g} (relative) at t = {worst['time']:.3f} s after "
                f"{level} refinements ({n} intervals per segment)", status=status,
                worst_violation=worst, stats=dict(stats))
        # refine: double the mesh, warm start from this solution's polynomials
        Tg, guess, n = out["Tseg"].copy(), res.state, 2 * n
    stats["total_time_s"] = time.perf_counter() - t_start
    msg = (f"collocation {mission.objective.mode} plan of {res.duration:.4g} s "
           f"({stats['iterations']} Ipopt iterations, {stats['refinements']} refinements)")
    return replace(res, success=True, message=msg, stats=stats)
