"""Tests of the full-state collocation baseline (planner/collocation.py, paper eqs. 5-10).

The collocated trajectory is checked against *independent* computations on its output rows:
the constraint list of the flat planner (planner.constraints.check_samples), and the residuals
of eqs. 6, 8 and 10 formed with central finite differences of the sampled v_L, omega, Omega
(not with the collocation equations themselves).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dynamics.errors import InvalidInputError, SolverError
from planner.collocation import CollocationOptions, plan_collocation
from planner.constraints import check_samples, resolve_limits
from planner.options import PlanOptions
from slung.io.mission_toml import mission_from_dict
from slung.io.trajectory_files import write_plan

VEHICLE = {"quad_mass": 0.5, "load_mass": 0.087, "cable_length": 1.0,
           "inertia": [2.32e-3, 2.32e-3, 4e-3]}
LIMITS = {"thrust_min": 0.5, "thrust_max": 12.0}


def _mission(points, mode="min_time", duration=None, **extra):
    obj = {"mode": mode}
    if duration is not None:
        obj["duration"] = duration
    d = {"vehicle": VEHICLE, "limits": LIMITS, "objective": obj,
         "waypoints": [{"position": p} for p in points]}
    d.update(extra)
    return mission_from_dict(d)


REST_TO_REST = [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]
ONE_WAYPOINT = [[0.0, 0.0, 0.0], [1.5, 1.0, 0.5], [3.0, 0.0, 0.0]]


@pytest.fixture(scope="module")
def r2r():
    return plan_collocation(_mission(REST_TO_REST))


@pytest.fixture(scope="module")
def wp_fixed():
    m = _mission(ONE_WAYPOINT, mode="fixed_time", duration=5.0)
    return {n: plan_collocation(m, CollocationOptions(intervals_per_segment=n))
            for n in (12, 24)}


def _residuals(res, dt=1e-3):
    """Max norms of the residuals of eqs. 6, 8, 10 (central differences of the output rows).

    The central difference of a cubic polynomial has error dt^2/6 |y'''| (~1e-6 here),
    negligible against the collocation error measured.
    """
    s = res.samples(dt)
    v = res.mission.vehicle
    mQ, mL, l, g, J = v.quad_mass, v.load_mass, v.cable_length, v.gravity, v.inertia
    h = s["t"][1] - s["t"][0]

    def D(a):
        return (a[2:] - a[:-2]) / (2 * h)

    q, w, R, f, Om, M = s["q"], s["omega"], s["R"], s["f"], s["Omega"], s["M"]
    F = f[:, None] * R[:, :, 2]
    dq = np.cross(w, q)
    along = np.einsum("ij,ij->i", q, F) - mQ * l * np.einsum("ij,ij->i", dq, dq)
    r6 = (mQ + mL) * (D(s["vL"]) + [0.0, 0.0, g]) - (along[:, None] * q)[1:-1]      # (6)
    r8 = mQ * l * D(w) + np.cross(q, F)[1:-1]                                          # (8)
    r10 = D(Om) @ J.T + np.cross(Om, Om @ J.T)[1:-1] - M[1:-1]                        # (10)
    r7 = D(q) - dq[1:-1]                                                                # (7)
    return {k: float(np.max(np.linalg.norm(r, axis=1)))
            for k, r in (("6", r6), ("7", r7), ("8", r8), ("10", r10))}


def _assert_constraints(res):
    """Every constraint of the flat planner's list holds on every output row (0.01 s grid)."""
    lim = resolve_limits(res.mission, PlanOptions())
    s = res.samples()
    margins = check_samples(s, lim)
    # the same relative tolerance the planners use for their dense check
    tol = CollocationOptions().check_tol
    for name, (m, t) in margins.items():
        assert m >= -tol, f"{name} violated by {-m:.3g} at t = {t:.3f} s"
    # rest and hanging at start and goal
    for i, wp in ((0, res.mission.waypoints[0]), (-1, res.mission.waypoints[-1])):
        np.testing.assert_allclose(s["xL"][i], wp.position, atol=1e-6)
        np.testing.assert_allclose(s["vL"][i], 0.0, atol=1e-6)
        np.testing.assert_allclose(s["q"][i], [0.0, 0.0, -1.0], atol=1e-6)
        np.testing.assert_allclose(s["omega"][i], 0.0, atol=1e-6)
        np.testing.assert_allclose(s["Omega"][i], 0.0, atol=1e-6)
        np.testing.assert_allclose(s["R"][i], np.eye(3), atol=1e-6)
        np.testing.assert_allclose(s["f"][i], res.mission.vehicle.hover_thrust, rtol=1e-6)
    # x_Q = x_L - l q, unit q, rotation R on every row
    l = res.mission.vehicle.cable_length
    np.testing.assert_allclose(s["xQ"], s["xL"] - l * s["q"], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(s["q"], axis=1), 1.0, atol=1e-12)
    RtR = np.einsum("nki,nkj->nij", s["R"], s["R"])
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-12)
    # the grid is uniform and ends at the duration (CSV contract)
    dt = np.diff(s["t"])
    assert np.allclose(dt, dt[0], rtol=1e-9) and dt[0] <= 0.01 + 1e-12
    assert s["t"][-1] == pytest.approx(res.duration, abs=1e-12)


def test_rest_to_rest_min_time(r2r):
    assert r2r.success and r2r.status == "Solve_Succeeded"
    assert r2r.stats["method"] == "collocation"
    assert r2r.stats["max_violation"] <= CollocationOptions().check_tol
    _assert_constraints(r2r)
    # Gauss-Legendre collocation conserves the quadratic invariants |q|^2, |quat|^2 and
    # omega . q exactly at the nodes: only the NLP tolerance (1e-6) remains
    assert r2r.stats["max_unit_q_error"] < 1e-6
    assert r2r.stats["max_unit_quat_error"] < 1e-6
    assert r2r.stats["max_omega_dot_q"] < 1e-6
    # a min-time plan is at its limits: some constraint is (nearly) active
    assert min(r2r.stats["dense_check_margins"].values()) < 0.01


#: The collocation fixes the moment M = 0 at its rest nodes (its inputs are states, continuous
#: in time, and its objective penalises their rates) while the flat planner lets x_L^(6), hence
#: M, step at a rest end (planner.boundary, issue 11 "Rest"). On the default 12-interval mesh
#: the collocation ramps M up over the first interval: measured 2.035 s against the flat
#: 1.802 s (+13 %; 2.037 s when the flat ends also pinned x_L^(6)); at 24 intervals it is
#: 1.801 s (but ~700 Ipopt iterations, 27 s CPU), with M free at its rest nodes 1.710 s at
#: 12 intervals (681 iterations, and an 8-interval 1 m move no longer converges). With the
#: one-segment spline defaults (PlanOptions.resolved: 8 control points, smoothness 1e-3) the
#: flat plan is 1.738 s: +17 %.
COARSE_MESH_GAP = 1.2


def test_min_time_matches_or_beats_flat(r2r):
    """The full-state NLP contains every flat-spline trajectory whose moment vanishes at the
    rest ends (up to the mesh resolution), so started from the flat plan its min-time duration
    is no longer than from its built-in guess; the flat optimum steps the moment at the ends,
    which the collocation cannot, so on the coarse default mesh it is longer, by at most
    :data:`COARSE_MESH_GAP` (and not shorter: a flat planner that pinned x_L^(6) at the ends
    again would fail here, measured 2.037 > 2.035 s)."""
    from planner.api import plan

    m = _mission(REST_TO_REST)
    flat = plan(m)
    polished = plan_collocation(m, initial_guess=flat)
    assert polished.success
    assert polished.duration <= r2r.duration * (1 + 1e-3)
    assert flat.duration <= r2r.duration <= COARSE_MESH_GAP * flat.duration
    _assert_constraints(polished)
    # and it is a real manoeuvre: >= the bang-bang bound 2 sqrt(d/a_max) with the planned
    # thrust's largest horizontal acceleration (f_max/(m_Q+m_L)) (loose physical bound)
    v = r2r.mission.vehicle
    a_max = r2r.mission.limits.thrust_upper / v.total_mass
    assert r2r.duration >= 2.0 * math.sqrt(3.0 / a_max)


def test_waypoint_fixed_time_constraints_and_passage(wp_fixed):
    res = wp_fixed[12]
    assert res.success
    assert res.duration == pytest.approx(5.0, abs=1e-9)
    _assert_constraints(res)
    t1 = res.waypoint_times[1]
    assert 0.0 < t1 < 5.0
    np.testing.assert_allclose(res.sample([t1])["xL"][0], ONE_WAYPOINT[1], atol=1e-6)


def test_dynamics_residuals_and_order(wp_fixed):
    """Residuals of eqs. 6-10 on the output rows shrink with the collocation order.

    Between its collocation points a degree-3 Gauss-Legendre polynomial satisfies the ODE
    with a defect O(h^3) (stage order d = 3).  At 12 intervals per segment (h ~ 0.2 s) the
    residuals must be below 1 % of their physical scale ((m_Q+m_L) g for eq. 6, the hover
    thrust for eq. 8, 1e-3 N m for eq. 10 whose moments are ~2e-3 N m here); halving h must
    shrink them by >= 4x (8x expected; measured 8.1x for eq. 6).
    """
    coarse, fine = _residuals(wp_fixed[12]), _residuals(wp_fixed[24])
    v = wp_fixed[12].mission.vehicle
    scale = {"6": v.hover_thrust, "7": 1.0, "8": v.hover_thrust, "10": 1e-3}
    for k in ("6", "7", "8", "10"):
        assert coarse[k] < 1e-2 * scale[k], (k, coarse[k])
    for k in ("6", "7", "8"):
        assert fine[k] < coarse[k] / 4.0, (k, coarse[k], fine[k])


def test_sidecar_and_csv(tmp_path, wp_fixed):
    from slung.io.trajectory_files import read_trajectory_files

    res = wp_fixed[12]
    sc = res.sidecar()
    assert sc["method"] == "collocation" and sc["solver"]["method"] == "collocation"
    assert sc["solver"]["iterations"] == res.stats["iterations"] > 0
    assert sc["duration"] == res.duration
    json.dumps(sc)
    path = tmp_path / "coll.csv"
    write_plan(res, path)
    tf = read_trajectory_files(path)
    assert tf.duration == pytest.approx(res.duration)


def test_options_validation():
    with pytest.raises(InvalidInputError, match="intervals_per_segment"):
        CollocationOptions(intervals_per_segment=1)
    with pytest.raises(InvalidInputError, match="linear_solver"):
        CollocationOptions(linear_solver="ma27")
    with pytest.raises(InvalidInputError, match="unknown option"):
        CollocationOptions().replace(nodes=3)
    with pytest.raises(InvalidInputError, match="options must be"):
        plan_collocation(_mission(REST_TO_REST), options={"degree": 3})
    with pytest.raises(InvalidInputError, match="initial_guess"):
        plan_collocation(_mission(REST_TO_REST), initial_guess=3.0)


def test_iteration_limit_raises_solver_error():
    m = _mission(REST_TO_REST)
    with pytest.raises(SolverError) as exc:
        plan_collocation(m, CollocationOptions(max_iter=2))
    assert exc.value.status == "Maximum_Iterations_Exceeded"
    assert exc.value.worst_violation is not None and exc.value.stats["iterations"] == 2


def test_progress_callback():
    calls = []
    m = _mission([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    res = plan_collocation(m, CollocationOptions(intervals_per_segment=8),
                           progress=lambda it, f, inf: calls.append((it, f, inf)))
    assert res.success and len(calls) == res.stats["iterations"] + 1
    assert all(np.isfinite(c[1]) and c[2] >= 0 for c in calls)


def test_time_limits_deduct_cpu_from_cpu_and_wall_from_wall():
    # on a loaded machine wall time runs ahead of CPU time: a CPU limit must lose only the
    # CPU time of earlier levels (the benchmarks cap collocation by CPU time)
    from planner.collocation.solve import _ipopt_options

    o = CollocationOptions(max_cpu_time=60.0, max_wall_time=100.0)
    ip = _ipopt_options(o, 40.0, 10.0)
    assert ip["max_cpu_time"] == pytest.approx(50.0) and ip["max_wall_time"] == pytest.approx(60.0)
    ip = _ipopt_options(o, 40.0)                      # no CPU figure: the wall time for both
    assert ip["max_cpu_time"] == pytest.approx(20.0)
    ip = _ipopt_options(CollocationOptions(max_cpu_time=5.0), 1.0, 9.0)
    assert ip["max_cpu_time"] == pytest.approx(1e-3) and "max_wall_time" not in ip


def test_collocation_prechecks_are_the_flat_planners():
    """Both planners refuse a mission whose hover thrust is above the usable thrust, before
    any NLP, with the same typed error and message (one pre-check: planner.prechecks)."""
    from dynamics.errors import InfeasibleError
    from planner.api import plan
    from slung.io.examples import example_text
    from slung.io.mission_toml import mission_from_toml_string

    text = example_text("rest_to_rest").replace("thrust_max = 12.0", "thrust_max = 3.0")
    m = mission_from_toml_string(text)
    msgs = []
    for planner_fn in (plan, plan_collocation):
        with pytest.raises(InfeasibleError, match="hover thrust") as info:
            planner_fn(m)
        msgs.append(str(info.value))
    assert msgs[0] == msgs[1]
