"""Rest ends (planner.boundary): the state is at rest, the moment is free.

A rest end pins x_L^(1..5) = 0 (the state: velocity, cable direction and rate, attitude, body
rate) and leaves x_L^(6) (the moment, eq. 10) free. Checked on the plans through the flatness
map, on the NLPs' rows and on the duration that the freed moment buys.
"""

from __future__ import annotations

import numpy as np
import pytest

from dynamics.flatness import FlatnessMap
from planner.api import PlanOptions, plan
from planner.boundary import END_ORDERS, N_END_ROWS, STATE_ORDER, YAW_END_ORDERS, end_values
from slung.io.examples import load_example

#: The end state is at rest to this (SI units: m/s, rad/s, unit vectors). The NLP holds the
#: pinned rows to Ipopt's tolerance; a plan that pins only x_L^(1..4) leaves a body rate
#: of 17 rad/s at the ends of rest_to_rest (measured: that deliberate bug fails this test).
REST_TOL = 1e-6

#: min_time duration (s) of the rest_to_rest example when the ends also pinned x_L^(6) = 0
#: (measured before issue 11 "Rest", commit 897bc2f, with both the global and the
#: per-segment NLP: 2.0972 and 2.0948 s); freeing the moment must not make it longer.
PINNED_6_DURATION = {0: 2.0972, 1: 2.0948}


@pytest.fixture(scope="module")
def rest_plans():
    m = load_example("rest_to_rest")
    return {fd: plan(m, PlanOptions(free_durations=fd)) for fd in (0, 1)}


def _end_states(result):
    fmap = FlatnessMap(result.mission.vehicle)
    traj = result.trajectory
    return fmap.at(traj, np.array([0.0, traj.duration]))


@pytest.mark.parametrize("fd", [0, 1])
def test_rest_ends_are_at_rest_through_the_flatness_map(rest_plans, fd):
    r = rest_plans[fd]
    assert r.success
    s = _end_states(r)
    e3 = np.array([0.0, 0.0, 1.0])
    for key in ("vL", "omega", "Omega"):          # load velocity, cable rate, body rate
        assert np.abs(s[key]).max() < REST_TOL, (key, s[key])
    np.testing.assert_allclose(s["q"], np.tile(-e3, (2, 1)), atol=REST_TOL)       # hanging
    np.testing.assert_allclose(s["R"][:, :, 2], np.tile(e3, (2, 1)), atol=REST_TOL)  # R e3
    v = r.mission.vehicle
    np.testing.assert_allclose(s["f"], v.total_mass * v.gravity, rtol=REST_TOL)     # hover
    np.testing.assert_allclose(s["xL"][0], r.mission.waypoints[0].position, atol=REST_TOL)
    np.testing.assert_allclose(s["xL"][1], r.mission.waypoints[-1].position, atol=REST_TOL)


@pytest.mark.parametrize("fd", [0, 1])
def test_the_moment_is_free_at_a_rest_end(rest_plans, fd):
    """x_L^(6), hence the moment M, is not pinned: the min-time optimum steps the moment at
    t = 0 (the body starts to turn at once) instead of ramping it up from zero."""
    r = rest_plans[fd]
    X, _ = r.trajectory.flat_derivatives(np.array([0.0, r.duration]))      # (2, 3, 7)
    assert np.abs(X[:, :, 1:STATE_ORDER + 1]).max() < REST_TOL
    d6 = np.abs(X[:, :, 6]).max(axis=1)
    assert np.all(d6 > 1e2), d6              # m/s^6; measured 2.4e4 (M = 0.49 N m) on both
    M = _end_states(r)["M"]
    assert np.all(np.linalg.norm(M, axis=1) > 1e-3), M     # N m


@pytest.mark.parametrize("fd", [0, 1])
def test_freeing_the_moment_does_not_lengthen_min_time(rest_plans, fd):
    assert rest_plans[fd].duration <= PINNED_6_DURATION[fd]


def test_the_nlps_have_no_sixth_derivative_end_rows():
    """Both NLPs carry exactly the rows of planner.boundary at each end (counted)."""
    from planner.constraints import resolve_limits
    from planner.nlp import get_solver
    from planner.segnlp import get_seg_solver
    from planner.segsolve import seg_structure
    from planner.solve import _Problem

    assert END_ORDERS == (0, 1, 2, 3, 4, 5) and N_END_ROWS == 6
    m = load_example("rest_to_rest")
    opts = PlanOptions().resolved(m)
    prob = _Problem(m, opts, resolve_limits(m, opts), opts.samples_per_span)
    sv, _ = get_solver(prob.structure, 0, opts.max_iter, opts.tol)
    seg, _ = get_seg_solver(seg_structure(prob, [20], opts.samples_per_span),
                            opts.print_level, opts.max_iter, opts.tol)
    for solver in (sv, seg):
        for side in ("start", "goal"):
            names = [k for k in solver.g_blocks if k.startswith(f"{side}_d")]
            assert names == [f"{side}_d{k}" for k in END_ORDERS]
            assert all(solver.g_blocks[k].stop - solver.g_blocks[k].start == 3 for k in names)
    # and the guess's linear system has the same rows: 2 ends x 6 derivatives
    A, b = prob.equality_rows(np.array([0.0, 1.0]), 2.0)
    assert A.shape[0] == 2 * N_END_ROWS


def test_end_values():
    v = end_values([1.0, 2.0, 3.0], [0.5, 0.0, -1.0], T=2.0)
    assert v.shape == (N_END_ROWS, 3)
    np.testing.assert_array_equal(v[0], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(v[1], [1.0, 0.0, -2.0])     # d/dtau = T d/dt
    assert not v[2:].any()
    assert not end_values([0.0, 0.0, 0.0])[1:].any()          # rest
    assert YAW_END_ORDERS == (1,)                             # psi' (Omega), not psi'' (M)
