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
    if st.hessian == "objective":
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.numel())
        H = ca.hessian(J, x)[0]
        opts["hess_lag"] = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g],
                                       [ca.triu(lam_f * H)],
                                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        opts["ipopt"]["hessian_approximation"] = "exact"
    if callback is not None:
        opts["iteration_callback"] = callback
        opts["iteration_callback_ignore_errors"] = True
    solver = ca.nlpsol("slung_plan", "ipopt", {"x": x, "p": p, "f": J, "g": g}, opts)
    return _Solver(st, solver, 3 * n + 1, n_p, g.numel(), g_blocks, p_layout,
                   time.perf_counter() - t0, G, B0, B1, Bstack)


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
