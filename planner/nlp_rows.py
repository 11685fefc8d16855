"""The spline NLP's rows other than the samples' (:mod:`planner.nlp`), and its sparse DM helper.

The rows: rest / velocity conditions at both ends (:data:`planner.boundary.END_ORDERS`,
normalised), the interior waypoint positions and velocities (fixed passage times: basis rows
as parameters; free: :func:`planner.passage.passage_rows`), the yaw rows
(:data:`planner.boundary.YAW_ROW_ORDERS`) and the passage-order rows.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np

from .boundary import END_ORDERS, YAW_ROW_ORDERS
from .cache import LRUCache
from .passage import passage_rows, window_data, window_functions

__all__ = ["linear_rows", "linear_part", "sparse_dm", "repeated_rows_dm"]


def _column_major_dm(shape, rows, cols, vals) -> ca.DM:
    """DM of the given nonzeros, listed column by column with rows ascending."""
    colind = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=shape[1]))])
    return ca.DM(ca.Sparsity(shape[0], shape[1], colind.tolist(), rows.tolist()),
                 vals.tolist())


def sparse_dm(A: np.ndarray) -> ca.DM:
    """DM with structural zeros where ``A`` is exactly 0 (B-spline bases have local support).

    Built from the compressed columns directly (a dense ``DM(ndarray)`` conversion costs
    seconds at 32 waypoints; numpy's ``nonzero`` instead of scipy's CSC keeps scipy out of
    ``slung plan``'s imports: ~0.15 s).
    """
    A = np.asarray(A, dtype=float)
    cols, rows = np.nonzero(A.T)                 # column-major: by column, rows ascending
    return _column_major_dm(A.shape, rows, cols, A[rows, cols])


def repeated_rows_dm(A: np.ndarray, reps: int) -> ca.DM:
    """:func:`sparse_dm` of ``np.repeat(A, reps, axis=0)`` (every row ``reps`` times), from
    the nonzeros of ``A`` without forming the repeated dense matrix (the samples' chain-rule
    matrix of :func:`planner.nlp._build`: 0.48 s of each build at 64 waypoints)."""
    A = np.asarray(A, dtype=float)
    cols, rows = np.nonzero(A.T)                 # column-major, rows ascending per column
    rows_r = (rows[:, None] * reps + np.arange(reps)[None, :]).reshape(-1)
    return _column_major_dm((A.shape[0] * reps, A.shape[1]), rows_r, np.repeat(cols, reps),
                            np.repeat(A[rows, cols], reps))


def linear_rows(st, x, p, p_layout: dict, B0, B1, wp_rows=None):
    """The rows of the NLP other than the samples' (boundary, waypoint, yaw and passage-order
    rows), ``(g_lin, [(block name, size), ...])``, in the symbolic type of ``x``, ``p``
    (``st``: the :class:`planner.nlp.Structure`; ``B0``, ``B1``: the basis rows of
    derivatives 0..6 at tau = 0 and 1).

    :func:`linear_part` builds them in SX when the passage times are free, the waypoint
    rows as variables ``wp_rows`` = ``(wp_pos, wp_vel, wp_yaw)`` (the velocity rows before
    the time scale) filled by the window Functions of :mod:`planner.passage`; in MX
    otherwise (the MX Jacobian of the dense parametric rows ``Wpos P`` is the cheaper one);
    docs/mintime.md "Allocator and build". Without ``wp_rows`` the free passage rows are
    :func:`planner.passage.passage_rows` (the reference formulation of the tests).
    """
    n, nI = st.n_ctrl, st.n_interior
    P = ca.reshape(x[:3 * n], n, 3)
    cy = x[3 * n:4 * n] if st.yaw else None
    s = x[st.i_s]
    tau_p = x[st.i_s + 1:] if st.passage else None
    T0 = p[p_layout["T0"]]
    c = s / T0

    # boundary rows (planner.boundary.END_ORDERS), normalised (k = 1 carries the velocity,
    # hence the time scale)
    g_parts, sizes = [], []

    def add(name, expr):
        g_parts.append(expr)
        sizes.append((name, expr.numel()))

    for side, Bb in (("start", B0), ("goal", B1)):
        for k in END_ORDERS:
            row = Bb[k] / np.linalg.norm(Bb[k])
            e = ca.mtimes(sparse_dm(row[None, :]), P).T
            add(f"{side}_d{k}", e * c if k == 1 else e)
    if nI and st.passage:
        wp_pos, wp_vel, wp_yaw = wp_rows or passage_rows(st, P, cy, tau_p)
        add("wp_pos", wp_pos)
        add("wp_vel", wp_vel * c)
    elif nI:
        Wpos = _waypoint_matrix(p[p_layout["Wpos"]], nI, n, st.wp_support, st.degree)
        Wvel = _waypoint_matrix(p[p_layout["Wvel"]], nI, n, st.wp_support, st.degree)
        add("wp_pos", ca.vec(ca.mtimes(Wpos, P).T))
        add("wp_vel", ca.vec(ca.mtimes(Wvel, P).T) * c)
    if st.yaw:
        # psi and the yaw state (planner.boundary: psi' at rest; psi'' is M_z's, free) at both
        # ends (tau-derivative rows normalised; the derivatives' bounds are 0, so no time
        # scale), psi at the interior waypoints
        for side, Bb in (("yaw_start", B0), ("yaw_goal", B1)):
            ords = list(YAW_ROW_ORDERS)
            rows = Bb[ords] / np.linalg.norm(Bb[ords], axis=1, keepdims=True)
            add(side, ca.mtimes(sparse_dm(rows), cy))
        if nI:
            add("wp_yaw", wp_yaw if st.passage else ca.mtimes(Wpos, cy))
    if st.passage:
        # segment durations in normalised time, bounded below (planner.passage)
        add("wp_order", ca.diff(ca.vertcat(0.0, tau_p, 1.0)))

    return ca.vertcat(*g_parts), sizes


def _waypoint_matrix(w, nI: int, n: int, support: tuple, degree: int):
    """The parametric basis rows ``nI x n`` of the interior waypoints (fixed passage times),
    restricted to the ``degree + 1`` control points of each waypoint's knot span ``support``
    (:func:`planner.passage.waypoint_support`) when given: rows of ``d + 1`` nonzeros instead
    of ``n``, so the KKT matrix stays banded (dense rows made its factorisation superlinear
    in the waypoints)."""
    W = ca.reshape(w, nI, n)
    if not support:
        return W
    width = degree + 1
    rows = np.repeat(np.arange(nI), width)
    cols = (np.asarray(support, dtype=np.int64)[:, None] + np.arange(width)[None, :]).ravel()
    return ca.project(W, ca.Sparsity.triplet(nI, n, rows.tolist(), cols.tolist()))


#: The Functions of the non-sample rows with free passage times, by the structure without
#: its samples (:func:`linear_part`): a refined grid's NLP reuses its coarser grid's
#: (measured on the zig-zag of 16 waypoints, with the SX expansion they replaced: the
#: refined polish's build 1.81 -> 0.25 s). The 16 most recently used (:mod:`planner.cache`).
_LINEAR = LRUCache(16)


def linear_part(st, x, p, p_layout: dict, B0, B1):
    """``(g_lin, its Jacobian, lam -> Hessian of lam^T g_lin, block sizes)`` of
    :func:`linear_rows` on the MX variables ``x``, ``p`` of :func:`planner.nlp._build`.

    With free passage times: Functions of the parameters ahead of the limits' and the
    samples' only, assembled from one SX Function per window size
    (:func:`_passage_functions`, build time linear in the waypoints; the MX AD of the
    piecewise passage rows cost 1.65 s and 260 MB of the 16-waypoint build, the SX
    expansion of them all 2.1 s at 16 and 9 s at 64: docs/mintime.md "Allocator and build"
    and its section of 2026-12-25, fourth session), built once per structure without its
    samples (:data:`_LINEAR`); otherwise MX, whose matrix AD of the dense parametric
    waypoint rows ``Wpos P`` is the cheaper one (the SX Jacobian of those took 1.44 s at 32
    waypoints)."""
    if not st.passage:
        g_lin, sizes = linear_rows(st, x, p, p_layout, B0, B1)
        return (g_lin, ca.jacobian(g_lin, x),
                lambda lam: ca.hessian(ca.dot(lam, g_lin), x)[0], sizes)
    n_fix = p_layout["lp"].start      # (veh, T0, w, Wpos, Wvel): not the limits', samples'
    # linear_rows reads neither the sample grid nor the rows' limits, Hessian or objective
    key = (replace(st, n_colloc=0, extra_tau=(), rows=(), hessian="", smoothness_order=0),
           n_fix)
    funs = _LINEAR.hit(key)
    if funs is None:
        funs = _LINEAR.put(key, _passage_functions(st, p_layout, B0, B1, n_fix))
    g_fun, jac_fun, hess_fun, sizes = funs
    pf = p[:n_fix]
    return g_fun(x, pf), jac_fun(x, pf), lambda lam: hess_fun(x, pf, lam), list(sizes)


def _triplet_matrix(nrow: int, ncol: int, rows, cols, src, values):
    """Sparse ``nrow x ncol`` MX whose entry ``(rows[k], cols[k])`` is ``values[src[k]]``
    (entries that repeat a position are summed)."""
    rows, cols, src = (np.asarray(v, dtype=np.int64) for v in (rows, cols, src))
    key = cols * nrow + rows
    uniq, slot = np.unique(key, return_inverse=True)            # column-major: CCS order
    sp = ca.Sparsity.triplet(nrow, ncol, (uniq % nrow).tolist(), (uniq // nrow).tolist())
    if uniq.size == key.size:                                   # a selection (no sums)
        order = np.empty_like(src)
        order[slot] = src
        nz = values[order.tolist()]
    else:
        A = ca.DM(ca.Sparsity.triplet(uniq.size, values.numel(), slot.tolist(), src.tolist()),
                  1.0)
        nz = ca.mtimes(A, values)
    return ca.sparsity_cast(nz, sp)


def _nonzeros(M):
    """The structural nonzeros of an MX matrix as a column (column-major)."""
    return ca.sparsity_cast(M, ca.Sparsity.dense(M.nnz(), 1))


def _passage_functions(st, p_layout: dict, B0, B1, n_fix: int):
    """``(g, Jacobian, Hessian Functions, block sizes)`` of :func:`linear_rows` with free
    passage times, built in time linear in the waypoints.

    The waypoint rows ``w`` (positions, tau-velocities, yaw) come from one SX Function per
    window size (:func:`planner.passage.window_functions`, its spans' numbers an input;
    built once per process) called on each waypoint's ``z_i = (tau_i, its window's control
    points)``; the other rows are an SX Function ``G(x, p, w)``, affine in ``w``. Then, with
    ``g(x) = G(x, w(x))``: ``dg/dx = G_x + G_w W_x`` and, ``G`` being affine in ``w``,
    ``d2(lam^T g)/dx2 = G_xx + G_xw W_x + W_x^T G_wx + sum_k mu_k d2 w_k/dx2`` with
    ``mu = G_w^T lam``; each ``w_k`` depends on one waypoint's ``z_i`` only, so ``W_x`` and
    the last sum are scattered blocks. Measured (``python -m benchmarks.passage_build``,
    docs/mintime.md, fourth session of 2026-12-25): the same rows bit for bit, Jacobian and
    Hessian to ~1e-15 of their largest entry, as the SX expansion of the whole, whose build
    cost 2.1 / 5.2 / 9.1 s at 16 / 32 / 64 waypoints against 0.27 / 0.34 / 0.54 s.
    """
    n, nI, d = st.n_ctrl, st.n_interior, st.degree
    nc = 4 if st.yaw else 3
    knots = tuple(float(v) for v in st.knots)
    nw = (7 if st.yaw else 6) * nI
    # G(x, p, w): every row, the waypoint rows as the variables w (positions, velocities
    # before the time scale, yaw: linear_rows' order)
    xs, ps, ws = ca.SX.sym("x", st.n_x), ca.SX.sym("p", n_fix), ca.SX.sym("w", nw)
    g_sx, sizes = linear_rows(st, xs, ps, p_layout, B0, B1,
                              (ws[:3 * nI], ws[3 * nI:6 * nI],
                               ws[6 * nI:] if st.yaw else None))
    v = ca.vertcat(xs, ws)
    lam_sx = ca.SX.sym("lam_lin", g_sx.numel())
    G = ca.Function("lin_rows", [xs, ps, ws], [g_sx])
    G_jac = ca.Function("lin_rows_jac", [xs, ps, ws], [ca.jacobian(g_sx, v)])
    G_hess = ca.Function("lin_rows_hess", [xs, ps, ws, lam_sx],
                         [ca.hessian(ca.dot(lam_sx, g_sx), v)[0]])

    x, p, lam = ca.MX.sym("x", st.n_x), ca.MX.sym("p", n_fix), ca.MX.sym("lam", g_sx.numel())
    col = np.arange(n)
    w_parts, jac_parts, calls = [], [], []
    w_src = np.zeros(nw, dtype=np.int64)              # w index -> index in vertcat(w_parts)
    jr, jc, js = [], [], []                           # W_x triplets
    off_w = off_j = 0
    for i, (a, b) in enumerate(st.passage):
        m = b - a + 1 + d
        zi = [st.i_s + 1 + i] + [int(c * n + r) for c in range(nc) for r in col[a:a + m]]
        _, JF, HF = window_functions(b - a + 1, d, nc)
        z, D = x[zi], ca.DM(window_data(knots, d, (a, b)))
        w_i, J_i = JF(z, D)
        # rows of w_i: (pos x, y, z[, yaw], vel x, y, z[, yaw]) -> w indices (yaw velocity
        # unused)
        dest = [3 * i + c for c in range(3)] + ([6 * nI + i] if st.yaw else [])
        dest += [3 * nI + 3 * i + c for c in range(3)] + ([-1] if st.yaw else [])
        for r, k in enumerate(dest):
            if k >= 0:
                w_src[k] = off_w + r
        sp = JF.sparsity_out(1)
        rr, cc = np.array(sp.get_triplet())
        for kk, (r, q) in enumerate(zip(rr, cc, strict=True)):
            if dest[r] >= 0:
                jr.append(dest[r])
                jc.append(zi[q])
                js.append(off_j + kk)
        w_parts.append(w_i)
        jac_parts.append(_nonzeros(J_i))
        calls.append((HF, z, D, zi, dest))
        off_w += w_i.numel()
        off_j += sp.nnz()
    W = ca.vertcat(*w_parts)[w_src.tolist()]
    Wx = _triplet_matrix(nw, st.n_x, jr, jc, js, ca.vertcat(*jac_parts))
    nx = st.n_x
    Jv = G_jac(x, p, W)
    Hv = G_hess(x, p, W, lam)
    mu = ca.mtimes(Jv[:, nx:].T, lam)
    hr, hc, hs, h_parts, off_h = [], [], [], [], 0
    for HF, z, D, zi, dest in calls:
        mu_i = ca.vertcat(*[mu[k] if k >= 0 else ca.MX(0.0) for k in dest])
        H_i = HF(z, D, mu_i)
        rr, cc = np.array(HF.sparsity_out(0).get_triplet())
        hr += [zi[r] for r in rr]
        hc += [zi[q] for q in cc]
        hs += list(range(off_h, off_h + rr.size))
        h_parts.append(_nonzeros(H_i))
        off_h += rr.size
    T = ca.mtimes(Hv[:nx, nx:], Wx)
    H = Hv[:nx, :nx] + T + T.T + _triplet_matrix(nx, nx, hr, hc, hs, ca.vertcat(*h_parts))
    return (ca.Function("nlp_g_lin", [x, p], [G(x, p, W)], ["x", "p"], ["g"]),
            ca.Function("nlp_jac_lin", [x, p], [Jv[:, :nx] + ca.mtimes(Jv[:, nx:], Wx)]),
            ca.Function("nlp_hess_lin", [x, p, lam], [H]), sizes)
