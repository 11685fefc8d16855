"""The spline NLP's rows other than the samples' (:mod:`planner.nlp`), and its sparse DM helper.

The rows: rest / velocity conditions at both ends (:data:`planner.boundary.END_ORDERS`,
normalised), the interior waypoint positions and velocities (fixed passage times: basis rows
as parameters; free: :func:`planner.passage.passage_rows`), the yaw rows
(:data:`planner.boundary.YAW_ROW_ORDERS`) and the passage-order rows.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .boundary import END_ORDERS, YAW_ROW_ORDERS
from .passage import passage_rows

__all__ = ["linear_rows", "sparse_dm"]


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

    ``planner.nlp._linear_part`` builds them in SX when the passage times are free (the MX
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
