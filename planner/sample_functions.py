r"""The per-sample Functions of the flat NLPs: limit rows, their Jacobian, their Hessian.

At every collocation sample the planner evaluates the limits table's rows
(:func:`planner.limits.nlp_rows`) on the flatness map (paper Section III, eqs. 15-26), as a
function of the sample's jet ``z = (vec Y, c[, psi_tau])``: :func:`point_sx` builds the rows
and their Jacobian, :func:`point_hessian_sx` the Hessian of ``lam . g``, as SX Functions (the
symbolic source). :func:`point_function` and :func:`point_hessian` are the same Functions
compiled to C (:func:`dynamics.native.native`, bit-identical numbers, 5-15x faster), which the
NLPs call; build symbolic expressions from the ``_sx`` versions.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from dynamics.flatness import N_PARAMS, N_XL_DERIVS, flatness_function
from dynamics.native import native

from .limits import n_parameters, nlp_rows

__all__ = ["NLPSOL_OPTIONS", "PointHessian", "evaluation", "hessian_support", "jet_vars",
           "point_function", "point_hessian", "point_hessian_sx", "point_sx"]

N_XD = N_XL_DERIVS

#: ``nlpsol`` options of every NLP that calls the compiled Functions: CasADi's ``nlp_grad``
#: (for the parametric sensitivities ``lam_p``) would differentiate them, and they carry no
#: derivatives (the NLPs give ``jac_g`` and ``hess_lag`` themselves).
NLPSOL_OPTIONS = {"calc_lam_p": False, "no_nlp_grad": True}


def jet_vars(Ytau, c, Ptau, yaw: bool):
    """The variables a sample's derivatives are taken with: ``z = (vec Y, c[, psi_tau])``
    (22 entries, 25 with the yaw jet)."""
    return ca.vertcat(ca.vec(Ytau), c, *([ca.vec(Ptau)] if yaw else []))


@lru_cache(maxsize=32)
def point_sx(rows: tuple, yaw: bool = False) -> tuple[ca.Function, ca.Function]:
    """Per-sample constraint vector and its Jacobian, as SX Functions.

    Inputs are the jet in normalised time ``Y`` (3x7, column k = d^k x_L / dtau^k), the yaw
    jet in normalised time (1x3), the time scale ``c = 1/T`` (so x_L^(k) = c^k Y_k and
    psi^(k) = c^k psi_tau_k), the
    vehicle vector and the limit parameters ``lp`` (bounds' scales, obstacle centres, the
    inverse mixer: :func:`planner.limits.row_parameters`); every row is O(1) at its limit.
    Returns ``(point, point_jac)``: ``point_jac`` gives ``[g, dg/dz]`` with
    ``z = (vec Y, c)``, or ``(vec Y, c, psi_tau)`` with ``yaw`` (a joint yaw).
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
    z = jet_vars(Ytau, c, Ptau, yaw)
    # reverse mode, one row gradient per constraint (9 rows, 22 inputs, 25 with the yaw):
    # measured 17584 -> 10359 instructions and 69 -> 43 ms per 1000 samples with the rotor
    # rows (CPU)
    jac = ca.vertcat(*[ca.gradient(gv[i], z).T for i in range(gv.numel())])
    point_jac = ca.Function("plan_point_jac", ins, [gv, jac], names, ["g", "jac"], {"cse": True})
    return point, point_jac


@lru_cache(maxsize=32)
def hessian_support(rows: tuple, yaw: bool = False) -> tuple:
    """Indices of ``z`` that the rows' Hessian involves (structurally): the rows and columns
    of :func:`point_hessian_sx`'s output.

    The limits read the load's derivatives 2-5 (6 with rotor rows, 0 with obstacles) and
    ``c``, so of the 22 entries of ``z`` the plain rows' Hessian has 13 (169 of 484 entries
    non-zero): the per-sample products of :class:`planner.sample_hessian.SampleHessian` are
    taken on that block alone.
    """
    point, _ = point_sx(rows)
    ins = [ca.SX.sym(point.name_in(i), point.sparsity_in(i)) for i in range(point.n_in())]
    lam = ca.SX.sym("lam", point.size1_out(0))
    z = jet_vars(ins[0], ins[2], ins[1], yaw)
    sp = ca.hessian(ca.dot(lam, point(*ins)), z)[0].sparsity()
    rows_nz = sorted(set(sp.get_triplet()[0]) | set(sp.get_triplet()[1]))
    return tuple(int(i) for i in rows_nz)


@lru_cache(maxsize=32)
def point_hessian_sx(rows: tuple, yaw: bool = False) -> ca.Function:
    """Hessian of ``lam . g`` (one sample) with respect to ``z = (vec Y, c)`` (22 entries) or
    ``z = (vec Y, c, psi_tau)`` (25, with ``yaw``), on the entries of
    :func:`hessian_support` only: a dense ``(na, na)`` block, ``na = len(support)``.

    Same inputs as :func:`point_sx` plus the sample's multipliers ``lam``.
    """
    point, _ = point_sx(rows)
    ins = [ca.SX.sym(point.name_in(i), point.sparsity_in(i)) for i in range(point.n_in())]
    lam = ca.SX.sym("lam", point.size1_out(0))
    gv = point(*ins)
    z = jet_vars(ins[0], ins[2], ins[1], yaw)
    act = list(hessian_support(rows, yaw))
    H = ca.densify(ca.hessian(ca.dot(lam, gv), z)[0][act, act])   # buffers read (na, na)
    return ca.Function("plan_point_hess", ins + [lam], [H],
                       [point.name_in(i) for i in range(point.n_in())] + ["lam"], ["H"],
                       {"cse": True})


@dataclass(frozen=True)
class PointHessian:
    """The per-sample Hessian Function (``function``: output ``(na, na)``) and the entries of
    ``z`` it covers (``support``, :func:`hessian_support`)."""

    function: ca.Function
    support: tuple


_EVALUATION: dict = {}     # (rows, yaw) -> "compiled" | "vm", the last _compiled result


@lru_cache(maxsize=32)
def _compiled(rows: tuple, yaw: bool, with_hessian: bool) -> tuple[ca.Function, ...]:
    fns = [*point_sx(rows, yaw)] + ([point_hessian_sx(rows, yaw)] if with_hessian else [])
    out = tuple(native(fns))
    _EVALUATION[(rows, yaw)] = "compiled" if out[0].class_name() == "External" else "vm"
    return out


def evaluation(rows: tuple, yaw: bool = False) -> str:
    """How the NLP of ``(rows, yaw)`` evaluates its per-sample Functions: ``"compiled"``
    (:mod:`dynamics.native`), ``"vm"`` (CasADi's interpreter) or ``"none"`` (not built)."""
    return _EVALUATION.get((rows, yaw), "none")


def point_function(rows: tuple, yaw: bool = False,
                   with_hessian: bool = False) -> tuple[ca.Function, ca.Function]:
    """:func:`point_sx` compiled (:func:`dynamics.native.native`): ``(point, point_jac)``.

    ``with_hessian``: compile :func:`point_hessian`'s Function too, in parallel (a caller
    that will need it saves one compile's wait).
    """
    return _compiled(rows, yaw, with_hessian)[:2]


def point_hessian(rows: tuple, yaw: bool = False) -> PointHessian:
    """:func:`point_hessian_sx` compiled (:func:`dynamics.native.native`), with its
    :func:`hessian_support`."""
    return PointHessian(_compiled(rows, yaw, True)[2], hessian_support(rows, yaw))
