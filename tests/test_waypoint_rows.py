"""The fixed allocation's waypoint rows on their knot spans (``Structure.wp_support``).

With fixed passage times the interior waypoint rows are the basis rows ``Wpos P``, ``Wvel P``
as parameters. Written as dense parametric rows every one of them involved every control
point of its axis (104 of 313 variables at 16 waypoints, 392 of 1177 at 64), and the KKT
factorisation of the first stage grew superlinearly with the waypoints (AMD's symbolic flops
7e6 / 3.3e7 / 2.0e8 at 16 / 32 / 64; docs/mintime.md, fifth session of 2026-12-25). On the
knot span of each waypoint they have the ``d + 1`` nonzeros of a B-spline row, with the same
values.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from benchmarks.cases import scaling_mission
from planner.api import PlanOptions
from planner.constraints import resolve_limits
from planner.nlp import get_solver, pack_params
from planner.passage import waypoint_support, windows
from planner.refine import _nlp_input
from planner.solve import _allocation, _Problem
from planner.spline import basis_matrix

#: The sparse rows are the dense rows without their structural zeros: a row's products sum
#: the same nonzero terms, so g and the Jacobian agree to rounding (one ulp of the largest
#: entry per summed term; 8 terms).
ROWS_RTOL = 1e-14


@pytest.fixture(scope="module")
def fixed_problems():
    m = scaling_mission(6)
    opts = PlanOptions().resolved(m)
    prob = _Problem(m, opts, resolve_limits(m, opts), opts.samples_per_span, "exact")
    tau_wp = _allocation(prob.pos, [None] * len(prob.pos), None)
    gram = prob.gram()
    P = prob.min_snap(tau_wp, 3.0, gram)
    return prob, prob.with_waypoints_at(tau_wp), tau_wp, P, gram


def _jacobian(prob, tau_wp, P, gram):
    sv, _ = get_solver(prob.structure, 0, 50, 1e-6)
    inp = _nlp_input(prob, sv, P, 3.0, tau_wp, "min_time", False, gram)
    out = sv.solver.get_function("nlp_jac_g")(x=inp.x0, p=pack_params(sv, inp))
    return sv, np.array(out["g"]).ravel(), out["jac_g_x"]


def test_support_is_each_waypoints_knot_span(fixed_problems):
    prob, sparse, tau_wp, _, _ = fixed_problems
    d, kn = prob.structure.degree, prob.knots
    assert prob.structure.wp_support == ()
    assert sparse.structure.wp_support == waypoint_support(kn, d, tau_wp)
    for j, tau in zip(sparse.structure.wp_support, tau_wp[1:-1], strict=True):
        for k in (0, 1):
            row = basis_matrix(kn, d, [tau], k)[0]
            nz = np.nonzero(row)[0]
            assert nz.min() >= j and nz.max() <= j + d
    # carried by the grid refinements, dropped with free passage times
    assert sparse.with_samples(8).structure.wp_support == sparse.structure.wp_support
    assert sparse.with_extra_samples([0.31]).structure.wp_support == \
        sparse.structure.wp_support
    assert sparse.with_passage(windows(kn, d, tau_wp)).structure.wp_support == ()


def test_sparse_waypoint_rows_equal_the_dense_rows(fixed_problems):
    prob, sparse, tau_wp, P, gram = fixed_problems
    sv_d, g_d, J_d = _jacobian(prob, tau_wp, P, gram)
    sv_s, g_s, J_s = _jacobian(sparse, tau_wp, P, gram)
    assert sv_d.g_blocks == sv_s.g_blocks
    np.testing.assert_allclose(g_s, g_d, rtol=0, atol=ROWS_RTOL * np.abs(g_d).max())
    Jd, Js = np.array(ca.densify(J_d)), np.array(ca.densify(J_s))
    np.testing.assert_allclose(Js, Jd, rtol=0, atol=ROWS_RTOL * np.abs(Jd).max())
    d, n = prob.structure.degree, prob.structure.n_ctrl
    for name, width in (("wp_pos", d + 1), ("wp_vel", d + 2)):     # + the time scale
        rows = range(sv_s.g_blocks[name].start, sv_s.g_blocks[name].stop)
        nnz_s = [J_s[r, :].nnz() for r in rows]
        nnz_d = [J_d[r, :].nnz() for r in rows]
        assert max(nnz_s) == width, (name, nnz_s)
        assert min(nnz_d) >= n, (name, nnz_d)                  # a dense row: all of its axis


def test_input_of_another_allocation_is_refused(fixed_problems):
    _, sparse, tau_wp, P, gram = fixed_problems
    sv, _ = get_solver(sparse.structure, 0, 50, 1e-6)
    moved = tau_wp.copy()
    moved[1:-1] = 0.5 * (tau_wp[1:-1] + tau_wp[2:])           # each waypoint spans ahead
    assert waypoint_support(sparse.knots, sparse.structure.degree, moved) != \
        sparse.structure.wp_support
    with pytest.raises(ValueError, match="waypoint spans"):
        _nlp_input(sparse, sv, P, 3.0, moved, "min_time", False, gram)
