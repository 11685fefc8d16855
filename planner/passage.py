r"""Free waypoint passage times: the time allocation as decision variables of :mod:`planner.nlp`.

With a fixed allocation the interior waypoint rows are linear, :math:`B(\tau_i) P = x_i`, with
the passage times :math:`\tau_i = t_i / T` fixed at the square-root-of-distance allocation
(:func:`planner.solve._allocation`). Free passage times make :math:`\tau_1 < \dots <
\tau_{K-2}` variables of the same NLP, so the optimiser moves time from the segments where
no limit binds to the ones where it does; with the one duration scale :math:`s = T_0/T` this
makes every segment duration :math:`T (\tau_{i+1} - \tau_i)` a decision variable (issue 12).

The load spline keeps its uniform knots; only the rows move. :math:`B(\tau)` is a piecewise
polynomial of degree ``d`` in :math:`\tau` that is :math:`C^{d-1}` at the (simple) interior
knots, so the rows :math:`B^{(k)}(\tau_i) P` (k = 0: position, k = 1: velocity, with the
time scale) are twice continuously differentiable in :math:`(\tau_i, P)` -- what Ipopt needs.
Each :math:`\tau_i` lives in a *window* of knot spans fixed when the NLP is built (from the
guess: between its neighbours' initial passage times, :func:`windows`), so its rows touch
only the ``d + 1 + (span count - 1)`` control points of that window: the Jacobian and Hessian
stay banded. On a window span the basis is written in the power basis of the local
coordinate :math:`u = (\tau - a_j)/h_j \in [0, 1]` (:func:`span_polynomials`, exact to
rounding), and the rows select the span with nested ``if_else`` (both sides of a knot agree
to order ``d - 1``). The NLP builds them from one Function per window size with the
spans' numbers an input (:func:`window_functions`, :func:`window_data`), its Jacobian and
Hessian the next orders' basis rows. When a solution puts some :math:`\tau_i` on its
window's edge the caller re-centres the windows and solves again (:func:`at_window_edge`).

Ordering rows keep every segment at least :data:`MIN_SEGMENT_FRACTION` of its initial share.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .spline import basis_matrix

__all__ = ["free_allocation", "passage_rows", "windows", "span_polynomials",
           "passage_function", "window_functions", "window_data", "WINDOW_ORDERS",
           "window_bounds",
           "at_window_edge", "waypoint_support", "MIN_SEGMENT_FRACTION"]

#: Lower bound of a segment's normalised duration, as a fraction of its share in the initial
#: allocation (keeps the passage times strictly ordered; never active at the measured optima).
MIN_SEGMENT_FRACTION = 0.05


def _span_of(knots: np.ndarray, degree: int, tau: float) -> int:
    """Index j of the non-empty knot span ``[knots[d + j], knots[d + j + 1])`` holding tau."""
    n = knots.size - degree - 1
    j = int(np.searchsorted(knots, tau, side="right")) - 1 - degree
    return min(max(j, 0), n - degree - 1)


def waypoint_support(knots, degree: int, tau_wp) -> tuple:
    """Knot span ``j`` of every interior waypoint of the allocation ``tau_wp`` (its basis
    rows are nonzero on the control points ``j .. j + degree`` only): the structure of the
    waypoint rows with fixed passage times (``Structure.wp_support``)."""
    knots = np.asarray(knots, dtype=float)
    return tuple(_span_of(knots, degree, float(t)) for t in np.asarray(tau_wp)[1:-1])


def windows(knots, degree: int, tau_wp) -> tuple:
    """Span windows ``((j_lo, j_hi), ...)`` of the interior waypoints (the NLP's structure).

    Waypoint ``i`` may move over the spans between its neighbours' passage times
    ``tau_wp[i-1]`` and ``tau_wp[i+1]`` (the start and the goal are fixed at 0 and 1).
    """
    knots = np.asarray(knots, dtype=float)
    tau_wp = np.asarray(tau_wp, dtype=float)
    out = []
    for i in range(1, tau_wp.size - 1):
        out.append((_span_of(knots, degree, tau_wp[i - 1]),
                    _span_of(knots, degree, tau_wp[i + 1])))
    return tuple(out)


def window_bounds(knots, degree: int, wins) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` normalised-time bounds of every passage time: its window's outer knots."""
    knots = np.asarray(knots, dtype=float)
    lo = np.array([knots[degree + a] for a, _ in wins])
    hi = np.array([knots[degree + b + 1] for _, b in wins])
    return lo, hi


def at_window_edge(knots, degree: int, wins, tau, rel: float = 1e-6) -> bool:
    """Whether some passage time sits on an edge of its window that is not the mission's
    start or goal (then the window limited the solution: re-centre and solve again)."""
    lo, hi = window_bounds(knots, degree, wins)
    tau = np.asarray(tau, dtype=float)
    tol = rel + 1e-3 * (hi - lo) / max(1, max(b - a + 1 for a, b in wins))
    low = (tau - lo < tol) & (lo > 0.0)
    high = (hi - tau < tol) & (hi < 1.0)
    return bool(np.any(low | high))


@lru_cache(maxsize=4096)
def _span_polynomials_cached(knots: tuple, degree: int, j: int):
    kn = np.asarray(knots)
    a, b = kn[degree + j], kn[degree + j + 1]
    h = b - a
    # Chebyshev points of the span: the power-basis fit is exact (degree d, d + 1 points)
    u = 0.5 - 0.5 * np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
    # the span's d + 1 functions from their own knots (the same recursion, entry by entry,
    # as on the whole knot vector, without its cost linear in the knot count)
    B = basis_matrix(kn[j:j + 2 * degree + 2], degree, a + h * u, 0)     # (pts, funcs)
    V = np.vander(u, degree + 1, increasing=True)                         # (pts, powers)
    C = np.linalg.solve(V, B)                                             # (powers, funcs)
    return float(a), float(h), C


def span_polynomials(knots, degree: int, j: int):
    """``(a, h, C)``: on span ``j`` (``[a, a + h]``) the nonzero basis functions
    ``B_{j..j+d}`` are ``sum_p C[p, f] u^p`` with ``u = (tau - a) / h``."""
    return _span_polynomials_cached(tuple(float(v) for v in np.asarray(knots)), int(degree),
                                    int(j))


def _derivative_coefficients(C: np.ndarray, h: float) -> np.ndarray:
    """Power coefficients of the tau-derivative of ``sum_p C[p] u^p``, ``u = (tau - a)/h``."""
    p = np.arange(1, C.shape[0])
    return (C[1:] * p[:, None]) / h


def _poly_rows(C: np.ndarray, u, h: float, Pw, k: int):
    """Row ``d^k/dtau^k B(tau) Pw`` on one span from its power coefficients (k = 0 or 1)."""
    if k == 1:
        C = _derivative_coefficients(C, h)
    coeffs = ca.DM(C.T)                       # (funcs, powers)
    powers = ca.vertcat(*[u ** q for q in range(C.shape[0])])
    basis = ca.mtimes(coeffs, powers)         # (funcs, 1)
    return ca.mtimes(basis.T, Pw)             # (1, cols)


@lru_cache(maxsize=256)
def passage_function(knots: tuple, degree: int, window: tuple, ncols: int) -> ca.Function:
    """SX Function ``(tau, Pw) -> (pos, vel)``: ``B(tau) Pw`` and ``B'(tau) Pw`` (1 x ncols,
    tau-derivative) for tau in the window ``(j_lo, j_hi)``; ``Pw`` holds the control points
    ``j_lo .. j_hi + d`` (rows) of the ``ncols`` splines (x, y, z[, yaw])."""
    j_lo, j_hi = window
    m = j_hi - j_lo + 1 + degree
    tau = ca.SX.sym("tau")
    Pw = ca.SX.sym("Pw", m, ncols)
    outs = []
    for k in (0, 1):
        expr = None
        for j in range(j_hi, j_lo - 1, -1):
            a, h, C = span_polynomials(knots, degree, j)
            r = _poly_rows(C, (tau - a) / h, h, Pw[j - j_lo:j - j_lo + degree + 1, :], k)
            if expr is None:
                expr = r
            else:
                expr = ca.if_else(tau < a + h, r, expr)
        outs.append(expr)
    return ca.Function("passage_rows", [tau, Pw], outs, ["tau", "Pw"], ["pos", "vel"])


#: Tau-derivative orders of the basis carried by :func:`window_data` (rows: 0, 1; their
#: Jacobian: 1, 2; the Hessian of the rows: 2, 3).
WINDOW_ORDERS = 4


def window_data(knots: tuple, degree: int, window: tuple) -> np.ndarray:
    """The numbers of :func:`window_functions` for one window ``(j_lo, j_hi)``: per span
    (a column) its left knot ``a``, right knot ``a + h``, width ``h`` and the power
    coefficients of the basis and its first three tau-derivatives on it (row-major, as
    :func:`span_polynomials`, then :func:`_derivative_coefficients` per order)."""
    cols = []
    for j in range(window[0], window[1] + 1):
        a, h, C = _span_polynomials_cached(knots, int(degree), int(j))
        parts = [[a, a + h, h]]
        for _ in range(WINDOW_ORDERS):
            parts.append(C.ravel())
            C = _derivative_coefficients(C, h)
        cols.append(np.concatenate(parts))
    return np.array(cols).T


@lru_cache(maxsize=64)
def window_functions(spans: int, degree: int, ncols: int):
    r"""SX Functions of the rows of a passage time over a window of ``spans`` knot spans,
    the spans' numbers an input (:func:`window_data`), so one set serves every window of
    that size in every structure (built once per process, 40 ms at 14 spans: the
    linear-time build of :func:`planner.nlp_rows.linear_part`).

    Variables ``z = (tau, vec Pw)`` (``Pw``: the window's ``m = spans + degree`` control
    points of the ``ncols`` splines, column-major); rows ``w = (Pw^T R_0, Pw^T R_1)``
    (``2 ncols``), where ``R_k(tau)`` is the window's row of the k-th tau-derivative of the
    basis (the span holding tau selected as in :func:`passage_function`: the same values, bit
    for bit). The rows being linear in ``Pw``, their derivatives are the next orders' rows:
    :math:`\partial w / \partial \tau = (P_w^T R_1, P_w^T R_2)`, :math:`\partial
    (P_w^T R_k)_c / \partial P_w[:, c] = R_k^T`, and the Hessian of :math:`\mu^T w` has
    only the tau row and column: :math:`\mu_p^T P_w^T R_2 + \mu_v^T P_w^T R_3` and
    :math:`\mu_{p,c} R_1 + \mu_{v,c} R_2`.
    Returns ``(rows(z, D) -> w, jac(z, D) -> (w, dw/dz), hess(z, D, mu) -> d2(mu^T w)/dz2)``.
    """
    d1 = degree + 1
    m = spans + degree
    nz = 1 + m * ncols
    z = ca.SX.sym("z", nz)
    D = ca.SX.sym("D", 3 + sum((d1 - k) * d1 for k in range(WINDOW_ORDERS)), spans)
    tau, Pw = z[0], ca.reshape(z[1:], m, ncols)
    R = []
    for k in range(WINDOW_ORDERS):
        lo = 3 + sum((d1 - q) * d1 for q in range(k))
        expr = None
        for j in range(spans - 1, -1, -1):
            a, b, h = D[0, j], D[1, j], D[2, j]
            coeffs = ca.reshape(D[lo:lo + (d1 - k) * d1, j], d1, d1 - k)   # (funcs, powers)
            u = (tau - a) / h
            basis = ca.mtimes(coeffs, ca.vertcat(*[u ** q for q in range(d1 - k)]))
            row = ca.vertcat(ca.SX(j, 1), basis, ca.SX(m - j - d1, 1))
            expr = row if expr is None else ca.if_else(tau < b, row, expr)
        R.append(expr)
    rows = [ca.mtimes(Pw.T, r) for r in R]              # (ncols x 1) per order
    w = ca.vertcat(rows[0], rows[1])
    eye = ca.SX.eye(ncols)
    jac = ca.vertcat(ca.horzcat(rows[1], ca.kron(eye, R[0].T)),
                     ca.horzcat(rows[2], ca.kron(eye, R[1].T)))
    mu = ca.SX.sym("mu", 2 * ncols)
    mp, mv = mu[:ncols], mu[ncols:]
    h_tt = ca.dot(mp, rows[2]) + ca.dot(mv, rows[3])
    h_tp = ca.vec(ca.mtimes(R[1], mp.T) + ca.mtimes(R[2], mv.T))       # (m ncols), column-major
    hess = ca.blockcat([[h_tt, h_tp.T], [h_tp, ca.SX(nz - 1, nz - 1)]])
    return (ca.Function("window_rows", [z, D], [w], ["z", "D"], ["w"]),
            ca.Function("window_jac", [z, D], [w, jac], ["z", "D"], ["w", "jac_w_z"]),
            ca.Function("window_hess", [z, D, mu], [hess], ["z", "D", "mu"], ["hess"]))


def passage_rows(st, P, cy, tau_p):
    """The interior waypoint rows of :mod:`planner.nlp` (``st`` its Structure) at the free
    passage times ``tau_p``:
    ``(wp_pos, wp_vel, wp_yaw)`` in the order of the fixed-allocation rows (waypoint-major
    x, y, z; the velocity row in normalised time, before the time scale)."""
    d, knots = st.degree, tuple(float(v) for v in st.knots)
    cols = ca.horzcat(P, cy) if st.yaw else P
    pos, vel, yaw = [], [], []
    for i, win in enumerate(st.passage):
        m = win[1] - win[0] + 1 + d
        f = passage_function(knots, d, win, cols.shape[1])
        rp, rv = f(tau_p[i], cols[win[0]:win[0] + m, :])
        pos.append(rp[:, :3].T)
        vel.append(rv[:, :3].T)
        if st.yaw:
            yaw.append(rp[:, 3])
    return ca.vertcat(*pos), ca.vertcat(*vel), (ca.vertcat(*yaw) if st.yaw else None)


def free_allocation(mission, opts, joint: bool, yaw_values) -> bool:
    """Whether the interior waypoints' passage times are decision variables
    (:mod:`planner.passage`; ``PlanOptions.allocation``).

    Never when no interior waypoint exists, when an interior waypoint gives a time (the times
    fix the allocation), or when the held yaw profile turns between waypoints (its
    transitions are placed at the allocation's times; a joint yaw moves with the rows).
    """
    if opts.allocation == "fixed" or len(mission.waypoints) < 3:
        return False
    if any(w.time is not None for w in mission.waypoints[1:-1]):
        return False
    if not joint and float(np.ptp(yaw_values)) != 0.0:
        return False
    return True
