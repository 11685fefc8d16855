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
      III; eqs. (1), (6), (8)-(10) hold by construction): thrust, tension, tilt, cable
      angle, optional body rate and load speed, and the squared distance of every
      obstacle centre to the cable segment :math:`x_Q .. x_L` (squared distance to a convex
      set is C^1).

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

from dynamics.flatness import N_PARAMS, flatness_function

from .spline import basis_matrix, clamped_uniform_knots, derivative_gram

__all__ = ["Structure", "get_solver", "solve_nlp"]

N_XD = 7     # derivatives 0..6 of x_L
_CLIP = 0.0

# Ipopt settings: measured on this machine, MUMPS stalls at tiny steps unless
# mumps_scaling = 0; single-threaded linear algebra is faster on 2 cores.
_IPOPT_BASE = {
    "mumps_scaling": 0,
    "nlp_scaling_method": "gradient-based",
    "sb": "yes",
    # exact Hessians of the flatness constraints are strongly indefinite here and stall
    # Ipopt in tiny regularised steps; L-BFGS converges in tens of iterations (measured)
    "hessian_approximation": "limited-memory",
}



@dataclass(frozen=True)
class Structure:
    """Everything that changes the symbolic NLP (the cache key)."""

    degree: int
    n_ctrl: int
    n_colloc: int
    n_interior: int
    n_obstacles: int
    has_rate: bool
    has_speed: bool
    smoothness_order: int
    #: "lbfgs" (min_time) or "objective": exact Hessian of the objective only, the
    #: constraints' curvature dropped (fixed_time: an ill-conditioned quadratic that
    #: L-BFGS cannot resolve; the constraints' exact Hessians stall Ipopt, measured)
    hessian: str = "lbfgs"

    @property
    def knots(self) -> np.ndarray:
        return clamped_uniform_knots(self.n_ctrl, self.degree)

    @property
    def tau_colloc(self) -> np.ndarray:
        return np.linspace(0.0, 1.0, self.n_colloc)

    def con_names(self) -> list[str]:
        """Names of the per-sample constraints, in row order."""
        names = ["thrust", "tension", "tilt", "cable_angle"]
        if self.has_rate:
            names.append("body_rate")
        if self.has_speed:
            names.append("load_speed")
        names += [f"obstacle_{k}" for k in range(self.n_obstacles)]
        return names


@lru_cache(maxsize=None)
def _point_function(n_obs: int, has_rate: bool, has_speed: bool) -> ca.Function:
    """Per-sample constraint vector and its Jacobian, as SX Functions.

    Inputs are the jet in normalised time ``Y`` (3x7, column k = d^k x_L / dtau^k), the yaw
    jet in normalised time (1x3), the time scale ``c = 1/T`` (so x_L^(k) = c^k Y_k), the
    vehicle vector, the obstacle centres (3 x K) and the scales
    ``(max_body_rate, max_load_speed, clearance_1..K)``; every row is O(1) at its limit.
    Returns ``(point, point_jac)``: ``point_jac`` gives ``[g, dg/d(vec Y, c)]``.
    """
    Ytau = ca.SX.sym("Y", 3, N_XD)
    Ptau = ca.SX.sym("psi_tau", 1, 3)
    c = ca.SX.sym("c")
    p = ca.SX.sym("p", N_PARAMS)
    C = ca.SX.sym("centres", 3, max(n_obs, 1))
    sc = ca.SX.sym("scales", 2 + max(n_obs, 1))
    X = ca.horzcat(*[Ytau[:, k] * c ** k for k in range(N_XD)])
    Y = ca.horzcat(Ptau[0], Ptau[1] * c, Ptau[2] * c * c)
    out = flatness_function()(xL_d=X, psi_d=Y, p=p)
    mQ, mL, g = p[0], p[1], p[3]
    f_hover = (mQ + mL) * g
    rows = [out["f"] / f_hover, out["tension"] / (mL * g), out["R"][8], -out["q"][2]]
    if has_rate:
        rows.append(ca.sumsqr(out["Omega"]) / sc[0] ** 2)
    if has_speed:
        rows.append(ca.sumsqr(out["vL"]) / sc[1] ** 2)
    xL, xQ = out["xL"], out["xQ"]
    ab = xL - xQ
    for k in range(n_obs):
        ck = C[:, k]
        u = ca.fmin(ca.fmax(ca.dot(ck - xQ, ab) / ca.sumsqr(ab), 0), 1)
        rows.append(ca.sumsqr(ck - xQ - u * ab) / sc[2 + k] ** 2)
    gv = ca.vertcat(*rows)
    ins = [Ytau, Ptau, c, p, C, sc]
    names = ["Y", "psi_tau", "c", "p", "centres", "scales"]
    point = ca.Function("plan_point", ins, [gv], names, ["g"], {"cse": True})
    jac = ca.jacobian(gv, ca.vertcat(ca.vec(Ytau), c))
    point_jac = ca.Function("plan_point_jac", ins, [gv, jac], names, ["g", "jac"], {"cse": True})
    return point, point_jac


@lru_cache(maxsize=None)
def _point_hessian(n_obs: int, has_rate: bool, has_speed: bool) -> ca.Function:
    """Hessian of ``lam . g`` (one sample) with respect to ``z = (vec Y, c)``, 22 x 22.

    Same inputs as :func:`_point_function` plus the sample's multipliers ``lam``.
    """
    point, _ = _point_function(n_obs, has_rate, has_speed)
    ins = [ca.SX.sym(point.name_in(i), point.sparsity_in(i)) for i in range(point.n_in())]
    lam = ca.SX.sym("lam", point.size1_out(0))
    gv = point(*ins)
    z = ca.vertcat(ca.vec(ins[0]), ins[2])
    H = ca.hessian(ca.dot(lam, gv), z)[0]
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
    ctrl_fun: object = None


def _sparse(A: np.ndarray) -> ca.DM:
    """DM with structural zeros where ``A`` is exactly 0 (B-spline bases have local support)."""
    return ca.sparsify(ca.DM(np.ascontiguousarray(A, dtype=float)))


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
    nI, nO = st.n_interior, st.n_obstacles

    p_layout = _layout([("veh", N_PARAMS), ("T0", 1), ("w", 3), ("psi", 3 * N),
                        ("Wpos", nI * n), ("Wvel", nI * n), ("obs", 3 * max(nO, 1)),
                        ("scales", 2 + max(nO, 1))])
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
    obs = ca.reshape(p[p_layout["obs"]], 3, max(nO, 1))
    scales = p[p_layout["scales"]]
    point, point_jac = _point_function(nO, st.has_rate, st.has_speed)
    args = (Yin, psi, ca.repmat(c, 1, N), ca.repmat(veh, 1, N), ca.repmat(obs, 1, N),
            ca.repmat(scales, 1, N))
    gc = point.map(N, "serial")(*args)                                # n_con x N
    add("colloc", ca.vec(gc))
    g = ca.vertcat(*g_parts)
    g_blocks = _layout(sizes)

    # Jacobian by the chain rule through the per-sample Jacobians: the generic sparse
    # Jacobian needs one sweep of the whole graph per colour (~25); this needs one pass.
    n_con = len(st.con_names())
    gcj, Jm = point_jac.map(N, "serial")(*args)                       # Jm: n_con x 22N
    cols = []
    for a in range(3):
        acc = None
        for k in range(N_XD):
            m = ca.vec(Jm[:, list(range(a + 3 * k, 22 * N, 22))])       # (j, con) order
            E = _sparse(np.repeat(Bstack[k], n_con, axis=0))          # (N n_con) x n
            term = ca.mtimes(ca.diag(m), E)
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
    if st.hessian in ("objective", "convex"):
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.numel())
        H = lam_f * ca.hessian(J, x)[0]
        if st.hessian == "convex":
            # exact Hessian of the objective and of the (bilinear) boundary rows; the
            # collocation part is added per sample by the callback
            n_lin = g_lin.numel()
            H = H + ca.hessian(ca.dot(lam_g[:n_lin], g_lin), x)[0]
        hess_rest = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.triu(H)],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        if st.hessian == "convex":
            hess_cb = _ConvexHessian(st, Bstack, p_layout, n_p, g.numel(), g_blocks["colloc"],
                                     n_con, hess_rest)
            opts["hess_lag"] = hess_cb
        else:
            opts["hess_lag"] = hess_rest
        opts["ipopt"]["hessian_approximation"] = "exact"
    if callback is not None:
        opts["iteration_callback"] = callback
        opts["iteration_callback_ignore_errors"] = True
    solver = ca.nlpsol("slung_plan", "ipopt", {"x": x, "p": p, "f": J, "g": g}, opts)
    sv = _Solver(st, solver, 3 * n + 1, n_p, g.numel(), g_blocks, p_layout,
                 time.perf_counter() - t0, G, B0, B1, Bstack)
    sv.hess_cb = hess_cb          # keep the Python callback alive as long as the solver
    return sv


class _ConvexHessian(ca.Callback):
    r"""Hessian of the Lagrangian with every sample's curvature projected onto the PSD cone.

    The Lagrangian is :math:`\sigma J(x) + \sum_j \lambda_j^T g_j(z_j) + \lambda_b^T g_b(x)`
    with :math:`z_j = A_j x = (\mathrm{vec}\,Y_j, s/T_0)` linear in the variables (the
    spline jets at collocation sample ``j`` depend on ``d + 1`` control points only). Its
    Hessian is :math:`\sigma \nabla^2 J + \nabla^2 (\lambda_b^T g_b)
    + \sum_j A_j^T H_j A_j`, :math:`H_j = \nabla^2_z (\lambda_j^T g_j)` (22 x 22, exact
    SX). Each :math:`H_j` is replaced by its PSD part (eigenvalues clipped at 0) before the
    sum: the flatness constraints' curvature is strongly indefinite in directions that
    the near-linear min-time objective does not fix, and Ipopt's remedy (adding
    :math:`\delta I` to the whole Hessian) then stalls in tiny steps; the clipped sum is
    PSD, so no global regularisation is needed, and it keeps the exact positive
    curvature that L-BFGS needs hundreds of iterations to learn (measured).
    """

    def __init__(self, st, Bstack, p_layout, n_p, n_g, colloc, n_con, hess_rest):
        ca.Callback.__init__(self)
        n, N, d = st.n_ctrl, st.n_colloc, st.degree
        self.n, self.N, self.n_con = n, N, n_con
        self.n_x = 3 * n + 1
        self.n_p, self.n_g = n_p, n_g
        self.p_layout, self.colloc = p_layout, colloc
        self.Bs = np.ascontiguousarray(np.transpose(Bstack, (1, 0, 2)).reshape(N * N_XD, n))
        # local support of every sample: d + 1 consecutive control points from i0
        nz = np.any(Bstack != 0.0, axis=0)                                # (N, n)
        i0 = np.array([np.nonzero(r)[0][0] for r in nz])
        i0 = np.minimum(i0, n - (d + 1))
        w = d + 1
        for j in range(N):
            assert not np.any(nz[j, :i0[j]]) and not np.any(nz[j, i0[j] + w:])
        self.A = np.zeros((N, 22, 3 * w + 1))
        for k in range(N_XD):
            rows = np.take_along_axis(Bstack[k], i0[:, None] + np.arange(w)[None, :], axis=1)
            for a in range(3):
                self.A[:, a + 3 * k, a * w:(a + 1) * w] = rows
        gidx = np.concatenate([(i0[:, None] + np.arange(w)[None, :] + n * a)
                               for a in range(3)] + [np.full((N, 1), 3 * n)], axis=1)
        iu = np.triu_indices(3 * w + 1)
        self.iu = iu
        rows_s, cols_s = gidx[:, iu[0]].ravel(), gidx[:, iu[1]].ravel()   # local order is
        # monotone in the global index, so the local upper triangle is the global one
        self.hess_rest = hess_rest
        sp_rest = hess_rest.sparsity_out(0)
        r_rest, c_rest = (np.array(v, dtype=np.int64) for v in sp_rest.get_triplet())
        nx = self.n_x
        keys = np.unique(np.concatenate([cols_s * nx + rows_s, c_rest * nx + r_rest]))
        cols_u, rows_u = keys // nx, keys % nx
        colind = np.searchsorted(cols_u, np.arange(nx + 1))
        self.sp = ca.Sparsity(nx, nx, colind.tolist(), rows_u.tolist())
        self.pos_s = np.searchsorted(keys, cols_s * nx + rows_s)
        self.pos_rest = np.searchsorted(keys, c_rest * nx + r_rest)
        self.nnz = keys.size
        self.hmap = _point_hessian(st.n_obstacles, st.has_rate, st.has_speed).map(N, "serial")
        self.n_obs = st.n_obstacles
        self.construct("slung_convex_hessian", {})

    def get_n_in(self):
        return 4

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ("x", "p", "lam_f", "lam_g")[i]

    def get_name_out(self, i):
        return "triu_hess_gamma_x_x"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense((self.n_x, self.n_p, 1, self.n_g)[i], 1)

    def get_sparsity_out(self, i):
        return self.sp

    def eval(self, arg):
        x = np.array(arg[0]).ravel()
        p = np.array(arg[1]).ravel()
        lam_g = np.array(arg[3]).ravel()
        n, N, lay = self.n, self.N, self.p_layout
        P = x[:3 * n].reshape(n, 3, order="F")
        T0 = float(p[lay["T0"]][0])
        c = x[3 * n] / T0
        Y = (self.Bs @ P).T                                    # 3 x 7N, (j, k) columns
        nO = max(self.n_obs, 1)
        H = self.hmap(Y, p[lay["psi"]].reshape(1, -1), np.full((1, N), c),
                      np.tile(p[lay["veh"]][:, None], (1, N)),
                      np.tile(p[lay["obs"]].reshape(nO, 3).T, (1, N)),
                      np.tile(p[lay["scales"]][:, None], (1, N)),
                      lam_g[self.colloc].reshape(N, self.n_con).T)
        H = np.array(H).reshape(22, N, 22).transpose(1, 0, 2)   # (N, 22, 22)
        H = 0.5 * (H + np.transpose(H, (0, 2, 1)))
        if _CLIP is None:
            Hp = H
        else:
            ev, V = np.linalg.eigh(H)
            Hp = np.einsum("nik,nk,njk->nij", V, np.maximum(ev, _CLIP * np.abs(ev)), V)
        A = self.A.copy()
        A[:, 21, -1] = 1.0 / T0
        Hl = np.transpose(A, (0, 2, 1)) @ Hp @ A                # (N, 25, 25)
        vals = np.bincount(self.pos_s, weights=Hl[:, self.iu[0], self.iu[1]].ravel(),
                           minlength=self.nnz)
        rest = self.hess_rest(arg[0], arg[1], arg[2], arg[3])
        vals += np.bincount(self.pos_rest, weights=np.array(rest.nonzeros()),
                            minlength=self.nnz)
        return [ca.DM(self.sp, vals)]


class _ProgressCallback(ca.Callback):
    """Ipopt iteration callback forwarding (iteration, objective, inf_pr) to a callable."""

    def __init__(self, n_x: int, n_g: int):
        ca.Callback.__init__(self)
        self._sizes = {"x": (n_x, 1), "f": (1, 1), "g": (n_g, 1), "lam_x": (n_x, 1),
                       "lam_g": (n_g, 1), "lam_p": (0, 1)}
        self.target = None
        self.lbg = None
        self.ubg = None
        self.iteration = 0
        self.construct("slung_progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(*self._sizes.get(ca.nlpsol_out(i), (0, 1)))

    def eval(self, arg):
        if self.target is not None:
            names = ca.nlpsol_out()
            gval = np.array(arg[names.index("g")]).ravel()
            inf_pr = 0.0
            if self.lbg is not None and gval.size:
                inf_pr = float(max(0.0, np.max(self.lbg - gval), np.max(gval - self.ubg)))
            fval = float(np.array(arg[names.index("f")]).ravel()[0])
            it = self.iteration
            self.iteration += 1
            self.target(it, fval, inf_pr)
        return [0]


def _n_g(st: Structure) -> int:
    return 2 * N_XD * 3 + 6 * st.n_interior + len(st.con_names()) * st.n_colloc


_SOLVERS: dict = {}


def get_solver(st: Structure, print_level: int, max_iter: int, tol: float,
               with_callback: bool = False) -> tuple[_Solver, bool]:
    """Solver for structure ``st``, built once per process (returns ``(solver, was_cached)``)."""
    key = (st, print_level, max_iter, tol, with_callback)
    if key in _SOLVERS:
        return _SOLVERS[key], True
    cb = _ProgressCallback(3 * st.n_ctrl + 1, _n_g(st)) if with_callback else None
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
    obs_centers: np.ndarray    # (K, 3)
    scales: np.ndarray         # (2 + max(K, 1),) body rate, load speed, clearances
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
    p[lay["scales"]] = inp.scales
    nI = sv.structure.n_interior
    if nI:
        p[lay["Wpos"]] = np.asarray(inp.Wpos, dtype=float).reshape(-1, order="F")
        p[lay["Wvel"]] = np.asarray(inp.Wvel, dtype=float).reshape(-1, order="F")
    if sv.structure.n_obstacles:
        p[lay["obs"]] = np.asarray(inp.obs_centers, dtype=float).T.reshape(-1, order="F")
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


# ------------------------------------------------------ per-segment time allocation ------

@dataclass(frozen=True)
class SegStructure:
    r"""Cache key of the segmented ``min_time`` NLP (one clamped B-spline per segment).

    Segment ``i`` (waypoint ``i`` to ``i + 1``) is a clamped B-spline of degree ``d`` with
    ``n_seg_ctrl = 14 + n_free`` control points in its own normalised time
    :math:`u = (t - t_i)/T_i \in [0, 1]`. Its first and last 7 control points are fixed
    linear maps of the physical jets :math:`x_L^{(k)}, k = 0..6` at its two waypoints,
    scaled by :math:`T_i^k` (:math:`d^k x/du^k = T_i^k x^{(k)}`); consecutive segments share
    the jet of their common waypoint, so the path is C^6 by construction and the waypoints'
    passage times (the durations :math:`T_i`) are decision variables.

    Decision variables (all O(1)): the interior waypoints' jets :math:`z_{i,k} =
    x^{(k)} T_{ref}^k` (k = 1..6), the ``n_free`` middle control points of every segment
    (m), and the duration ratios :math:`r_i = T_i / T_{0,i}`.
    """

    degree: int
    n_free: int
    n_segments: int
    samples_per_span: int
    n_obstacles: int
    has_rate: bool
    has_speed: bool
    smoothness_order: int

    @property
    def n_seg_ctrl(self) -> int:
        return 2 * N_XD + self.n_free

    @property
    def knots(self) -> np.ndarray:
        return clamped_uniform_knots(self.n_seg_ctrl, self.degree)

    @property
    def n_colloc_seg(self) -> int:
        return self.samples_per_span * (self.n_seg_ctrl - self.degree) + 1

    @property
    def tau_colloc(self) -> np.ndarray:
        """Collocation samples in the segment's normalised time ``u``."""
        return np.linspace(0.0, 1.0, self.n_colloc_seg)

    @property
    def n_x(self) -> int:
        S = self.n_segments
        return 18 * (S - 1) + 3 * S * self.n_free + S

    def con_names(self) -> list[str]:
        return Structure.con_names(self)     # same per-sample rows

    def end_maps(self):
        """``(L0inv, L1inv)``: control points 0..6 (resp. the last 7) from the u-jets."""
        d, m = self.degree, self.n_seg_ctrl
        B0 = np.vstack([basis_matrix(self.knots, d, [0.0], k) for k in range(N_XD)])
        B1 = np.vstack([basis_matrix(self.knots, d, [1.0], k) for k in range(N_XD)])
        return np.linalg.inv(B0[:, :N_XD]), np.linalg.inv(B1[:, m - N_XD:])


def _build_segmented(st: SegStructure, print_level: int, max_iter: int, tol: float,
                     with_callback: bool) -> _Solver:
    t0 = time.perf_counter()
    d, m, S, nf = st.degree, st.n_seg_ctrl, st.n_segments, st.n_free
    Ns = st.n_colloc_seg
    N = S * Ns
    n = S * m
    knots = st.knots
    tau = st.tau_colloc
    Bseg = np.stack([basis_matrix(knots, d, tau, k) for k in range(N_XD)])    # (7, Ns, m)
    Bstack = np.zeros((N_XD, N, n))
    for i in range(S):
        Bstack[:, i * Ns:(i + 1) * Ns, i * m:(i + 1) * m] = Bseg
    G = derivative_gram(knots, d, st.smoothness_order)
    L0inv, L1inv = st.end_maps()
    nO = st.n_obstacles

    p_layout = _layout([("veh", N_PARAMS), ("T0", S), ("Tref", 1), ("w", 3), ("wq", S),
                        ("psi", 3 * N), ("obs", 3 * max(nO, 1)), ("scales", 2 + max(nO, 1)),
                        ("wp", 3 * (S + 1)), ("jet_start", 18), ("jet_goal", 18)])
    n_p = sum(sl.stop - sl.start for sl in p_layout.values())
    x = ca.MX.sym("x", st.n_x)
    p = ca.MX.sym("p", n_p)
    nz = 18 * (S - 1)
    Z = ca.reshape(x[:nz], 18, max(S - 1, 1)) if S > 1 else None       # (k-1)*3 + a rows
    F = x[nz:nz + 3 * S * nf]
    r = x[nz + 3 * S * nf:]
    veh = p[p_layout["veh"]]
    T0 = p[p_layout["T0"]]
    Tref = p[p_layout["Tref"]]
    w = p[p_layout["w"]]
    wq = p[p_layout["wq"]]
    wp = ca.reshape(p[p_layout["wp"]], 3, S + 1)
    jets = [ca.reshape(p[p_layout["jet_start"]], 3, 6)]
    jets += [ca.reshape(Z[:, i], 3, 6) for i in range(S - 1)]
    jets.append(ca.reshape(p[p_layout["jet_goal"]], 3, 6))               # 3 x 6, scaled
    Ti = T0 * r
    rho = Ti / Tref
    Pseg = []
    for i in range(S):
        def ujet(wi, Zi, rh):
            cols = [wi] + [Zi[:, k - 1] * rh ** k for k in range(1, N_XD)]
            return ca.horzcat(*cols).T                                   # 7 x 3, d^k/du^k
        head = ca.mtimes(ca.DM(L0inv), ujet(wp[:, i], jets[i], rho[i]))
        tail = ca.mtimes(ca.DM(L1inv), ujet(wp[:, i + 1], jets[i + 1], rho[i]))
        parts = [head]
        if nf:
            parts.append(ca.reshape(F[3 * nf * i:3 * nf * (i + 1)], nf, 3))
        parts.append(tail)
        Pseg.append(ca.vertcat(*parts))
    Pall = ca.vertcat(*Pseg)                                             # n x 3
    ctrl_fun = ca.Function("seg_ctrl", [x, p], [Pall], ["x", "p"], ["P"])

    g_parts, sizes = [], []

    def add(name, expr):
        g_parts.append(expr)
        sizes.append((name, expr.numel()))

    Bs = np.transpose(Bstack, (1, 0, 2)).reshape(N * N_XD, n)
    Yin = ca.mtimes(_sparse(Bs), Pall).T                                 # 3 x 7N
    psi = ca.reshape(p[p_layout["psi"]], 1, 3 * N)
    obs = ca.reshape(p[p_layout["obs"]], 3, max(nO, 1))
    scales = p[p_layout["scales"]]
    Sel = np.kron(np.eye(S), np.ones((1, Ns)))                           # S x N
    c = 1.0 / Ti
    crow = ca.mtimes(c.T, _sparse(Sel))
    point, point_jac = _point_function(nO, st.has_rate, st.has_speed)
    args = (Yin, psi, crow, ca.repmat(veh, 1, N), ca.repmat(obs, 1, N),
            ca.repmat(scales, 1, N))
    gc = point.map(N, "serial")(*args)
    add("colloc", ca.vec(gc))
    g = ca.vertcat(*g_parts)
    g_blocks = _layout(sizes)

    # chain rule: g(Y(P(x)), c(r)); dg/dP through the per-sample Jacobians as in _build
    n_con = len(st.con_names())
    gcj, Jm = point_jac.map(N, "serial")(*args)
    cols = []
    for a in range(3):
        acc = None
        for k in range(N_XD):
            mk = ca.vec(Jm[:, list(range(a + 3 * k, 22 * N, 22))])
            E = _sparse(np.repeat(Bstack[k], n_con, axis=0))
            term = ca.mtimes(ca.diag(mk), E)
            acc = term if acc is None else acc + term
        cols.append(acc)
    jac_P = ca.horzcat(*cols)                                            # (N n_con) x 3n
    dPdx = ca.jacobian(ca.vec(Pall), x)                                  # small, sparse
    mc = ca.vec(Jm[:, list(range(21, 22 * N, 22))])
    Ec = _sparse(np.repeat(Sel.T, n_con, axis=0))                        # (N n_con) x S
    dcdr = -c / r                                                        # d(1/(T0 r))/dr
    jac_r = ca.mtimes(ca.mtimes(ca.diag(mc), Ec), ca.diag(dcdr))
    jac_colloc = ca.mtimes(jac_P, dPdx)
    jac_colloc = ca.horzcat(jac_colloc[:, :st.n_x - S], jac_colloc[:, st.n_x - S:] + jac_r)
    jac_g = ca.Function("nlp_jac_g", [x, p], [ca.vec(gcj), jac_colloc],
                        ["x", "p"], ["g", "jac_g_x"])

    Gs = _sparse(G)
    quads = ca.vertcat(*[ca.sum1(ca.sum2(Pi * ca.mtimes(Gs, Pi))) for Pi in Pseg])
    J = w[0] * ca.dot(T0, r) + w[2] * ca.dot(wq, quads)

    opts = {"ipopt": dict(_IPOPT_BASE, print_level=print_level, max_iter=max_iter, tol=tol,
                          acceptable_tol=max(tol * 100, 1e-6), acceptable_iter=10),
            "print_time": False, "error_on_fail": False, "expand": False, "jac_g": jac_g}
    cb = _ProgressCallback(st.n_x, g.numel()) if with_callback else None
    if cb is not None:
        opts["iteration_callback"] = cb
        opts["iteration_callback_ignore_errors"] = True
    solver = ca.nlpsol("slung_plan_seg", "ipopt", {"x": x, "p": p, "f": J, "g": g}, opts)
    sv = _Solver(st, solver, st.n_x, n_p, g.numel(), g_blocks, p_layout,
                 time.perf_counter() - t0, G, None, None, Bseg)
    sv.callback = cb
    sv.ctrl_fun = ctrl_fun
    return sv


def get_seg_solver(st: SegStructure, print_level: int, max_iter: int, tol: float,
                   with_callback: bool = False) -> tuple[_Solver, bool]:
    """Segmented solver for ``st``, built once per process (``(solver, was_cached)``)."""
    key = (st, print_level, max_iter, tol, with_callback)
    if key in _SOLVERS:
        return _SOLVERS[key], True
    sv = _build_segmented(st, print_level, max_iter, tol, with_callback)
    _SOLVERS[key] = sv
    return sv, False


def solve_raw(sv: _Solver, p, x0, lbx, ubx, lbg, ubg, progress=None) -> dict:
    """Run Ipopt once on packed numbers; returns x, status, stats (never raises)."""
    cb = sv.callback
    if cb is not None:
        cb.target = progress
        cb.lbg, cb.ubg = lbg, ubg
        cb.iteration = 0
    t0 = time.perf_counter()
    res = sv.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    wall = time.perf_counter() - t0
    st = sv.solver.stats()
    if cb is not None:
        cb.target = None
    return {"x": np.array(res["x"]).ravel(), "g": np.array(res["g"]).ravel(),
            "f": float(res["f"]), "status": str(st.get("return_status", "unknown")),
            "success": bool(st.get("success", False)), "iterations": int(st.get("iter_count", 0)),
            "solve_time_s": wall}
