r"""The spline NLP over the flat outputs, built once per structure and solved with Ipopt.

Decision variables
    ``x = (vec(P), s)``: the control points :math:`P \in R^{n \times 3}` (m) of the load
    B-spline in normalised time :math:`\tau = t/T`, and the time scale
    :math:`s = T_0 / T` (``T_0`` a parameter: the initial/fixed duration), so that
    :math:`x_L^{(k)}(t) = (s/T_0)^k\, B^{(k)}(\tau) P` is polynomial in the variables
    (no division by the duration anywhere).

Constraints (lbg/ubg carry every mission number, so one cached solver serves any mission
of the same shape)
    * rest / velocity conditions at :math:`\tau = 0, 1` (derivatives 0..6 of x_L), the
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
    uses ``(0, 1, 0)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
import scipy.sparse

from dynamics.flatness import N_PARAMS, flatness_function

from .limits import n_parameters, nlp_rows, row_names
from .progress import ProgressCallback
from .sample_hessian import SampleHessian
from .spline import basis_matrix, clamped_uniform_knots, derivative_gram

__all__ = ["Structure", "get_solver", "solve_nlp", "ProgressCallback"]

N_XD = 7     # derivatives 0..6 of x_L

# Ipopt settings: measured on this machine, MUMPS stalls at tiny steps unless
# mumps_scaling = 0; single-threaded linear algebra is faster on 2 cores.
_IPOPT_BASE = {
    "mumps_scaling": 0,
    "nlp_scaling_method": "gradient-based",
    "sb": "yes",
    # default L-BFGS: on rest-to-rest moves the exact Hessians of the flatness constraints
    # stall Ipopt in tiny regularised steps while L-BFGS converges in ~20 iterations;
    # multi-waypoint min_time uses the exact Hessian (Structure.hessian, measured)
    "hessian_approximation": "limited-memory",
}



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

    @property
    def knots(self) -> np.ndarray:
        return clamped_uniform_knots(self.n_ctrl, self.degree)

    @property
    def tau_colloc(self) -> np.ndarray:
        return np.linspace(0.0, 1.0, self.n_colloc)

    @property
    def n_lp(self) -> int:
        """Length of one sample's limit-parameter vector (planner.limits.row_parameters)."""
        return max(n_parameters(self.rows), 1)

    def con_names(self) -> list[str]:
        """Names of the per-sample constraints, in row order."""
        return row_names(self.rows)


@lru_cache(maxsize=32)
def _point_function(rows: tuple) -> ca.Function:
    """Per-sample constraint vector and its Jacobian, as SX Functions.

    Inputs are the jet in normalised time ``Y`` (3x7, column k = d^k x_L / dtau^k), the yaw
    jet in normalised time (1x3), the time scale ``c = 1/T`` (so x_L^(k) = c^k Y_k), the
    vehicle vector and the limit parameters ``lp`` (bounds' scales, obstacle centres, the
    inverse mixer: :func:`planner.limits.row_parameters`); every row is O(1) at its limit.
    Returns ``(point, point_jac)``: ``point_jac`` gives ``[g, dg/d(vec Y, c)]``.
    """
    Ytau = ca.SX.sym("Y", 3, N_XD)
    Ptau = ca.SX.sym("psi_tau", 1, 3)
    c = ca.SX.sym("c")
    p = ca.SX.sym("p", N_PARAMS)
    lp = ca.SX.sym("lp", max(n_parameters(rows), 1))
    X = ca.horzcat(*[Ytau[:, k] * c ** k for k in range(N_XD)])
    Y = ca.horzcat(Ptau[0], Ptau[1] * c, Ptau[2] * c * c)
    out = flatness_function()(xL_d=X, psi_d=Y, p=p)
    gv = ca.vertcat(*nlp_rows(out, lp, p, rows))
    ins = [Ytau, Ptau, c, p, lp]
    names = ["Y", "psi_tau", "c", "p", "lp"]
    point = ca.Function("plan_point", ins, [gv], names, ["g"], {"cse": True})
    z = ca.vertcat(ca.vec(Ytau), c)
    # reverse mode, one row gradient per constraint (9 rows, 22 inputs): measured 17584 ->
    # 10359 instructions and 69 -> 43 ms per 1000 samples with the rotor rows (CPU)
    jac = ca.vertcat(*[ca.gradient(gv[i], z).T for i in range(gv.numel())])
    point_jac = ca.Function("plan_point_jac", ins, [gv, jac], names, ["g", "jac"], {"cse": True})
    return point, point_jac


@lru_cache(maxsize=32)
def _point_hessian(rows: tuple) -> ca.Function:
    """Hessian of ``lam . g`` (one sample) with respect to ``z = (vec Y, c)``, 22 x 22.

    Same inputs as :func:`_point_function` plus the sample's multipliers ``lam``.
    """
    point, _ = _point_function(rows)
    ins = [ca.SX.sym(point.name_in(i), point.sparsity_in(i)) for i in range(point.n_in())]
    lam = ca.SX.sym("lam", point.size1_out(0))
    gv = point(*ins)
    z = ca.vertcat(ca.vec(ins[0]), ins[2])
    H = ca.densify(ca.hessian(ca.dot(lam, gv), z)[0])   # dense: buffers are read as (22, 22)
    return ca.Function("plan_point_hess", ins + [lam], [H],
                       [point.name_in(i) for i in range(point.n_in())] + ["lam"], ["H"],
                       {"cse": True})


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
    Bstack: np.ndarray   # (7, N, n) basis at collocation samples
    callback: object = None
    hess_cb: object = None


def _sparse(A: np.ndarray) -> ca.DM:
    """DM with structural zeros where ``A`` is exactly 0 (B-spline bases have local support).

    Through scipy's CSC (a dense ``DM(ndarray)`` conversion costs seconds at 32 waypoints).
    """
    csc = scipy.sparse.csc_matrix(np.asarray(A, dtype=float))
    csc.eliminate_zeros()
    csc.sort_indices()
    return ca.DM(ca.Sparsity(csc.shape[0], csc.shape[1], csc.indptr.tolist(),
                             csc.indices.tolist()), csc.data.tolist())


def _layout(sizes: list[tuple[str, int]]) -> dict:
    out, i = {}, 0
    for name, n in sizes:
        out[name] = slice(i, i + n)
        i += n
    return out


def _build(st: Structure, print_level: int, max_iter: int, tol: float,
           callback) -> _Solver:
    t0 = time.perf_counter()
    n, N, d = st.n_ctrl, st.n_colloc, st.degree
    knots = st.knots
    tau = st.tau_colloc
    Bstack = np.stack([basis_matrix(knots, d, tau, k) for k in range(N_XD)])   # (7, N, n)
    B0 = np.vstack([basis_matrix(knots, d, [0.0], k) for k in range(N_XD)])
    B1 = np.vstack([basis_matrix(knots, d, [1.0], k) for k in range(N_XD)])
    G = derivative_gram(knots, d, st.smoothness_order)
    nI, n_lp = st.n_interior, st.n_lp

    p_layout = _layout([("veh", N_PARAMS), ("T0", 1), ("w", 3), ("psi", 3 * N),
                        ("Wpos", nI * n), ("Wvel", nI * n), ("lp", n_lp)])
    n_p = sum(sl.stop - sl.start for sl in p_layout.values())
    x = ca.MX.sym("x", 3 * n + 1)
    p = ca.MX.sym("p", n_p)
    P = ca.reshape(x[:3 * n], n, 3)
    s = x[3 * n]
    veh = p[p_layout["veh"]]
    T0 = p[p_layout["T0"]]
    w = p[p_layout["w"]]
    c = s / T0

    # boundary rows, normalised (k = 1 carries the velocity, hence the time scale)
    g_parts, sizes = [], []

    def add(name, expr):
        g_parts.append(expr)
        sizes.append((name, expr.numel()))

    for side, Bb in (("start", B0), ("goal", B1)):
        for k in range(N_XD):
            row = Bb[k] / np.linalg.norm(Bb[k])
            e = ca.mtimes(_sparse(row[None, :]), P).T
            add(f"{side}_d{k}", e * c if k == 1 else e)
    if nI:
        Wpos = ca.reshape(p[p_layout["Wpos"]], nI, n)
        Wvel = ca.reshape(p[p_layout["Wvel"]], nI, n)
        add("wp_pos", ca.vec(ca.mtimes(Wpos, P).T))
        add("wp_vel", ca.vec(ca.mtimes(Wvel, P).T) * c)

    g_lin = ca.vertcat(*g_parts)

    # collocation: rows of Bs ordered (sample j, derivative k) -> columns of the 3 x 7N jet
    Bs = np.transpose(Bstack, (1, 0, 2)).reshape(N * N_XD, n)
    Yin = ca.mtimes(_sparse(Bs), P).T                                 # 3 x 7N (tau jets)
    psi = ca.reshape(p[p_layout["psi"]], 1, 3 * N)                    # tau yaw jets
    lp = p[p_layout["lp"]]
    point, point_jac = _point_function(st.rows)
    args = (Yin, psi, ca.repmat(c, 1, N), ca.repmat(veh, 1, N), ca.repmat(lp, 1, N))
    gc = point.map(N, "serial")(*args)                                # n_con x N
    add("colloc", ca.vec(gc))
    g = ca.vertcat(*g_parts)
    g_blocks = _layout(sizes)

    # Jacobian by the chain rule through the per-sample Jacobians: the generic sparse
    # Jacobian needs one sweep of the whole graph per colour (~25); this needs one pass.
    n_con = len(st.con_names())
    gcj, Jm = point_jac.map(N, "serial")(*args)                       # Jm: n_con x 22N
    cols = []
    Es = [_sparse(np.repeat(Bstack[k], n_con, axis=0)) for k in range(N_XD)]  # (N n_con) x n
    for a in range(3):
        acc = None
        for k in range(N_XD):
            m = ca.vec(Jm[:, list(range(a + 3 * k, 22 * N, 22))])       # (j, con) order
            term = ca.mtimes(ca.diag(m), Es[k])
            acc = term if acc is None else acc + term
        cols.append(acc)
    cols.append(ca.vec(Jm[:, list(range(21, 22 * N, 22))]) / T0)
    jac_colloc = ca.horzcat(*cols)
    jac_lin = ca.jacobian(g_lin, x)
    jac_g = ca.Function("nlp_jac_g", [x, p], [ca.vertcat(g_lin, ca.vec(gcj)),
                                               ca.vertcat(jac_lin, jac_colloc)],
                        ["x", "p"], ["g", "jac_g_x"])

    quad = ca.sum1(ca.sum2(P * ca.mtimes(_sparse(G), P)))
    r = st.smoothness_order
    J = w[0] / s + w[1] * s ** (2 * r - 1) * quad + w[2] * quad

    opts = {"ipopt": dict(_IPOPT_BASE, print_level=print_level, max_iter=max_iter, tol=tol,
                          acceptable_tol=max(tol * 100, 1e-6), acceptable_iter=10),
            "print_time": False, "error_on_fail": False,
            # MX with sparse basis matrices: as fast to evaluate as the SX expansion and
            # 10x cheaper to build (measured)
            "expand": False}
    opts["jac_g"] = jac_g
    hess_cb = None
    if st.hessian in ("objective", "exact"):
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.numel())
        H = lam_f * ca.hessian(J, x)[0]
        if st.hessian == "exact":
            # exact Hessian of the objective and of the (bilinear) boundary rows; the
            # collocation part is added per sample by the callback
            n_lin = g_lin.numel()
            H = H + ca.hessian(ca.dot(lam_g[:n_lin], g_lin), x)[0]
        hess_rest = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.triu(H)],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        if st.hessian == "exact":
            hess_cb = SampleHessian([Bstack], st.degree, _point_hessian(st.rows), p_layout,
                                    n_p, g.numel(), g_blocks["colloc"], n_con, st.n_lp,
                                    hess_rest)
            opts["hess_lag"] = hess_cb
        else:
            opts["hess_lag"] = hess_rest
        opts["ipopt"]["hessian_approximation"] = "exact"
        if st.hessian == "exact":
            # measured: the monotone barrier update fails waypoints_3d (500 iterations of
            # large regularisations), the adaptive one solves it in 42 and cuts the
            # iterations elsewhere by 10-70 %
            opts["ipopt"]["mu_strategy"] = "adaptive"
    if callback is not None:
        opts["iteration_callback"] = callback
        opts["iteration_callback_ignore_errors"] = True
    solver = ca.nlpsol("slung_plan", "ipopt", {"x": x, "p": p, "f": J, "g": g}, opts)
    sv = _Solver(st, solver, 3 * n + 1, n_p, g.numel(), g_blocks, p_layout,
                 time.perf_counter() - t0, G, B0, B1, Bstack)
    sv.hess_cb = hess_cb          # keep the Python callback alive as long as the solver
    return sv


def _n_g(st: Structure) -> int:
    return 2 * N_XD * 3 + 6 * st.n_interior + len(st.con_names()) * st.n_colloc


_SOLVERS: dict = {}


def get_solver(st: Structure, print_level: int, max_iter: int, tol: float,
               with_callback: bool = False) -> tuple[_Solver, bool]:
    """Solver for structure ``st``, built once per process (returns ``(solver, was_cached)``).

    ``with_callback`` is ignored: every solver carries the progress callback (idle unless
    a ``progress`` callable is given), so a progress run reuses the cached solver.
    """
    key = (st, print_level, max_iter, tol)
    if key in _SOLVERS:
        return _SOLVERS[key], True
    cb = ProgressCallback(3 * st.n_ctrl + 1, _n_g(st))
    sv = _build(st, print_level, max_iter, tol, cb)
    sv.callback = cb
    _SOLVERS[key] = sv
    return sv, False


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


def solve_nlp(sv: _Solver, inp: NLPInput, progress=None) -> dict:
    """Run Ipopt once; returns x, status, stats (no exceptions for solver failures)."""
    p = pack_params(sv, inp)
    cb = sv.callback
    if cb is not None:
        cb.target = progress
        cb.lbg, cb.ubg = inp.lbg, inp.ubg
        cb.iteration = 0
    t0 = time.perf_counter()
    res = sv.solver(x0=inp.x0, p=p, lbx=inp.lbx, ubx=inp.ubx, lbg=inp.lbg, ubg=inp.ubg)
    wall = time.perf_counter() - t0
    st = sv.solver.stats()
    if cb is not None:
        cb.target = None
    return {"x": np.array(res["x"]).ravel(), "g": np.array(res["g"]).ravel(),
            "f": float(res["f"]), "status": str(st.get("return_status", "unknown")),
            "success": bool(st.get("success", False)), "iterations": int(st.get("iter_count", 0)),
            "solve_time_s": wall}
