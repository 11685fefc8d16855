"""Shared check of the flat NLPs' exact Hessian callback against casadi's AD Hessian."""

from __future__ import annotations

import casadi as ca
import numpy as np

#: The reference vehicle as the NLP's parameter vector (m_Q, m_L, l, g, J11..J33).
VEHICLE_P = [0.5, 0.087, 1.0, 9.81, 0.00232, 0, 0, 0.00232, 0, 0.004]


def random_parameters(sv, rng):
    """``(p, lam_f, lam_g)``: the reference vehicle, T0 = 3 s, the objective weights, and
    random other parameters and multipliers drawn from ``rng``."""
    p = rng.normal(size=sv.n_p) * 0.1
    p[sv.p_layout["veh"]] = VEHICLE_P
    p[sv.p_layout["T0"]] = 3.0
    p[sv.p_layout["w"]] = [1.0, 0.3, 0.01]
    return p, 0.7, rng.normal(size=sv.n_g)


def full_hessian(H):
    """The symmetric matrix of a callback's upper-triangular Hessian output."""
    H = np.array(ca.DM(H).full())
    return H + np.triu(H, 1).T


def callback_and_ad_hessians(sv, x, rng):
    """``(got, ref)``: the full Lagrangian Hessian from the solver's ``hess_cb`` (made
    symmetric; its exact mode) and casadi's AD Hessian of ``lam_f f + lam_g . g`` at ``x``,
    with random parameters and multipliers drawn from ``rng`` (:func:`random_parameters`)."""
    p, lam_f, lam_g = random_parameters(sv, rng)
    X, Pp, L = ca.MX.sym("x", sv.n_x), ca.MX.sym("p", sv.n_p), ca.MX.sym("l", sv.n_g)
    out = sv.solver.oracle()(x=X, p=Pp)
    H = ca.Function("H", [X, Pp, L], [ca.hessian(lam_f * out["f"] + ca.dot(L, out["g"]), X)[0]])
    ref = np.array(ca.DM(H(x, p, lam_g)).full())
    sv.hess_cb.restart(convex=False)                    # the exact Hessian (no convex start)
    return full_hessian(sv.hess_cb(x, p, lam_f, lam_g)), ref
