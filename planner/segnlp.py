r"""The per-segment spline NLP: one B-spline and one time scale per waypoint segment.

Decision variables
    ``x = (vec P, s)``: ``P`` stacks the control points :math:`P_i \in R^{n_i \times 3}` of
    every segment's clamped B-spline in its own normalised time :math:`\sigma = (t -
    t_i)/T_i \in [0, 1]`, and :math:`s_i = T_{0,i} / T_i` (``T_{0,i}`` a parameter: the
    segment's duration in the initial guess / previous solve) is the segment's time scale,
    so :math:`x_L^{(k)} = (s_i/T_{0,i})^k B_i^{(k)}(\sigma) P_i` is polynomial in the
    variables and every segment's duration is free.

Constraints
    * rest / velocity conditions at the start and the goal (derivatives
      :data:`planner.boundary.END_ORDERS` = 0..5 of x_L), the waypoint positions at both
      sides of every join and the (optional) waypoint velocities;
    * C^6 continuity of :math:`x_L` in ``t`` at every join, scaled to stay O(1): with
      :math:`\bar T = \sqrt{T_{0,i} T_{0,i+1}}` and :math:`r = \sqrt{T_{0,i+1}/T_{0,i}}`,
      :math:`\bar T^k (x^{(k)}_{i}(1) - x^{(k)}_{i+1}(0)) = (s_i r)^k a_k - (s_{i+1}/r)^k b_k`
      with :math:`a_k, b_k` the unit-norm basis rows times the control points. (Written in
      seconds, :math:`c^k a_k` with :math:`c = 1/T_i` of short segments and the raw
      :math:`B^{(6)}` rows of size :math:`d!\,h^{-6}` spans rows over ~10 orders of magnitude;
      see ``docs``/the report of issue 12.)
    * the limits table's rows at every collocation sample (:func:`planner.nlp._point_function`).
    * ``fixed_time``: :math:`\sum_i T_{0,i}/s_i = T` (scaled by ``T``).

Objective
    ``min_time``: :math:`w_T \sum_i T_{0,i}/s_i / \sum_i T_{0,i} + w_\tau \nu \sum_i
    \mathrm{tr}(P_i^T G P_i)`; ``fixed_time``: :math:`w_p \nu \sum_i (s_i \bar T/T_{0,i})^{2r-1}
    \mathrm{tr}(P_i^T G_i P_i)` (the smoothness integral up to a constant).

Every block of the constraint Jacobian and of the Lagrangian Hessian involves one segment
(or two at a join), so both are block-banded and the cost per iteration is linear in the
number of segments.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse

from dynamics.flatness import N_PARAMS

from .boundary import END_ORDERS, N_END_ROWS
from .cache import LRUCache
from .ipopt import ipopt_solver
from .ipopt_options import _IPOPT_BASE
from .limits import n_parameters, row_names
from .nlp import N_XD, _layout, _point_function, _point_hessian
from .progress import ProgressCallback
from .sample_functions import NLPSOL_OPTIONS
from .sample_hessian import SampleHessian, segment_bases
from .spline import basis_matrix, clamped_uniform_knots, derivative_gram

__all__ = ["SegStructure", "get_seg_solver"]


@dataclass(frozen=True)
class SegStructure:
    """Everything that changes the symbolic per-segment NLP (the cache key)."""

    degree: int
    seg_ctrl: tuple          # control points per segment
    seg_samples: tuple       # collocation samples per segment (uniform in sigma, ends incl.)
    rows: tuple              # planner.limits.active_rows
    smoothness_order: int
    fixed_time: bool = False
    #: warm start (refinement levels): Ipopt starts at the previous optimum with a small
    #: barrier parameter and no bound push, instead of re-centring (measured: re-centring
    #: a min-time optimum, which rides its limits, throws the first steps far out)
    warm: bool = False

    @property
    def S(self) -> int:
        return len(self.seg_ctrl)

    @property
    def n_tot(self) -> int:
        return int(sum(self.seg_ctrl))

    @property
    def n_x(self) -> int:
        return 3 * self.n_tot + self.S

    @property
    def n_lp(self) -> int:
        return max(n_parameters(self.rows), 1)

    @property
    def offsets(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(self.seg_ctrl)]).astype(int)

    def knots(self, i: int) -> np.ndarray:
        return clamped_uniform_knots(self.seg_ctrl[i], self.degree)

    def sigma(self, i: int) -> np.ndarray:
        return np.linspace(0.0, 1.0, self.seg_samples[i])

    def con_names(self) -> list[str]:
        return row_names(self.rows)


@dataclass
class SegSolver:
    structure: SegStructure
    solver: ca.Function
    n_x: int
    n_p: int
    n_g: int
    g_blocks: dict
    p_layout: dict
    build_time_s: float
    grams: list             # per-segment Gram matrices of the smoothness order
    ends: list              # per segment (B0 (7, n_i), B1 (7, n_i))
    blocks: list            # per segment basis stacks (7, N_i, n_i)
    lin: ca.Function        # (x, p) -> (g_lin, J)
    jac_lin: ca.Function    # (x, p) -> d g_lin / d x
    callback: object = None
    hess_cb: object = None


def _dm(A) -> ca.DM:
    csc = scipy.sparse.csc_matrix(A)
    csc.eliminate_zeros()
    csc.sort_indices()
    return ca.DM(ca.Sparsity(csc.shape[0], csc.shape[1], csc.indptr.tolist(),
                             csc.indices.tolist()), csc.data.tolist())


def _unit(row):
    nr = float(np.linalg.norm(row))
    return row / nr, nr


def _linear_part(st: SegStructure, ends, grams, p_layout, n_p):
    """Boundary, waypoint and continuity rows and the objective, as SX of (x, p)."""
    S, off = st.S, st.offsets
    xs, ps = ca.SX.sym("x", st.n_x), ca.SX.sym("p", n_p)
    Pall = ca.reshape(xs[:3 * st.n_tot], st.n_tot, 3)
    s = xs[3 * st.n_tot:]
    T0 = ps[p_layout["T0"]]
    w = ps[p_layout["w"]]
    Pi = [Pall[int(off[i]):int(off[i + 1]), :] for i in range(S)]
    parts, sizes = [], []

    def add(name, e):
        parts.append(e)
        sizes.append((name, e.numel()))

    def row(Bk, P):
        return ca.mtimes(ca.DM(Bk[None, :]), P).T

    for side, i, e in (("start", 0, 0), ("goal", S - 1, 1)):
        for k in END_ORDERS:
            u, _ = _unit(ends[i][e][k])
            add(f"{side}_d{k}", row(u, Pi[i]) * (s[i] / T0[i] if k == 1 else 1))
    for i in range(S - 1):
        u1, _ = _unit(ends[i][1][0])
        u0, _ = _unit(ends[i + 1][0][0])
        add(f"wp{i}_end", row(u1, Pi[i]))
        add(f"wp{i}_start", row(u0, Pi[i + 1]))
        uv, _ = _unit(ends[i][1][1])
        add(f"wp{i}_vel", row(uv, Pi[i]) * (s[i] / T0[i]))
        r = ca.sqrt(T0[i + 1] / T0[i])
        for k in range(1, N_XD):
            a, na = ends[i][1][k], np.linalg.norm(ends[i][1][k])
            b, nb = ends[i + 1][0][k], np.linalg.norm(ends[i + 1][0][k])
            sc = 1.0 / np.sqrt(na * nb)
            add(f"join{i}_d{k}", (s[i] * r) ** k * row(a * sc, Pi[i])
                - (s[i + 1] / r) ** k * row(b * sc, Pi[i + 1]))
    Tsum = ca.sum1(T0 / s)
    if st.fixed_time:
        add("duration", Tsum / ps[p_layout["T"]])
    quads = [ca.sum1(ca.sum2(Pi[i] * ca.mtimes(ca.DM(grams[i]), Pi[i]))) for i in range(S)]
    q = 2 * st.smoothness_order - 1
    Tbar = ca.sum1(T0) / S
    J = (w[0] * Tsum / ca.sum1(T0)
         + w[1] * sum((s[i] * Tbar / T0[i]) ** q * quads[i] for i in range(S))
         + w[2] * sum(quads))
    g = ca.vertcat(*parts)
    return xs, ps, g, J, sizes


def _colloc_part(st, blocks, x, p, p_layout, n_con):
    """Collocation rows (mapped per-sample Function) and their chain-rule Jacobian (MX)."""
    Bs, seg_of = segment_bases(blocks)
    N = seg_of.size
    n_tot = st.n_tot
    P = ca.reshape(x[:3 * n_tot], n_tot, 3)
    s = x[3 * n_tot:]
    T0 = p[p_layout["T0"]]
    Sel = scipy.sparse.csr_matrix((np.ones(N), (np.arange(N), seg_of)), shape=(N, st.S))
    SelDM = _dm(Sel)
    cs = (ca.mtimes(SelDM, s) / ca.mtimes(SelDM, T0)).T                  # 1 x N
    Yin = ca.mtimes(_dm(Bs), P).T                                          # 3 x 7N
    psi = ca.reshape(p[p_layout["psi"]], 1, 3 * N)
    veh, lp = p[p_layout["veh"]], p[p_layout["lp"]]
    point, point_jac = _point_function(st.rows, False, True)
    args = (Yin, psi, cs, ca.repmat(veh, 1, N), ca.repmat(lp, 1, N))
    gc = point.map(N, "serial")(*args)
    gcj, Jm = point_jac.map(N, "serial")(*args)
    rep = np.repeat(np.arange(N), n_con)
    Es = []
    for k in range(N_XD):
        Bk = scipy.sparse.block_diag([scipy.sparse.csr_matrix(B[k]) for B in blocks],
                                     format="csr")
        Es.append(_dm(Bk[rep]))
    cols = []
    for a in range(3):
        acc = None
        for k in range(N_XD):
            m = ca.vec(Jm[:, list(range(a + 3 * k, 22 * N, 22))])
            term = ca.mtimes(ca.diag(m), Es[k])
            acc = term if acc is None else acc + term
        cols.append(acc)
    SelRep = _dm(Sel[rep])
    mc = ca.vec(Jm[:, list(range(21, 22 * N, 22))]) / ca.mtimes(SelRep, T0)
    cols.append(ca.mtimes(ca.diag(mc), SelRep))
    return ca.vec(gc), ca.vec(gcj), ca.horzcat(*cols)


def _build(st: SegStructure, print_level, max_iter, tol, callback) -> SegSolver:
    t0 = time.perf_counter()
    d, S = st.degree, st.S
    blocks, ends, grams = [], [], []
    for i in range(S):
        kn = st.knots(i)
        sg = st.sigma(i)
        blocks.append(np.stack([basis_matrix(kn, d, sg, k) for k in range(N_XD)]))
        ends.append((np.vstack([basis_matrix(kn, d, [0.0], k) for k in range(N_XD)]),
                     np.vstack([basis_matrix(kn, d, [1.0], k) for k in range(N_XD)])))
        grams.append(derivative_gram(kn, d, st.smoothness_order))
    N = int(sum(st.seg_samples))
    p_layout = _layout([("veh", N_PARAMS), ("T0", S), ("w", 3), ("psi", 3 * N),
                        ("lp", st.n_lp), ("T", 1)])
    n_p = sum(sl.stop - sl.start for sl in p_layout.values())
    xs, ps, g_lin_sx, J_sx, sizes = _linear_part(st, ends, grams, p_layout, n_p)
    lin = ca.Function("seg_lin", [xs, ps], [g_lin_sx, J_sx], ["x", "p"], ["g", "f"])
    jac_lin = ca.Function("seg_jac_lin", [xs, ps], [ca.jacobian(g_lin_sx, xs)])
    n_lin = g_lin_sx.numel()
    n_con = len(st.con_names())
    x, p = ca.MX.sym("x", st.n_x), ca.MX.sym("p", n_p)
    g_lin, J = lin(x, p)
    gc, gcj, jac_c = _colloc_part(st, blocks, x, p, p_layout, n_con)
    sizes.append(("colloc", N * n_con))
    g = ca.vertcat(g_lin, gc)
    g_blocks = _layout(sizes)
    jac_g = ca.Function("seg_jac_g", [x, p], [ca.vertcat(g_lin, gcj),
                                               ca.vertcat(jac_lin(x, p), jac_c)],
                        ["x", "p"], ["g", "jac_g_x"])
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", n_lin + N * n_con)
    H = lam_f * ca.hessian(J_sx, xs)[0] + ca.hessian(ca.dot(lam_g[:n_lin], g_lin_sx), xs)[0]
    hess_rest = ca.Function("seg_hess_rest", [xs, ps, lam_f, lam_g], [ca.triu(H)],
                            ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    hess_cb = SampleHessian(blocks, d, _point_hessian(st.rows), p_layout, n_p, g.numel(),
                            g_blocks["colloc"], n_con, st.n_lp, hess_rest)
    ipopt = dict(_IPOPT_BASE, print_level=print_level, max_iter=max_iter, tol=tol,
                 acceptable_tol=max(tol * 100, 1e-6), acceptable_iter=10,
                 hessian_approximation="exact", mu_strategy="adaptive",
                 # measured: Ipopt's gradient-based row scaling divides the sample rows by
                 # their largest derivative, ~(n_spans/T_i)^k for the k-th derivative rows,
                 # which hides their violation; unscaled (every row is O(1) at its bound)
                 # the zig-zag-4 solve takes 72 instead of 156 iterations, and 10 control
                 # points per segment converge (they did not with the scaling)
                 nlp_scaling_method="none")
    if st.warm:
        ipopt.update(mu_init=1e-5, bound_push=1e-9, bound_frac=1e-9, slack_bound_push=1e-9,
                     slack_bound_frac=1e-9, max_iter=min(max_iter, 200))
    opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False, "expand": False,
            "jac_g": jac_g, "hess_lag": hess_cb, **NLPSOL_OPTIONS}
    if callback is not None:
        opts["iteration_callback"] = callback
        opts["iteration_callback_ignore_errors"] = True
    solver = ipopt_solver("slung_seg_plan", {"x": x, "p": p, "f": J, "g": g}, opts)
    sv = SegSolver(st, solver, st.n_x, n_p, g.numel(), g_blocks, p_layout,
                   time.perf_counter() - t0, grams, ends, blocks, lin, jac_lin)
    sv.hess_cb = hess_cb
    return sv


#: The built per-segment solvers (:func:`get_seg_solver`), the 48 most recently used
#: (refinement makes many shapes; :mod:`planner.cache`).
_SOLVERS = LRUCache(48)


def _n_g(st: SegStructure) -> int:
    n_lin = 2 * N_END_ROWS * 3 + (st.S - 1) * 3 * (3 + N_XD - 1) + int(st.fixed_time)
    return n_lin + int(sum(st.seg_samples)) * len(st.con_names())


def get_seg_solver(st: SegStructure, print_level: int, max_iter: int, tol: float):
    """Solver for ``st``, built once per process while among the most recently used
    (:data:`_SOLVERS`; returns ``(solver, was_cached)``)."""
    key = (st, print_level, max_iter, tol)
    sv = _SOLVERS.hit(key)
    if sv is not None:
        return sv, True
    cb = ProgressCallback(st.n_x, _n_g(st), name="slung_seg_progress")
    sv = _build(st, print_level, max_iter, tol, cb)
    sv.callback = cb
    return _SOLVERS.put(key, sv), False
