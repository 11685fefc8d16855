r"""The spline NLP over the flat outputs, built once per structure and solved with Ipopt.

Decision variables
    ``x = (vec(P), s)``: the control points :math:`P \in R^{n \times 3}` (m) of the load
    B-spline in normalised time :math:`\tau = t/T`, and the time scale
    :math:`s = T_0 / T` (``T_0`` a parameter: the initial/fixed duration), so that
    :math:`x_L^{(k)}(t) = (s/T_0)^k\, B^{(k)}(\tau) P` is polynomial in the variables
    (no division by the duration anywhere). With ``Structure.yaw`` (``PlanOptions(yaw=
    "joint")``) also the yaw spline's control points :math:`y \in R^n` (rad, same knots):
    ``x = (vec(P), y, s)`` and :math:`\psi^{(k)}(t) = (s/T_0)^k B^{(k)}(\tau) y`
    (the yaw is a flat output, Section III: it enters eqs. (9)-(10) through
    :math:`b_{1d} = (\cos\psi, \sin\psi, 0)`), with rows :math:`\psi(0)`,
    :math:`\psi'(0), \psi'(1)` (:data:`planner.boundary.YAW_ROW_ORDERS`: the yaw state,
    not the yaw moment), :math:`\psi(1)` and
    :math:`\psi(\tau_i)` at the interior waypoints (bounds: the given yaws or free).

Constraints (lbg/ubg carry every mission number, so one cached solver serves any mission
of the same shape)
    * rest / velocity conditions at :math:`\tau = 0, 1` (derivatives
      :data:`planner.boundary.END_ORDERS` = 0..5 of x_L: the state, not the moment), the
      interior waypoint positions and (optional) velocities;
    * at every collocation sample, through the flatness map ``flat_map`` (paper Section
      III; eqs. (1), (6), (8)-(10) hold by construction): the rows of the limits table
      :data:`planner.limits.LIMITS` (thrust, tension, tilt, cable angle, optional body rate,
      load speed, rotor thrusts and obstacle clearance of the cable segment).

Objective
    :math:`w_T / s + w_p\,\nu\, s^{2r-1}\,\mathrm{tr}(P^T G_r P) + w_\tau\,\nu\,
    \mathrm{tr}(P^T G_r P)`, where :math:`T^{1-2r}\,\mathrm{tr}(P^T G_r P) =
    \int_0^T \|x_L^{(r)}\|^2 dt` and :math:`\nu` normalises by the initial guess. ``min_time``
    uses :math:`(w_T, w_p, w_\tau) = (1, 0, \epsilon)`; ``fixed_time`` fixes ``s = 1`` and
    uses ``(0, 1, 0)``. With the yaw free, ``+ w_\psi\, y^T G_2 y`` (the normalised
    yaw-acceleration integral :math:`\int_0^1 (d^2\psi/d\tau^2)^2 d\tau`, a small
    regulariser: :data:`YAW_SMOOTH_WEIGHT`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dynamics.flatness import N_PARAMS, N_XL_DERIVS

from .boundary import N_END_ROWS, YAW_ROW_ORDERS
from .cache import LRUCache
from .ipopt import ipopt_solver
from .ipopt_options import (
    _IPOPT_BASE,
    FIXED_THETA_MAX_FACT,
    PASSAGE_THETA_MAX_FACT,
    PASSAGE_WATCHDOG_TRIGGER,
    WARM_START_OPTIONS,
)
from .limits import n_parameters, row_names
from .nlp_rows import linear_part, repeated_rows_dm
from .nlp_rows import sparse_dm as _sparse
from .progress import ProgressCallback
from .sample_functions import NLPSOL_OPTIONS
from .sample_functions import point_function as _point_function
from .sample_functions import point_hessian as _point_hessian
from .sample_hessian import IZ_C, N_YD, NZ_LOAD, SampleHessian
from .spline import basis_matrix, clamped_uniform_knots, derivative_gram, shared_basis_stack

__all__ = ["Structure", "get_solver", "solve_nlp", "ProgressCallback", "split_x", "join_x",
           "split_passage"]

N_XD = N_XL_DERIVS     # derivatives 0..6 of x_L in a jet (the flatness map's input)

#: Weight of the yaw-acceleration regulariser of the joint yaw (relative to the normalised
#: duration 1/s or the normalised smoothness; a 1 rad rest-to-rest turn costs >= 12 of it).
#: Measured (min_time, rotor limits): 1e-5 / 1e-6 give shorter plans (L-shaped move 2.404 ->
#: 2.338 -> 2.257 s; obstacle example 2.374 -> 2.286 s at 1e-5) but the L-BFGS solves of
#: rest-to-rest moves then take up to 5x the iterations (obstacle 103 -> 354); 1e-2 made a
#: plan longer than the held yaw's.
YAW_SMOOTH_WEIGHT = 1e-4

@dataclass(frozen=True)
class Structure:
    """Everything that changes the symbolic NLP (the cache key)."""

    degree: int
    n_ctrl: int
    n_colloc: int
    n_interior: int
    #: ``((family, rows), ...)`` of the limits table enforced (planner.limits.active_rows)
    rows: tuple
    smoothness_order: int
    #: "lbfgs", "exact" (exact Lagrangian Hessian assembled per sample,
    #: planner.sample_hessian.SampleHessian;
    #: min_time with 3+ waypoints) or "objective": exact Hessian of the objective only, the
    #: constraints' curvature dropped (fixed_time: an ill-conditioned quadratic that
    #: L-BFGS cannot resolve; the constraints' exact Hessians stall Ipopt, measured)
    hessian: str = "lbfgs"
    #: the yaw spline's control points are decision variables (``PlanOptions(yaw="joint")``)
    yaw: bool = False
    #: free waypoint passage times (:mod:`planner.passage`): one span window ``(j_lo, j_hi)``
    #: per interior waypoint; ``()``: the passage times are fixed parameters
    passage: tuple = ()
    #: samples in tau added to the uniform grid of ``n_colloc`` (a local refinement after a
    #: failed dense check, :func:`planner.grid.refined_samples`); sorted, none on the grid
    extra_tau: tuple = ()
    #: fixed passage times: each interior waypoint's knot span (its rows on the ``d + 1``
    #: control points there, :func:`planner.passage.waypoint_support`); ``()``: dense rows
    wp_support: tuple = ()

    @property
    def i_s(self) -> int:
        """Index of the time scale ``s`` in ``x``."""
        return (4 if self.yaw else 3) * self.n_ctrl

    @property
    def n_x(self) -> int:
        """Number of decision variables: ``(vec P, [y], s, [tau_1..tau_nI])``."""
        return self.i_s + 1 + len(self.passage)

    @property
    def knots(self) -> np.ndarray:
        return clamped_uniform_knots(self.n_ctrl, self.degree)

    @property
    def tau_colloc(self) -> np.ndarray:
        """The sample grid in tau: ``n_colloc`` uniform samples and ``extra_tau``, sorted."""
        tau = np.linspace(0.0, 1.0, self.n_colloc)
        return np.sort(np.concatenate([tau, self.extra_tau])) if self.extra_tau else tau

    @property
    def n_samples(self) -> int:
        """Number of samples (each with the rows of ``con_names``)."""
        return self.n_colloc + len(self.extra_tau)

    @property
    def n_lp(self) -> int:
        """Length of one sample's limit-parameter vector (planner.limits.row_parameters)."""
        return max(n_parameters(self.rows), 1)

    def con_names(self) -> list[str]:
        """Names of the per-sample constraints, in row order."""
        return row_names(self.rows)


@dataclass
class _Solver:
    structure: Structure
    solver: ca.Function
    n_x: int
    n_p: int
    n_g: int
    g_blocks: dict       # name -> slice of g
    p_layout: dict       # name -> slice of p
    build_time_s: float
    gram: np.ndarray
    B0: np.ndarray       # (7, n) basis derivative rows at tau = 0
    B1: np.ndarray       # (7, n) at tau = 1
    callback: object = None
    hess_cb: object = None


def _layout(sizes: list[tuple[str, int]]) -> dict:
    out, i = {}, 0
    for name, n in sizes:
        out[name] = slice(i, i + n)
        i += n
    return out


def _build(st: Structure, print_level: int, max_iter: int, tol: float,
           callback, warm: bool = False) -> _Solver:
    t0 = time.perf_counter()
    n, N, d = st.n_ctrl, st.n_samples, st.degree
    knots = st.knots
    tau = st.tau_colloc
    Bstack = shared_basis_stack(knots, d, tau)                           # (7, N, n)
    B0 = np.vstack([basis_matrix(knots, d, [0.0], k) for k in range(N_XD)])
    B1 = np.vstack([basis_matrix(knots, d, [1.0], k) for k in range(N_XD)])
    G = derivative_gram(knots, d, st.smoothness_order)
    nI, n_lp = st.n_interior, st.n_lp

    # the samples' parameters last: the non-sample rows' Functions do not depend on N
    p_layout = _layout([("veh", N_PARAMS), ("T0", 1), ("w", 3), ("Wpos", nI * n),
                        ("Wvel", nI * n), ("lp", n_lp), ("psi", 3 * N)])
    n_p = sum(sl.stop - sl.start for sl in p_layout.values())
    x = ca.MX.sym("x", st.n_x)
    p = ca.MX.sym("p", n_p)
    P = ca.reshape(x[:3 * n], n, 3)
    cy = x[3 * n:4 * n] if st.yaw else None                          # yaw control points
    s = x[st.i_s]
    veh = p[p_layout["veh"]]
    T0 = p[p_layout["T0"]]
    w = p[p_layout["w"]]
    c = s / T0

    # the non-sample rows (planner.nlp_rows), their Jacobian and Hessian
    g_lin, jac_lin, hess_lin, sizes = linear_part(st, x, p, p_layout, B0, B1)
    n_lin = g_lin.numel()
    g_parts = [g_lin]

    def add(name, expr):
        g_parts.append(expr)
        sizes.append((name, expr.numel()))

    # collocation: rows of Bs ordered (sample j, derivative k) -> columns of the 3 x 7N jet
    Bs = np.transpose(Bstack, (1, 0, 2)).reshape(N * N_XD, n)
    Yin = ca.mtimes(_sparse(Bs), P).T                                 # 3 x 7N (tau jets)
    if st.yaw:
        Bys = np.transpose(Bstack[:N_YD], (1, 0, 2)).reshape(N * N_YD, n)
        psi = ca.mtimes(_sparse(Bys), cy).T                           # 1 x 3N tau yaw jets
    else:
        psi = ca.reshape(p[p_layout["psi"]], 1, 3 * N)                # tau yaw jets
    lp = p[p_layout["lp"]]
    point, point_jac = _point_function(st.rows, st.yaw, st.hessian == "exact")
    args = (Yin, psi, ca.repmat(c, 1, N), ca.repmat(veh, 1, N), ca.repmat(lp, 1, N))
    gc = point.map(N, "serial")(*args)                                # n_con x N
    add("colloc", ca.vec(gc))
    g = ca.vertcat(*g_parts)
    g_blocks = _layout(sizes)

    # Jacobian by the chain rule through the per-sample Jacobians: the generic sparse
    # Jacobian needs one sweep of the whole graph per colour (~25); this needs one pass.
    n_con = len(st.con_names())
    nz = NZ_LOAD + (N_YD if st.yaw else 0)                            # (vec Y, c[, psi])
    gcj, Jm = point_jac.map(N, "serial")(*args)                       # Jm: n_con x nz N
    cols = []
    # one sparse product per coordinate a: J[r, a n + c] = sum_k Jm[con, z(a, k), j] B_k[j, c]
    # (r = j n_con + con) = (A_a E)[r, c], A_a = [diag(m_a0) ... diag(m_a6)] (R x 7R, its
    # nonzeros a permutation of Jm's), E = [B_0; ...; B_6] with each sample's basis row repeated
    # n_con times (7R x n). Measured (branch h-coarse): the same bits as the 21 diag products
    # summed before (rest_to_rest, zig-zag of 4, obstacle: identical control points), Jacobian
    # callback 0.19-0.24 -> 0.14-0.155 s over rest_to_rest's 35 calls, build time unchanged.
    R = N * n_con
    jj, cc = np.meshgrid(np.arange(N), np.arange(n_con), indexing="ij")
    base = (cc + n_con * nz * jj).reshape(-1)       # vec(Jm) index of (con, z=0, j), (j, con)
    E = ca.vertcat(*[repeated_rows_dm(Bstack[k], n_con) for k in range(N_XD)])
    vJ = ca.vec(Jm)

    def chain_product(zs):
        perm = np.concatenate([base + n_con * z for z in zs])
        sp = ca.Sparsity(R, len(zs) * R, np.arange(len(zs) * R + 1).tolist(),
                         np.tile(np.arange(R), len(zs)).tolist())
        A = ca.sparsity_cast(vJ[perm.tolist()], sp)
        return ca.mtimes(A, E if len(zs) == N_XD else E[:len(zs) * R, :])

    for a in range(3):
        cols.append(chain_product([a + 3 * k for k in range(N_XD)]))
    if st.yaw:
        cols.append(chain_product([NZ_LOAD + k for k in range(N_YD)]))
    cols.append(ca.vec(Jm[:, list(range(IZ_C, nz * N, nz))]) / T0)
    if st.passage:                       # the samples do not depend on the passage times
        cols.append(ca.MX(n_con * N, len(st.passage)))
    jac_colloc = ca.horzcat(*cols)
    jac_g = ca.Function("nlp_jac_g", [x, p], [ca.vertcat(g_lin, ca.vec(gcj)),
                                               ca.vertcat(jac_lin, jac_colloc)],
                        ["x", "p"], ["g", "jac_g_x"])

    quad = ca.sum1(ca.sum2(P * ca.mtimes(_sparse(G), P)))
    r = st.smoothness_order
    J = w[0] / s + w[1] * s ** (2 * r - 1) * quad + w[2] * quad
    if st.yaw:
        G2 = derivative_gram(knots, d, 2)
        J = J + YAW_SMOOTH_WEIGHT * ca.dot(cy, ca.mtimes(_sparse(G2), cy))

    opts = {"ipopt": dict(_IPOPT_BASE, print_level=print_level, max_iter=max_iter, tol=tol,
                          acceptable_tol=max(tol * 100, 1e-6), acceptable_iter=10),
            "print_time": False, "error_on_fail": False, **NLPSOL_OPTIONS,
            # MX with sparse basis matrices: as fast to evaluate as the SX expansion and
            # 10x cheaper to build (measured)
            "expand": False}
    opts["jac_g"] = jac_g
    hess_cb = None
    if st.hessian in ("objective", "exact"):
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.numel())
        H = lam_f * ca.hessian(J, x)[0]
        if st.hessian == "exact" or st.passage:
            # exact Hessian of the objective and of the boundary/waypoint rows (with free
            # passage times also for "objective"); the samples' part is the callback's
            H = H + hess_lin(lam_g[:n_lin])
        hess_rest = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.triu(H)],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        if st.hessian == "exact":
            hess_cb = SampleHessian([Bstack], st.degree, _point_hessian(st.rows, st.yaw),
                                    p_layout, n_p, g.numel(), g_blocks["colloc"], n_con,
                                    st.n_lp, hess_rest, yaw=st.yaw,
                                    n_extra=len(st.passage),
                                    convex_start=bool(st.passage))
            opts["hess_lag"] = hess_cb
        else:
            opts["hess_lag"] = hess_rest
        opts["ipopt"]["hessian_approximation"] = "exact"
        opts["ipopt"].pop("limited_memory_aug_solver", None)
        if st.hessian == "exact":
            # measured: the monotone barrier update fails waypoints_3d (500 iterations of
            # large regularisations), the adaptive one solves it in 42 and cuts the
            # iterations elsewhere by 10-70 %
            opts["ipopt"]["mu_strategy"] = "adaptive"
    if st.hessian == "exact" and not st.passage:
        opts["ipopt"]["theta_max_fact"] = FIXED_THETA_MAX_FACT
    if st.passage:
        opts["ipopt"]["theta_max_fact"] = PASSAGE_THETA_MAX_FACT
        opts["ipopt"]["watchdog_shortened_iter_trigger"] = PASSAGE_WATCHDOG_TRIGGER
    if warm:
        opts["ipopt"].update(WARM_START_OPTIONS)
    if callback is not None:
        opts["iteration_callback"] = callback
        opts["iteration_callback_ignore_errors"] = True
    solver = ipopt_solver("slung_plan", {"x": x, "p": p, "f": J, "g": g}, opts)
    sv = _Solver(st, solver, st.n_x, n_p, g.numel(), g_blocks, p_layout,
                 time.perf_counter() - t0, G, B0, B1)
    sv.hess_cb = hess_cb          # keep the Python callback alive as long as the solver
    return sv


def _n_g(st: Structure) -> int:
    n_yaw = (2 * len(YAW_ROW_ORDERS) + st.n_interior) if st.yaw else 0
    n_order = st.n_interior + 1 if st.passage else 0
    return (2 * N_END_ROWS * 3 + 6 * st.n_interior + n_yaw + n_order
            + len(st.con_names()) * st.n_samples)


#: The built solvers, by structure and Ipopt settings (:func:`get_solver`): the 16 most
#: recently used (one plan uses up to ~8 structures: stages, re-centred windows, refined
#: grids, warm-started variants; :mod:`planner.cache` has the memory measured).
_SOLVERS = LRUCache(16)

def get_solver(st: Structure, print_level: int, max_iter: int, tol: float,
               with_callback: bool = False, warm: bool = False) -> tuple[_Solver, bool]:
    """Solver for structure ``st``, built once per process while among the most recently
    used (:data:`_SOLVERS`; returns ``(solver, was_cached)``).
    ``with_callback`` is ignored: every solver carries the progress callback. ``warm``: the
    solver starts from the given multipliers (``NLPInput.lam_x0``, ``lam_g0``) and a small
    barrier parameter (:data:`WARM_START_OPTIONS`)."""
    key = (st, print_level, max_iter, tol) + (("warm",) if warm else ())
    sv = _SOLVERS.hit(key)
    if sv is not None:
        return sv, True
    cb = ProgressCallback(st.n_x, _n_g(st))
    sv = _build(st, print_level, max_iter, tol, cb, warm)
    sv.callback = cb
    return _SOLVERS.put(key, sv), False


@dataclass
class NLPInput:
    """Numbers of one solve (all mission data)."""

    veh: np.ndarray
    T0: float
    weights: tuple[float, float, float]
    psi_tau: np.ndarray        # (N, 3)
    Wpos: np.ndarray           # (nI, n)
    Wvel: np.ndarray           # (nI, n)
    lp: np.ndarray             # limit parameters of one sample (planner.limits.row_parameters)
    lbg: np.ndarray
    ubg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    x0: np.ndarray
    #: initial multipliers of the bounds on x and of the rows (warm-started solvers only)
    lam_x0: np.ndarray | None = None
    lam_g0: np.ndarray | None = None


def pack_params(sv: _Solver, inp: NLPInput) -> np.ndarray:
    lay = sv.p_layout
    p = np.zeros(sv.n_p)
    p[lay["veh"]] = inp.veh
    p[lay["T0"]] = inp.T0
    p[lay["w"]] = inp.weights
    p[lay["psi"]] = np.asarray(inp.psi_tau, dtype=float).reshape(-1)   # (j, k) order
    lp = np.asarray(inp.lp, dtype=float)
    p[lay["lp"]] = lp if lp.size else 0.0
    nI = sv.structure.n_interior
    if nI:
        p[lay["Wpos"]] = np.asarray(inp.Wpos, dtype=float).reshape(-1, order="F")
        p[lay["Wvel"]] = np.asarray(inp.Wvel, dtype=float).reshape(-1, order="F")
    return p


def split_x(st: Structure, x) -> tuple[np.ndarray, np.ndarray | None, float]:
    """``(P (n, 3), yaw control points (n,) or None, s)`` from the NLP variables ``x``
    (the free passage times, if any: :func:`split_passage`)."""
    x = np.asarray(x, dtype=float)
    n = st.n_ctrl
    return (x[:3 * n].reshape(n, 3, order="F"), x[3 * n:4 * n].copy() if st.yaw else None,
            float(x[st.i_s]))


def split_passage(st: Structure, x) -> np.ndarray:
    """The free interior passage times (normalised) in ``x`` (empty unless ``st.passage``)."""
    return np.asarray(x, dtype=float)[st.i_s + 1:st.n_x].copy()


def join_x(st: Structure, P, cy, s, tau_int=None) -> np.ndarray:
    """Inverse of :func:`split_x` and :func:`split_passage` (``cy`` ignored unless ``st.yaw``,
    ``tau_int``, the interior passage times, unless ``st.passage``)."""
    parts = [np.asarray(P, dtype=float).reshape(-1, order="F")]
    if st.yaw:
        parts.append(np.asarray(cy, dtype=float).reshape(-1))
    parts.append([float(s)])
    if st.passage:
        parts.append(np.asarray(tau_int, dtype=float).reshape(len(st.passage)))
    return np.concatenate(parts)


#: Largest violation of an equality row (boundary conditions, waypoints, yaw; in the rows'
#: normalised units: metres at the waypoints) of an iterate that is not a converged solution
#: but may be handed on as a plan (:func:`solve_nlp` ``best_plan_x``; planner.refine uses it
#: with a joint yaw spline, and projects the load spline onto its rows otherwise). A
#: converged solve meets them to ~1e-8; the restart points may be 1e-3 off
#: (``planner.refine.RESTART_FEASIBLE``), which at a waypoint is a 1 mm miss.
PLAN_EQUALITY_TOL = 1e-6


def solve_nlp(sv: _Solver, inp: NLPInput, progress=None, budget=None, max_violation=None,
              keep_best=None, infeasible_run=None, first_gain=None, convex_start=None):
    """Run Ipopt once; returns x, status, stats (no exceptions for solver failures).

    ``budget``: stop after this many iterations, ``max_violation``: when an iterate violates a
    row's bounds by more (status ``Maximum_Iterations_Exceeded`` either way, as at Ipopt's own
    ``max_iter``, which is fixed when the cached solver is built). ``keep_best``: also return
    ``best_x``, the iterate of least objective among those violating no row by more than
    this (None when there was none), and ``best_plan_x``, the same among the iterates that
    also meet every equality row to :data:`PLAN_EQUALITY_TOL`. ``infeasible_run = (level,
    count)``: stop when ``count`` consecutive iterates violate a row by more than ``level``;
    ``first_gain = (count, rel)``: when after ``count`` iterations no iterate within
    ``keep_best`` of every row had an objective ``rel`` (relative) below the start's (both
    also reported as ``Maximum_Iterations_Exceeded``). ``convex_start``: False to start a
    solve with free passage times on the exact Hessian
    (:meth:`planner.sample_hessian.SampleHessian.restart`; None: its default).
    """
    p = pack_params(sv, inp)
    cb = sv.callback
    if cb is not None:
        cb.arm(progress, inp.lbg, inp.ubg, budget, max_violation, keep_best,
               PLAN_EQUALITY_TOL, infeasible_run, first_gain)
    if sv.hess_cb is not None:
        sv.hess_cb.restart(None if convex_start is None
                           else bool(convex_start) and sv.hess_cb.convex_start)
    t0 = time.perf_counter()
    kw = {} if inp.lam_g0 is None else {"lam_x0": inp.lam_x0, "lam_g0": inp.lam_g0}
    res = sv.solver(x0=inp.x0, p=p, lbx=inp.lbx, ubx=inp.ubx, lbg=inp.lbg, ubg=inp.ubg, **kw)
    wall = time.perf_counter() - t0
    st = sv.solver.stats()
    status = str(st.get("return_status", "unknown"))
    best = best_plan = None
    if cb is not None:
        stopped, best, best_plan = cb.disarm()
        if stopped and status == "User_Requested_Stop":
            status = "Maximum_Iterations_Exceeded"
    return {"best_x": best, "best_plan_x": best_plan, "x": np.array(res["x"]).ravel(),
            "g": np.array(res["g"]).ravel(), "lam_x": np.array(res["lam_x"]).ravel(),
            "lam_g": np.array(res["lam_g"]).ravel(),
            "f": float(res["f"]), "status": status, "success": bool(st.get("success", False)),
            "iterations": int(st.get("iter_count", 0)), "solve_time_s": wall,
            "convex_hessian_evals": sv.hess_cb.convex_evals if sv.hess_cb is not None else 0}
