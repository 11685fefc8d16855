"""The NLP of one mesh level: variables, constraints, bounds, initial point, objective.

:func:`_build_nlp` transcribes the mission on ``n`` uniform intervals per waypoint segment
(Legendre-Gauss collocation, see :mod:`planner.collocation`) in named steps:

1. :func:`_variables` -- node states, collocation states, input rates (scaled), durations;
2. :func:`_collocation_rows` -- collocation defects and continuity at the mesh nodes;
3. :func:`_path_rows` -- the path constraints at nodes, collocation points and midpoints;
4. :func:`_yaw_rows`, :func:`_time_rows` -- waypoint yaws, waypoint times, fixed duration;
5. :func:`_state_bounds` -- thrust bounds and the boundary conditions (rest, waypoints);
6. :func:`_initial_point` -- the initial guess on the mesh;
7. :func:`_objective` -- ``min_time`` or ``fixed_time``.

The constraint rows are added in this order, so the NLP is the same for the same inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .context import _Context
from .model import (
    I_F,
    I_M,
    I_OM,
    I_Q,
    I_QUAT,
    I_VL,
    I_W,
    I_XL,
    NV,
    NX,
    _path_function,
    _yaw_quat,
    quat_to_rot_ca,
)
from .tables import _gauss_tables, _interval_function, _lagrange_basis


@dataclass(frozen=True)
class _Mesh:
    """Sizes of one mesh level.

    Attributes
    ----------
    n : int
        Intervals per waypoint segment.
    n_seg : int
        Waypoint segments.
    d : int
        Collocation degree (points per interval).
    """

    n: int
    n_seg: int
    d: int

    @property
    def N(self) -> int:
        """Mesh intervals in all."""
        return self.n_seg * self.n

    def node_times(self, starts, Tseg) -> np.ndarray:
        """Mesh node times (N+1,) of segments starting at ``starts`` with durations ``Tseg``."""
        n = self.n
        return np.concatenate([[0.0]] + [starts[s] + Tseg[s] * np.arange(1, n + 1) / n
                                          for s in range(self.n_seg)])


@dataclass
class _Variables:
    """Decision variables (scaled symbols) and their physical values (MX).

    Attributes
    ----------
    Ym_s, Yc_s, V_s, Tseg : casadi.MX
        Scaled node states (23 x N+1), collocation states (23 x N d), input rates (4 x N) and
        the segment durations (s).
    Ym, Yc, V : casadi.MX
        The same in SI units.
    H : casadi.MX
        Interval lengths (1 x N, s).
    Sdm : casadi.DM
        State scales (23).
    """

    Ym_s: ca.MX
    Yc_s: ca.MX
    V_s: ca.MX
    Tseg: ca.MX
    Ym: ca.MX
    Yc: ca.MX
    V: ca.MX
    H: ca.MX
    Sdm: ca.DM

    def vector(self) -> ca.MX:
        """The NLP variable vector ``w = (Ym_s, Yc_s, V_s, Tseg)``."""
        return ca.veccat(self.Ym_s, self.Yc_s, self.V_s, self.Tseg)


class _Rows:
    """Constraint rows ``lb <= g <= ub``, kept in the order they are added."""

    def __init__(self) -> None:
        self.g: list = []
        self.lb: list = []
        self.ub: list = []

    def add(self, g, lb, ub) -> None:
        """Append the rows ``g`` with bounds ``lb``, ``ub`` (arrays of ``g``'s length)."""
        self.g.append(g)
        self.lb.append(np.asarray(lb, dtype=float))
        self.ub.append(np.asarray(ub, dtype=float))

    def equal(self, g, value) -> None:
        """Append the equality rows ``g = value``."""
        self.add(g, value, value)

    def assemble(self) -> tuple:
        """``(g, lbg, ubg)``: the rows stacked."""
        return ca.vertcat(*self.g), np.concatenate(self.lb), np.concatenate(self.ub)


@dataclass
class _NLP:
    """One level's NLP ``min J(w) s.t. lbg <= g(w) <= ubg, lbw <= w <= ubw`` from ``w0``."""

    mesh: _Mesh
    w: ca.MX
    J: ca.MX
    g: ca.MX
    lbw: np.ndarray
    ubw: np.ndarray
    w0: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray


# ------------------------------------------------------------------ steps ---------------------

def _variables(ctx: _Context, mesh: _Mesh) -> _Variables:
    """Symbols of the scaled variables, their SI values and the interval lengths."""
    N, d, n, n_seg = mesh.N, mesh.d, mesh.n, mesh.n_seg
    Ym_s = ca.MX.sym("Ym", NX, N + 1)
    Yc_s = ca.MX.sym("Yc", NX, N * d)
    V_s = ca.MX.sym("V", NV, N)
    Tseg = ca.MX.sym("Tseg", n_seg)
    Sdm = ca.DM(ctx.S)
    Ym = Ym_s * ca.repmat(Sdm, 1, N + 1)
    Yc = Yc_s * ca.repmat(Sdm, 1, N * d)
    V = V_s * ca.repmat(ca.DM(ctx.Sv), 1, N)
    E = np.zeros((n_seg, N))
    for s in range(n_seg):
        E[s, s * n:(s + 1) * n] = 1.0 / n
    H = ca.mtimes(Tseg.T, ca.DM(E))                                       # 1 x N, s
    return _Variables(Ym_s=Ym_s, Yc_s=Yc_s, V_s=V_s, Tseg=Tseg, Ym=Ym, Yc=Yc, V=V, H=H,
                      Sdm=Sdm)


def _collocation_rows(ctx: _Context, mesh: _Mesh, v: _Variables, rows: _Rows) -> None:
    """Collocation defects (scaled) of every interval and continuity at the mesh nodes."""
    N, d = mesh.N, mesh.d
    F_int = _interval_function(d).map(N, "serial")
    defects, yend = F_int(v.Ym[:, :N], v.Yc, v.V, v.H, ca.DM(ctx.p), v.Sdm)
    rows.equal(ca.vec(defects), np.zeros(NX * d * N))
    rows.equal(ca.vec((v.Ym[:, 1:] - yend) / ca.repmat(v.Sdm, 1, N)), np.zeros(NX * N))


def _evaluation_points(mesh: _Mesh, v: _Variables) -> tuple:
    """States where the path constraints hold: ``(NX x n_pts MX, n_pts)``.

    The mesh nodes, the collocation points and the midpoints between consecutive points
    (interpolated: linear in the interval's values), so that the polynomials between the
    points stay inside the limits (the dense check) without refining the mesh.
    """
    N, d = mesh.N, mesh.d
    tau_pts, _, _ = _gauss_tables(d)
    tau_mid = 0.5 * (np.concatenate([tau_pts, [1.0]])[1:] + tau_pts)
    Lmid = _lagrange_basis(tau_pts, tau_mid)                            # (n_mid, d+1)
    pts = [v.Ym, v.Yc]
    for e in range(tau_mid.size):
        Ye = Lmid[e, 0] * v.Ym[:, :N]
        for j in range(d):
            Ye = Ye + Lmid[e, j + 1] * v.Yc[:, ca.Slice(j, N * d, d)]
        pts.append(Ye)
    return ca.horzcat(*pts), N + 1 + N * d + N * tau_mid.size


class _RowOptions:
    """The backoffs the limits table reads (collocation uses one for every row)."""

    def __init__(self, backoff: float):
        self.backoff = self.rate_backoff = self.rotor_backoff = float(backoff)


def _path_rows(ctx: _Context, mesh: _Mesh, v: _Variables, rows: _Rows) -> None:
    """The limits table's rows (planner.limits.LIMITS) at every evaluation point."""
    from planner.limits import active_rows, row_parameters

    table = active_rows(ctx.lim)
    lo, hi, lp = row_parameters(ctx.lim, ctx.mission.vehicle, _RowOptions(ctx.opts.backoff),
                                table)
    pts, n_pts = _evaluation_points(mesh, v)
    lp = lp if lp.size else np.zeros(1)
    G = _path_function(table).map(n_pts, "serial")(pts, ca.DM(ctx.p), ca.DM(lp))
    for r in range(len(lo)):
        if lo[r] == -math.inf and hi[r] == math.inf:
            continue              # a limit that is not enforced (tilt, cable angle)
        rows.add(G[r, :].T, np.full(n_pts, lo[r]), np.full(n_pts, hi[r]))


def _yaw_rows(ctx: _Context, mesh: _Mesh, v: _Variables, rows: _Rows) -> None:
    """Yaw where given (interior waypoints) and at the goal: ``b2 . b1d = 0`` (the flat yaw)."""
    wps = ctx.mission.waypoints
    n, N = mesh.n, mesh.N
    for i, w in enumerate(wps[1:-1], start=1):
        if w.yaw is not None:
            R = quat_to_rot_ca(v.Ym[I_QUAT, i * n])
            rows.equal(R[0, 1] * math.cos(w.yaw) + R[1, 1] * math.sin(w.yaw), np.zeros(1))
    qg = v.Ym[I_QUAT, N]
    psi_g = ctx.yaws[-1]
    rows.equal(math.sin(psi_g / 2) * qg[0] - math.cos(psi_g / 2) * qg[3], np.zeros(1))


def _time_rows(ctx: _Context, v: _Variables, rows: _Rows) -> None:
    """Waypoint times and the fixed total duration (linear in the segment durations)."""
    wps = ctx.mission.waypoints
    cum = ca.cumsum(v.Tseg)
    for i, w in enumerate(wps[1:], start=1):
        if w.time is not None:
            rows.equal(cum[i - 1], np.array([float(w.time)]))
    if ctx.mode == "fixed_time" and wps[-1].time is None:
        rows.equal(cum[len(wps) - 2], np.array([ctx.T_total]))


def _fix_rest(lbY: np.ndarray, ubY: np.ndarray, w, col: int, psi: float, f_hover: float,
              full: bool) -> None:
    """Fix the node ``col`` to rest at waypoint ``w`` (hanging cable, hover thrust, yaw ``psi``).

    The state as in the flat planner (:mod:`planner.boundary`) plus ``M = 0``: the inputs are
    states here, continuous in time (see :mod:`planner.collocation` for the measured cost of
    leaving ``M`` free at a rest node, as the flat planner does).
    ``full`` fixes the whole state (the start); otherwise only the independent components of
    ``q``, ``omega`` and ``quat`` are fixed (their norms and ``omega . q`` are conserved, see
    :mod:`planner.collocation`) and the yaw is a constraint row (:func:`_yaw_rows`).
    """
    def fix(sl, val):
        lbY[sl, col] = val
        ubY[sl, col] = val

    fix(I_XL, np.asarray(w.position, dtype=float))
    fix(I_VL, np.zeros(3) if w.velocity is None else np.asarray(w.velocity, dtype=float))
    fix(I_OM, 0.0)
    fix(I_F, f_hover)
    fix(I_M, 0.0)
    if full:
        fix(I_Q, np.array([0.0, 0.0, -1.0]))
        fix(I_W, 0.0)
        fix(I_QUAT, _yaw_quat(psi))
    else:   # q_x, q_y, omega_x, omega_y, quat_x, quat_y
        fix(slice(I_Q.start, I_Q.start + 2), 0.0)
        fix(slice(I_W.start, I_W.start + 2), 0.0)
        fix(slice(I_QUAT.start + 1, I_QUAT.start + 3), 0.0)


def _state_bounds(ctx: _Context, mesh: _Mesh) -> tuple:
    """Bounds ``(lbY, ubY, lbC, ubC)`` of the node and collocation states (SI units).

    Thrust inside the (backed-off) limits everywhere (``f`` is linear on each interval, so
    bounds at the points hold everywhere), rest at the start and the goal, the interior
    waypoints' positions and given velocities at their nodes.
    """
    lim, b = ctx.lim, ctx.opts.backoff
    wps = ctx.mission.waypoints
    n, N, d = mesh.n, mesh.N, mesh.d
    lbY = np.full((NX, N + 1), -np.inf)
    ubY = np.full((NX, N + 1), np.inf)
    lbC = np.full((NX, N * d), -np.inf)
    ubC = np.full((NX, N * d), np.inf)
    for B in (lbY, lbC):
        B[I_F, :] = lim.thrust_lower + b * lim.thrust_upper
    for B in (ubY, ubC):
        B[I_F, :] = lim.thrust_upper * (1 - b)
    _fix_rest(lbY, ubY, wps[0], 0, ctx.yaws[0], ctx.f_hover, True)
    _fix_rest(lbY, ubY, wps[-1], N, ctx.yaws[-1], ctx.f_hover, False)
    for i, w in enumerate(wps[1:-1], start=1):
        lbY[I_XL, i * n] = ubY[I_XL, i * n] = np.asarray(w.position, dtype=float)
        if w.velocity is not None:
            lbY[I_VL, i * n] = ubY[I_VL, i * n] = np.asarray(w.velocity, dtype=float)
    return lbY, ubY, lbC, ubC


def _initial_point(ctx: _Context, mesh: _Mesh, Tg: np.ndarray, guess) -> tuple:
    """Scaled initial values ``(Ym0, Yc0, V0)`` of the guess ``t -> y`` on the guess mesh.

    The input rates are the slopes of the guessed ``f`` and ``M`` between the nodes.
    """
    S, Sv = ctx.S, ctx.Sv
    mesh0 = mesh.node_times(np.concatenate([[0.0], np.cumsum(Tg)]), Tg)
    h0 = np.diff(mesh0)
    tau_pts, _, _ = _gauss_tables(mesh.d)
    tc0 = (mesh0[:-1, None] + h0[:, None] * tau_pts[None, 1:]).ravel()
    Ym0 = guess(mesh0).T / S[:, None]
    Yc0 = guess(tc0).T / S[:, None]
    fm = Ym0 * S[:, None]
    V0 = np.vstack([np.diff(fm[I_F, :]) / h0, np.diff(fm[I_M, :], axis=1) / h0]) / Sv[:, None]
    return Ym0, Yc0, V0


def _objective(ctx: _Context, v: _Variables, Tg: np.ndarray):
    """``min_time``: normalised duration + regulariser; ``fixed_time``: the regulariser.

    The regulariser is ``int |v / Sv|^2 dt`` (see :mod:`planner.collocation`).
    """
    T_ref = float(np.sum(Tg))
    reg = ca.sum2(v.H * ca.sum1(v.V_s * v.V_s))                           # int |v/Sv|^2 dt
    if ctx.mode == "min_time":
        return ca.sum1(v.Tseg) / T_ref + ctx.opts.regularization * reg / T_ref
    return reg / ctx.T_total


def _build_nlp(ctx: _Context, n: int, Tg: np.ndarray, guess) -> _NLP:
    """The NLP with ``n`` intervals per segment, started from ``guess`` with durations ``Tg``.

    Parameters
    ----------
    ctx : _Context
    n : int
        Intervals per waypoint segment.
    Tg : ndarray (n_seg,)
        Guessed segment durations (s).
    guess : callable
        ``t (M,) -> y (M, 23)``, the guessed state.

    Returns
    -------
    _NLP
    """
    mesh = _Mesh(n=n, n_seg=len(ctx.mission.waypoints) - 1, d=ctx.opts.degree)
    v = _variables(ctx, mesh)
    rows = _Rows()
    _collocation_rows(ctx, mesh, v, rows)
    _path_rows(ctx, mesh, v, rows)
    _yaw_rows(ctx, mesh, v, rows)
    _time_rows(ctx, v, rows)
    lbY, ubY, lbC, ubC = _state_bounds(ctx, mesh)
    Ym0, Yc0, V0 = _initial_point(ctx, mesh, Tg, guess)
    J = _objective(ctx, v, Tg)

    S = ctx.S[:, None]
    N, n_seg = mesh.N, mesh.n_seg
    lbw = np.concatenate([(lbY / S).ravel("F"), (lbC / S).ravel("F"),
                          np.full(NV * N, -np.inf), np.full(n_seg, 0.02)])
    ubw = np.concatenate([(ubY / S).ravel("F"), (ubC / S).ravel("F"),
                          np.full(NV * N, np.inf), np.full(n_seg, 1e3)])
    w0 = np.clip(np.concatenate([Ym0.ravel("F"), Yc0.ravel("F"), V0.ravel("F"), Tg]), lbw, ubw)
    g, lbg, ubg = rows.assemble()
    return _NLP(mesh=mesh, w=v.vector(), J=J, g=g, lbw=lbw, ubw=ubw, w0=w0, lbg=lbg, ubg=ubg)
