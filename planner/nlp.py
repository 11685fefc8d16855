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

from .interrupt import StopRequest
from .limits import n_parameters, nlp_rows, row_names
from .spline import basis_matrix, clamped_uniform_knots, derivative_gram

__all__ = ["Structure", "get_solver", "solve_nlp"]

N_XD = 7     # derivatives 0..6 of x_L
_MAP_MODE = "thread"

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
    #: "lbfgs", "exact" (exact Lagrangian Hessian assembled per sample, _SampleHessian;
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
    jac = ca.jacobian(gv, ca.vertcat(ca.vec(Ytau), c))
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
            hess_cb = _SampleHessian(st, Bstack, p_layout, n_p, g.numel(), g_blocks["colloc"],
                                     n_con, hess_rest)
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


class _SampleHessian(ca.Callback):
    r"""Exact Hessian of the Lagrangian, assembled sample by sample (Ipopt ``hess_lag``).

    The Lagrangian is :math:`\sigma J(x) + \sum_j \lambda_j^T g_j(z_j) + \lambda_b^T g_b(x)`
    with :math:`z_j = A_j x = (\mathrm{vec}\,Y_j, s/T_0)` linear in the variables (the
    spline jets at collocation sample ``j`` depend on ``d + 1`` control points only), so
    the Hessian is :math:`\sigma \nabla^2 J + \nabla^2 (\lambda_b^T g_b)
    + \sum_j A_j^T H_j A_j` with :math:`H_j = \nabla^2_z (\lambda_j^T g_j)` (22 x 22, one
    mapped SX Function over the flatness map, paper Section III). The sum is formed in
    numpy on the 25 x 25 local blocks and scattered into a fixed sparsity: one pass per
    iteration instead of a coloured sweep of the whole graph. Measured on 4-16 waypoint
    missions: 40-150 Ipopt iterations where L-BFGS needs 250-500+ or fails.
    Clipping each :math:`H_j` to its PSD part was tried and is slower (linear
    convergence: the dropped negative curvature is large).
    """

    def __init__(self, st, Bstack, p_layout, n_p, n_g, colloc, n_con, hess_rest):
        ca.Callback.__init__(self)
        n, N, d = st.n_ctrl, st.n_colloc, st.degree
        self.n, self.N, self.n_con = n, N, n_con
        self.n_x = 3 * n + 1
        self.n_p, self.n_g = n_p, n_g
        self.p_layout, self.colloc = p_layout, colloc
        self.Bs_sparse = scipy.sparse.csr_matrix(
            np.transpose(Bstack, (1, 0, 2)).reshape(N * N_XD, n))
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
        self.hmap = _point_hessian(st.rows).map(N, _MAP_MODE, 2)
        self.n_lp = st.n_lp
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

    def has_eval_buffer(self):
        return True

    def _buffers(self):
        """Zero-copy evaluation buffers of the mapped sample Hessian and the rest."""
        N = self.N
        self._in = [np.zeros(3 * N_XD * N), np.zeros(3 * N), np.zeros(N),
                    np.zeros(N_PARAMS * N), np.zeros(self.n_lp * N),
                    np.zeros(self.n_con * N)]
        self._H = np.zeros(22 * 22 * N)
        buf, self._hev = self.hmap.buffer()
        for i, v in enumerate(self._in):
            buf.set_arg(i, memoryview(v))
        buf.set_res(0, memoryview(self._H))
        self._hbuf = buf
        self._rest_out = np.zeros(self.hess_rest.nnz_out(0))
        self._rest_in = [np.zeros(self.n_x), np.zeros(self.n_p), np.zeros(1),
                         np.zeros(self.n_g)]
        rbuf, self._rev = self.hess_rest.buffer()
        for i, v in enumerate(self._rest_in):
            rbuf.set_arg(i, memoryview(v))
        rbuf.set_res(0, memoryview(self._rest_out))
        self._rbuf = rbuf
        self._p_last = None

    def eval_buffer(self, arg, res):
        if not hasattr(self, "_hev"):
            self._buffers()
        x = np.frombuffer(arg[0], dtype=float)
        p = np.frombuffer(arg[1], dtype=float)
        lam_f = np.frombuffer(arg[2], dtype=float)
        lam_g = np.frombuffer(arg[3], dtype=float)
        n, N, lay = self.n, self.N, self.p_layout
        P = x[:3 * n].reshape(n, 3, order="F")
        T0 = float(p[lay["T0"]][0])
        c = x[3 * n] / T0
        # column-major layouts of the mapped inputs (3 x 7N jets: (j, k) columns)
        Y, psi, cc, veh, lpv, lam = self._in
        Y[:] = (self.Bs_sparse @ P).ravel()
        if self._p_last is None or not np.array_equal(self._p_last, p):
            psi[:] = p[lay["psi"]]
            veh[:] = np.tile(p[lay["veh"]], N)
            lpv[:] = np.tile(p[lay["lp"]], N)
            self._p_last = p.copy()
        cc[:] = c
        lam[:] = lam_g[self.colloc]
        self._hev()
        H = self._H.reshape(N, 22, 22)                           # H_j (symmetric)
        A = self.A.copy()
        A[:, 21, -1] = 1.0 / T0
        Hl = np.transpose(A, (0, 2, 1)) @ H @ A                # (N, 25, 25)
        vals = np.bincount(self.pos_s, weights=Hl[:, self.iu[0], self.iu[1]].ravel(),
                           minlength=self.nnz)
        for dst, src in zip(self._rest_in, (x, p, lam_f, lam_g), strict=True):
            dst[:] = src
        self._rev()
        vals += np.bincount(self.pos_rest, weights=self._rest_out, minlength=self.nnz)
        np.frombuffer(res[0], dtype=float)[:] = vals
        return 0


class ProgressCallback(StopRequest, ca.Callback):   # StopRequest: Ctrl-C (issue 14)
    """Ipopt iteration callback forwarding ``(iteration, objective, inf_pr)`` to ``target``.

    ``inf_pr`` is the largest violation of ``lbg <= g <= ubg`` (set ``lbg``/``ubg`` to get
    it; 0 otherwise). Shared by the flat planner and the collocation baseline.
    """

    def __init__(self, n_x: int, n_g: int, name: str = "slung_progress"):
        ca.Callback.__init__(self)
        self._sizes = {"x": (n_x, 1), "f": (1, 1), "g": (n_g, 1), "lam_x": (n_x, 1),
                       "lam_g": (n_g, 1), "lam_p": (0, 1)}
        self.target = None
        self.lbg = None
        self.ubg = None
        self.iteration = 0
        self.construct(name, {})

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
        if StopRequest.stop_now():       # Ctrl-C (issue 14): Ipopt stops, User_Requested_Stop
            return [1]
        if self.target is not None:
            names = ca.nlpsol_out()
            gval = arg[names.index("g")].full().ravel()
            inf_pr = 0.0
            if self.lbg is not None and gval.size:
                inf_pr = float(max(0.0, np.max(self.lbg - gval), np.max(gval - self.ubg)))
            fval = float(arg[names.index("f")])
            it = self.iteration
            self.iteration += 1
            self.target(it, fval, inf_pr)
        return [0]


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
