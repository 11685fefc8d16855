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
from .passage import passage_rows

__all__ = ["linear_rows", "linear_part", "sparse_dm"]


def sparse_dm(A: np.ndarray) -> ca.DM:
    """DM with structural zeros where ``A`` is exactly 0 (B-spline bases have local support).

    Built from the compressed columns directly (a dense ``DM(ndarray)`` conversion costs
    seconds at 32 waypoints; numpy's ``nonzero`` instead of scipy's CSC keeps scipy out of
    ``slung plan``'s imports: ~0.15 s).
    """
    A = np.asarray(A, dtype=float)
    cols, rows = np.nonzero(A.T)                 # column-major: by column, rows ascending
    colind = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=A.shape[1]))])
    return ca.DM(ca.Sparsity(A.shape[0], A.shape[1], colind.tolist(), rows.tolist()),
                 A[rows, cols].tolist())


def linear_rows(st, x, p, p_layout: dict, B0, B1):
    """The rows of the NLP other than the samples' (boundary, waypoint, yaw and passage-order
    rows), ``(g_lin, [(block name, size), ...])``, in the symbolic type of ``x``, ``p``
    (``st``: the :class:`planner.nlp.Structure`; ``B0``, ``B1``: the basis rows of
    derivatives 0..6 at tau = 0 and 1).

    :func:`linear_part` builds them in SX when the passage times are free (the MX
    Jacobian and Hessian of the piecewise passage rows, :func:`planner.passage.passage_rows`,
    cost 1.65 s and 260 MB of the 16-waypoint build) and in MX otherwise (the MX Jacobian of
    the dense parametric rows ``Wpos P`` is the cheaper one); docs/mintime.md "Allocator
    and build".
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
        wp_pos, wp_vel, wp_yaw = passage_rows(st, P, cy, tau_p)
        add("wp_pos", wp_pos)
        add("wp_vel", wp_vel * c)
    elif nI:
        Wpos = ca.reshape(p[p_layout["Wpos"]], nI, n)
        Wvel = ca.reshape(p[p_layout["Wvel"]], nI, n)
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


#: The SX Functions of the non-sample rows with free passage times, by the structure
#: without its samples (:func:`linear_part`): a refined grid's NLP reuses its coarser grid's
#: (measured on the zig-zag of 16 waypoints: the refined polish's build 1.81 -> 0.25 s; the
#: free stage's, which makes them, 2.1-2.4 s). The 16 most recently used (:mod:`planner.cache`).
_LINEAR = LRUCache(16)


def linear_part(st, x, p, p_layout: dict, B0, B1):
    """``(g_lin, its Jacobian, lam -> Hessian of lam^T g_lin, block sizes)`` of
    :func:`linear_rows` on the MX variables ``x``, ``p`` of :func:`planner.nlp._build`.

    With free passage times the rows are an SX Function with SX derivatives (the MX AD of
    the piecewise passage rows cost 1.65 s and 260 MB of the 16-waypoint build;
    docs/mintime.md "Allocator and build"), of the parameters ahead of the limits' and the
    samples' only, and built once per structure without its samples (:data:`_LINEAR`);
    otherwise MX, whose matrix AD of the dense parametric waypoint rows ``Wpos P`` is the
    cheaper one (the SX Jacobian of those took 1.44 s at 32 waypoints)."""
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
        xs, ps = ca.SX.sym("x", st.n_x), ca.SX.sym("p", n_fix)
        g_sx, sizes = linear_rows(st, xs, ps, p_layout, B0, B1)
        lam_sx = ca.SX.sym("lam_lin", g_sx.numel())
        funs = _LINEAR.put(key, (
            ca.Function("nlp_g_lin", [xs, ps], [g_sx], ["x", "p"], ["g"]),
            ca.Function("nlp_jac_lin", [xs, ps], [ca.jacobian(g_sx, xs)]),
            ca.Function("nlp_hess_lin", [xs, ps, lam_sx],
                        [ca.hessian(ca.dot(lam_sx, g_sx), xs)[0]]), sizes))
    g_fun, jac_fun, hess_fun, sizes = funs
    pf = p[:n_fix]
    return g_fun(x, pf), jac_fun(x, pf), lambda lam: hess_fun(x, pf, lam), list(sizes)
