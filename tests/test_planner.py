"""The planner core: plan() on real missions, checked independently of the planner.

Every constraint is re-checked on the CSV grid, and the dynamics (paper eqs. 1, 6, 8, 9, 10)
are re-checked by finite differences of the sampled columns themselves, so a wrong
flatness map or a wrong time scaling of the spline cannot pass.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dynamics.errors import InfeasibleError, InvalidInputError, MissionError
from dynamics.params import VehicleParams
from planner.api import PlanOptions, plan
from planner.trajectory import FlatTrajectory
from slung.io.examples import example_text, list_examples, load_example
from slung.io.mission_toml import Limits, Mission, Objective, Obstacle, Waypoint

VEH = VehicleParams.reference()
LIM = Limits(thrust_min=0.5, thrust_max=12.0, tension_min=0.0, control_reserve=0.1)
TOL = PlanOptions().check_tol          # the dense check's stated relative tolerance
WPS3 = (Waypoint(np.array([0.0, 0.0, 0.0])), Waypoint(np.array([1.0, 1.0, 0.5])),
        Waypoint(np.array([2.0, 0.0, 0.0]), yaw=0.3))


def _mission(wps, mode="min_time", duration=None, obstacles=(), limits=LIM, name="t"):
    return Mission(vehicle=VEH, limits=limits, objective=Objective(mode, duration),
                   waypoints=tuple(wps), obstacles=tuple(obstacles), name=name)


# an 8-waypoint zigzag, 1.2-1.6 m legs: the multi-waypoint min_time path (exact Hessian)
WPS8 = tuple(Waypoint(np.array(p)) for p in (
    (0.0, 0.0, 0.0), (1.2, 0.8, 0.3), (2.4, -0.4, 0.6), (3.4, 0.6, 0.2), (4.6, -0.2, 0.8),
    (5.4, 1.0, 0.4), (6.6, 0.2, 0.0))) + (Waypoint(np.array([7.6, 0.8, 0.5]), yaw=0.5),)

MISSIONS = {
    "rest_to_rest": lambda: load_example("rest_to_rest"),
    "eight_waypoints": lambda: _mission(WPS8, name="eight"),
    "waypoints": lambda: _mission(WPS3),
    "fixed_time": lambda: _mission(WPS3, "fixed_time", 6.0),
    "obstacle": lambda: load_example("obstacle"),
}


@pytest.fixture(scope="module")
def results():
    return {k: plan(f()) for k, f in MISSIONS.items()}


def _effective(m: Mission):
    """The limits the plan must meet (mission limits + the documented option defaults)."""
    o = PlanOptions()
    lim = m.limits
    wL = m.vehicle.load_mass * m.vehicle.gravity
    return {
        "f_lo": lim.thrust_lower, "f_hi": lim.thrust_upper,
        "tension": lim.tension_min if lim.tension_min > 0 else o.default_tension_fraction * wL,
        "tilt": lim.max_tilt_deg if lim.max_tilt_deg is not None else o.default_max_tilt_deg,
        "cable": (lim.max_cable_angle_deg if lim.max_cable_angle_deg is not None
                  else o.default_max_cable_angle_deg),
        "rate": lim.max_body_rate, "speed": lim.max_load_speed, "wL": wL,
    }


def _seg_dist(c, a, b):
    ab = b - a
    s = np.clip(np.einsum("ij,ij->i", c - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return np.linalg.norm(c - (a + s[:, None] * ab), axis=1)


@pytest.mark.parametrize("name", list(MISSIONS))
def test_every_csv_row_meets_every_constraint(results, name):
    r = results[name]
    m = r.mission
    e = _effective(m)
    s = r.samples()                      # the CSV grid
    t = s["t"]
    assert t[0] == 0.0 and t[-1] == r.duration and np.all(np.diff(t) <= 0.01 + 1e-12)
    f = s["f"]
    assert np.all(f <= e["f_hi"] * (1 + TOL)) and np.all(f >= e["f_lo"] - TOL * e["f_hi"])
    assert np.all(s["tension"] >= e["tension"] - TOL * e["wL"])
    tilt = np.degrees(np.arccos(np.clip(s["R"][:, 2, 2], -1, 1)))
    assert tilt.max() <= e["tilt"] + 0.1          # 1e-3 in cos is < 0.1 deg at 60 deg
    cable = np.degrees(np.arccos(np.clip(-s["q"][:, 2], -1, 1)))
    assert cable.max() <= e["cable"] + 0.1
    if e["rate"] is not None:
        assert np.linalg.norm(s["Omega"], axis=1).max() <= e["rate"] * (1 + TOL)
    for ob in m.obstacles:
        d = _seg_dist(np.asarray(ob.center), s["xQ"], s["xL"])
        assert d.min() >= ob.radius                   # the cable segment never touches it
    # waypoints: passed at the reported times; start and goal at rest
    for w, tw in zip(m.waypoints, r.waypoint_times, strict=True):
        np.testing.assert_allclose(r.sample([tw])["xL"][0], w.position, atol=1e-7)
    for k in (0, -1):
        for key in ("vL", "aL", "vQ", "Omega", "omega"):
            assert np.abs(s[key][k]).max() < 1e-6, (key, k)


@pytest.mark.parametrize("name", list(MISSIONS))
def test_dynamics_residuals_by_finite_differences(results, name):
    """Eqs. (1), (6), (8), (9), (10) on 1 ms samples, derivatives by central differences."""
    r = results[name]
    v = r.mission.vehicle
    h = 1e-3
    t = np.arange(0.05, r.duration - 0.05, h)
    s = r.sample(t)
    g = v.gravity * np.array([0.0, 0.0, 1.0])
    mid = slice(2, -2)

    def d(key):
        # 4th-order central difference: error h^4/30 |x^(5)|, < 1e-6 even where the
        # body rate reaches 25 rad/s (R^(5) ~ |Omega|^5 ~ 1e7)
        a = s[key] if not isinstance(key, np.ndarray) else key
        return (-a[4:] + 8 * a[3:-1] - 8 * a[1:-3] + a[:-4]) / (12 * h)

    q, f, R, Om = s["q"][mid], s["f"][mid], s["R"][mid], s["Omega"][mid]
    fRe3 = f[:, None] * R[:, :, 2]
    np.testing.assert_allclose(np.linalg.norm(s["q"], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(s["xQ"], s["xL"] - v.cable_length * s["q"], atol=1e-12)  # (1)
    # central differences err by h^2/6 |x'''| ~ 1e-6 (1/s^3 scale ~ 10): tolerances are
    # 1e-3 of the magnitude of each equation's terms, far above that, far below any bug
    W = v.hover_thrust
    dq = d("q")
    lhs6 = v.total_mass * (d("vL") + g)
    rhs6 = (np.einsum("ij,ij->i", q, fRe3)
            - v.quad_mass * v.cable_length * np.einsum("ij,ij->i", dq, dq))[:, None] * q
    assert np.abs(lhs6 - rhs6).max() < 1e-3 * W                              # (6)
    lhs8 = v.quad_mass * v.cable_length * d("omega")
    rhs8 = -np.cross(q, fRe3)
    assert np.abs(lhs8 - rhs8).max() < 1e-3 * W                              # (8)
    np.testing.assert_allclose(dq, np.cross(s["omega"][mid], q), atol=1e-4)  # (7)
    Rdot = d(s["R"])
    hat = np.zeros((len(Om), 3, 3))
    hat[:, 0, 1], hat[:, 0, 2], hat[:, 1, 2] = -Om[:, 2], Om[:, 1], -Om[:, 0]
    hat[:, 1, 0], hat[:, 2, 0], hat[:, 2, 1] = Om[:, 2], -Om[:, 1], Om[:, 0]
    assert np.abs(Rdot - R @ hat).max() < 1e-4 * max(1.0, np.abs(Om).max())  # (9)
    J = v.inertia
    lhs10 = d("Omega") @ J.T + np.cross(Om, Om @ J.T)
    Mscale = max(np.abs(s["M"]).max(), 1e-3)
    # x_L^(7) (hence dM/dt) jumps at the spline knots (the spline is exactly C^6): the
    # difference stencil is only first-order accurate within 2 h of a knot, skip those
    tk = np.unique(r.trajectory.knots) * r.duration
    tm = t[mid]
    far = np.min(np.abs(tm[:, None] - tk[None, :]), axis=1) > 2.5 * h
    assert far.mean() > 0.9
    assert np.abs(lhs10 - s["M"][mid])[far].max() < 1e-4 * Mscale             # (10)


@pytest.mark.parametrize("name", ["rest_to_rest", "waypoints", "obstacle", "eight_waypoints"])
def test_min_time_is_at_a_limit(results, name):
    r = results[name]
    e = _effective(r.mission)
    s = r.sample(np.linspace(0, r.duration, 4001))
    active = [
        s["f"].max() >= 0.99 * e["f_hi"],
        s["tension"].min() <= 1.01 * e["tension"],
        np.degrees(np.arccos(s["R"][:, 2, 2].min())) >= 0.99 * e["tilt"],
        np.degrees(np.arccos((-s["q"][:, 2]).min())) >= 0.99 * e["cable"],
    ]
    lim = r.mission.limits
    if lim.has_rotor_limits:   # the rotor range (planner.limits "rotor") binds as well
        fi = np.column_stack([s[f"rotor_{i}"] for i in range(1, 5)])
        span = lim.rotor_upper - lim.rotor_lower
        active += [fi.max() >= lim.rotor_upper - 0.01 * span,
                   fi.min() <= lim.rotor_lower + 0.01 * span]
    assert any(active), active


def test_min_time_not_slower_than_fixed_time(results):
    assert results["waypoints"].duration <= results["fixed_time"].duration
    assert results["fixed_time"].duration == 6.0


def test_sidecar_rebuilds_the_samples_bit_for_bit(results):
    r = results["waypoints"]
    side = json.loads(json.dumps(r.sidecar()))
    assert side["duration"] == r.duration and side["solver"]["success"] is True
    assert side["limits"]["thrust_max"] == 12.0 and len(side["waypoints"]) == 3
    tr = FlatTrajectory.from_dict(side["trajectory"])
    t = r.sample_times()
    a = r.sample(t)
    b = tr.sample(t, VEH)
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_stats_and_progress_callback():
    calls = []
    r = plan(_mission(WPS3[::2]), progress=lambda i, f, inf: calls.append((i, f, inf)))
    assert r.success and r.stats["iterations"] > 0 and r.stats["refinements"] >= 0
    assert len(calls) >= r.stats["iterations"] and calls[0][0] == 0
    assert all(math.isfinite(c[1]) for c in calls)


def test_hover_thrust_above_limit_is_infeasible():
    lim = Limits(thrust_min=0.5, thrust_max=6.0)       # usable 5.45 N < 5.758 N hover
    with pytest.raises(InfeasibleError) as ei:
        plan(_mission(WPS3[::2], limits=lim))
    assert ei.value.worst_violation["constraint"] == "thrust_upper"
    assert "hover" in str(ei.value) and "\n" not in str(ei.value)


def test_far_too_short_fixed_duration_is_infeasible():
    with pytest.raises(InfeasibleError) as ei:
        plan(_mission(WPS3[::2], "fixed_time", 0.3))
    wv = ei.value.worst_violation
    assert wv["constraint"] == "thrust_upper" and wv["amount"] > 0


def test_obstacle_on_the_start_is_infeasible():
    with pytest.raises((InfeasibleError, MissionError)):
        plan(_mission(WPS3[::2], obstacles=[Obstacle(np.array([0.0, 0.0, 0.5]), 0.2)]))


def test_options_are_validated():
    with pytest.raises(InvalidInputError, match="degree"):
        PlanOptions(degree=5)
    with pytest.raises(InvalidInputError, match="allowed"):
        PlanOptions().replace(nope=1)
    for bad in (4, -1, 1.5):
        with pytest.raises(InvalidInputError, match="option free_starts must be"):
            PlanOptions(free_starts=bad)
    with pytest.raises(InvalidInputError):
        plan("not a mission")


def test_examples_are_listed_and_load():
    names = list_examples()
    for n in ("rest_to_rest", "waypoints_3d", "fixed_time", "obstacle", "aggressive"):
        assert n in names
        assert "[[waypoints]]" in example_text(n)
    assert load_example("aggressive").name == "aggressive"
    with pytest.raises(MissionError, match="allowed: .*rest_to_rest"):
        example_text("nope")


def test_eight_waypoints_plan_is_checked_and_deterministic(results):
    r = results["eight_waypoints"]
    assert r.success and r.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    # the returned spline passed the planner's dense check at its stated tolerance
    assert min(r.stats["dense_check_margins"].values()) >= -TOL
    assert r.stats["attempts"] and r.stats["strategy"].startswith("exact")
    # waypoints are passed in order, each leg taking a positive time
    assert np.all(np.diff(r.waypoint_times) > 0) and r.waypoint_times[-1] == r.duration
    # independent lower bound: between hanging rest states the centre of mass of quadrotor
    # + load moves as far as the load, D, with |acceleration| <= f_max / m + g, so a
    # bang-bang move needs T >= 2 sqrt(D / (f_max / m + g)); more than 2 s per 1.2-1.6 m
    # leg would mean the solve stalled
    D = np.linalg.norm(WPS8[-1].position - WPS8[0].position)
    a = r.mission.limits.thrust_upper / VEH.total_mass + VEH.gravity
    assert 2.0 * math.sqrt(D / a) < r.duration < 2.0 * (len(WPS8) - 1)
    again = plan(MISSIONS["eight_waypoints"]())
    assert again.duration == r.duration
    assert np.array_equal(again.trajectory.control_points, r.trajectory.control_points)


def _join_jump(tr, times) -> float:
    """Largest jump (relative) of x_L and its derivatives across the interior times."""
    out = 0.0
    for tj in times:
        a, _ = tr.flat_derivatives([tj - 1e-9])
        b, _ = tr.flat_derivatives([tj + 1e-9])
        scale = np.abs(a).max(axis=(0, 1)) + 1.0
        out = max(out, float((np.abs(a - b).max(axis=(0, 1)) / scale).max()))
    return out


def test_acceptable_per_segment_solutions_are_put_back_on_their_rows(monkeypatch):
    """The per-segment NLP (``free_durations = 1``) meets its waypoint and C^6 join rows only
    to Ipopt's ``acceptable_constr_viol_tol`` (1e-2) when it ends "Solved_To_Acceptable_Level".
    Here every solution's middle segment is moved by 0.2 mm (a translation: no limit row
    changes; two waypoint rows and the position rows of both joins do) and reported so: the
    plan still passes its waypoints and is continuous at the joins
    (``planner.segsolve._on_equality_rows``); with that check off it jumps by the shift."""
    import dataclasses

    import planner.segsolve as segsolve

    real_get = segsolve.get_seg_solver
    shift = 2e-4

    class Acceptable:
        def __init__(self, solver, st):
            self.solver, self.st = solver, st

        def __call__(self, **kw):
            r = dict(self.solver(**kw))
            x = np.array(r["x"]).ravel()
            off, n = self.st.offsets, self.st.n_tot
            P = x[:3 * n].reshape(n, 3, order="F")
            P[off[1]:off[2]] += shift
            x[:3 * n] = P.reshape(-1, order="F")
            r["x"] = x
            return r

        def stats(self):
            st = dict(self.solver.stats())
            if st.get("return_status") == "Solve_Succeeded":
                st["return_status"] = "Solved_To_Acceptable_Level"
            return st

    def get(st, *a, **k):
        sv, cached = real_get(st, *a, **k)
        return dataclasses.replace(sv, solver=Acceptable(sv.solver, st)), cached

    monkeypatch.setattr(segsolve, "get_seg_solver", get)
    m = _mission(WPS3)
    r = plan(m, PlanOptions(free_durations=1))
    assert r.stats["strategy"].startswith("segments")
    assert r.status == "Solved_To_Acceptable_Level"
    pos = np.array([w.position for w in m.waypoints])
    xd, _ = r.trajectory.flat_derivatives(np.array(r.waypoint_times))
    assert np.abs(xd[:, :, 0] - pos).max() < 1e-8
    # (+-1e-9 s about a join a C^6 spline's derivatives differ by ~1e-8 of their scale)
    assert _join_jump(r.trajectory, r.waypoint_times[1:-1]) < 1e-6
    assert min(r.stats["dense_check_margins"].values()) >= -TOL
    monkeypatch.setattr(segsolve, "PLAN_EQUALITY_TOL", np.inf)
    raw = plan(m, PlanOptions(free_durations=1))
    assert _join_jump(raw.trajectory, raw.waypoint_times[1:-1]) > 0.5 * shift / 3.0


def test_free_segment_durations_are_checked_and_not_slower(results):
    """Per-segment time scales (PlanOptions.free_durations, planner.segsolve): the plan passes
    the dense check, is C^6 across the joins and is no slower than the one-time-scale plan."""
    r = plan(_mission(WPS3), PlanOptions(free_durations=1))
    assert r.stats["strategy"].startswith("segments")
    assert min(r.stats["dense_check_margins"].values()) >= -TOL
    assert r.duration <= results["waypoints"].duration * (1 + 1e-6)
    assert _join_jump(r.trajectory, r.waypoint_times[1:-1]) <= 1e-3
