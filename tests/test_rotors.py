"""The rotor model (spec "Rotor model"): mixer, validation, planning and allocation.

Tolerances: the mixer is checked to 1e-12 (closed forms in double precision); planned rotor
thrusts to the dense check's relative tolerance ``PlanOptions().check_tol`` of the rotor
range (the planner's stated guarantee between its constraint samples).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from dynamics.errors import MissionError
from dynamics.params import VehicleParams
from dynamics.rotors import RotorModel, allocate
from planner.api import plan
from planner.constraints import resolve_limits
from planner.limits import active_rows, row_parameters
from planner.options import PlanOptions
from slung.io.examples import load_example
from slung.io.mission_toml import mission_from_toml_string

BASE = """
[vehicle]
quad_mass = 0.5
load_mass = 0.087
cable_length = 1.0
inertia = [0.00232, 0.00232, 0.004]
{vehicle}
[limits]
thrust_min = 0.5
thrust_max = 12.0
{limits}
[[waypoints]]
position = [0.0, 0.0, 0.0]
[[waypoints]]
position = [3.0, 0.0, 0.0]
"""
ROTOR_VEH = 'arm_length = 0.17\nrotor_layout = "x"\ntorque_coefficient = 0.016\n'
ROTOR_LIM = "rotor_thrust_min = 0.125\nrotor_thrust_max = 3.0\n"


def mission(vehicle=ROTOR_VEH, limits=ROTOR_LIM):
    return mission_from_toml_string(BASE.format(vehicle=vehicle, limits=limits))


def test_mixer_against_hand_computed_layouts():
    d, c = 0.17, 0.016
    h = d / math.sqrt(2.0)
    # "x": rotors at 45, 135, 225, 315 deg; M_x = d sin(th) f, M_y = -d cos(th) f
    x = np.array([[1, 1, 1, 1], [h, h, -h, -h], [-h, h, h, -h], [c, -c, c, -c]])
    plus = np.array([[1, 1, 1, 1], [0, d, 0, -d], [-d, 0, d, 0], [c, -c, c, -c]])
    np.testing.assert_allclose(RotorModel(d, "x", c).mixer, x, atol=1e-12)
    np.testing.assert_allclose(RotorModel(d, "+", c).mixer, plus, atol=1e-12)
    rm = RotorModel.reference()
    fi = np.array([[0.5, 1.0, 1.5, 2.0]])
    u = fi @ rm.mixer.T
    np.testing.assert_allclose(rm.thrusts(u[:, 0], u[:, 1:]), fi, atol=1e-12)


@pytest.mark.parametrize("vehicle, limits, message", [
    ("arm_length = 0.0\n", ROTOR_LIM, "vehicle.arm_length must be a finite number > 0"),
    ("arm_length = -0.1\n", ROTOR_LIM, "vehicle.arm_length must be a finite number > 0"),
    ("arm_length = nan\n", ROTOR_LIM, "vehicle.arm_length must be a finite number > 0"),
    ('arm_length = 0.17\nrotor_layout = "h"\n', ROTOR_LIM, "vehicle.rotor_layout must be one of"),
    ("arm_length = 0.17\ntorque_coefficient = -0.01\n", ROTOR_LIM,
     "vehicle.torque_coefficient must be a finite number > 0"),
    ('rotor_layout = "x"\n', "", "vehicle.rotor_layout needs vehicle.arm_length"),
    ("", ROTOR_LIM, "limits.rotor_thrust_max needs the rotor model"),
    (ROTOR_VEH, "rotor_thrust_min = 3.0\nrotor_thrust_max = 2.0\n",
     "limits.rotor_thrust_max must be > rotor_thrust_min"),
    (ROTOR_VEH, "rotor_thrust_min = -0.1\nrotor_thrust_max = 2.0\n",
     "limits.rotor_thrust_min must be >= 0"),
    (ROTOR_VEH, "rotor_thrust_min = 0.1\n",
     "limits.rotor_thrust_min needs limits.rotor_thrust_max"),
    (ROTOR_VEH, "rotor_thrust_max = 1.5\n", "four rotors give at most"),
    (ROTOR_VEH, "rotor_thrust_min = 1.6\nrotor_thrust_max = 3.0\n", "four rotors give at least"),
])
def test_bad_rotor_inputs_are_one_line_errors(vehicle, limits, message):
    with pytest.raises(MissionError) as exc:
        mission(vehicle, limits)
    text = str(exc.value)
    assert message in text and "\n" not in text


def test_rotor_fields_round_trip_to_sidecar():
    m = mission()
    d = m.vehicle.to_dict()
    assert d["arm_length"] == 0.17 and d["rotor_layout"] == "x"
    assert VehicleParams.from_mapping(d) == m.vehicle
    assert m.limits.to_dict()["rotor_thrust_max"] == 3.0


@pytest.fixture(scope="module")
def rotor_plan():
    return plan(mission())


def test_plan_with_active_rotor_limit(rotor_plan):
    """A min-time rest-to-rest move rides the rotor limit; every row stays inside it."""
    lim = rotor_plan.mission.limits
    tol = PlanOptions().check_tol * lim.rotor_upper
    dense = rotor_plan.samples(0.002)
    fi = np.column_stack([dense[f"rotor_{i}"] for i in range(1, 5)])
    assert fi.max() <= lim.rotor_upper + tol and fi.min() >= lim.rotor_lower - tol
    # active: the optimum uses the rotor range (it binds, not only the collective thrust)
    assert fi.max() >= lim.rotor_upper - 0.02 * (lim.rotor_upper - lim.rotor_lower)
    assert "rotor_upper" in rotor_plan.stats["dense_check_margins"]
    enf = rotor_plan.enforced_limits()
    assert enf["rotor_upper"] == pytest.approx(lim.rotor_upper)
    # without rotor limits the same move asks for a rotor thrust outside the range
    free = plan(mission(limits=""))
    fr = np.column_stack([free.samples(0.002)[f"rotor_{i}"] for i in range(1, 5)])
    assert fr.max() > lim.rotor_upper + tol or fr.min() < lim.rotor_lower - tol
    assert free.duration < rotor_plan.duration


def _allocate_np(u, lo, hi):
    U = ca.SX.sym("u", 4)
    ur, fi = allocate(U, RotorModel.reference().mixer, lo, hi)
    F = ca.Function("a", [U], [ur, fi])
    a, b = F(u)
    return np.array(a).ravel(), np.array(b).ravel()


def test_allocation_priorities():
    lo, hi = 0.125, 3.0
    A = RotorModel.reference().mixer
    # feasible command: unchanged
    u = A @ np.array([1.0, 1.2, 1.4, 1.1])
    ur, fi = _allocate_np(u, lo, hi)
    np.testing.assert_allclose(ur, u, atol=1e-12)
    # a yaw moment no rotor set can make: thrust and roll/pitch kept, yaw clipped
    u = np.array([6.0, 0.05, -0.03, 4.8])
    ur, fi = _allocate_np(u, lo, hi)
    assert np.all(fi >= lo - 1e-12) and np.all(fi <= hi + 1e-12)
    np.testing.assert_allclose(ur[:3], u[:3], atol=1e-12)
    assert 0 < ur[3] < 0.1
    # excessive roll moment: thrust kept, roll scaled, yaw dropped last
    u = np.array([6.0, 2.0, 0.0, 0.01])
    ur, fi = _allocate_np(u, lo, hi)
    assert ur[0] == pytest.approx(6.0) and 0 < ur[1] < 2.0
    assert np.all(fi >= lo - 1e-12) and np.all(fi <= hi + 1e-12)
    # thrust beyond four rotors: clipped to 4 hi
    ur, fi = _allocate_np(np.array([20.0, 0, 0, 0]), lo, hi)
    assert ur[0] == pytest.approx(4 * hi)


def test_verify_reports_rotor_saturation(rotor_plan):
    from slung.verify import verify_result

    rep = verify_result(rotor_plan)
    assert rep.success
    assert rep.metrics["rotor_saturation_time"] == pytest.approx(0.0, abs=0.01)
    assert "rotor saturated for" in rep.to_text()


def _l_move():
    """The rotor-limited L-shaped move (rest, an interior waypoint, rest) of the yaw tests."""
    text = BASE.replace("position = [3.0, 0.0, 0.0]", "position = [1.5, 0.0, 0.3]\n"
                        "[[waypoints]]\nposition = [1.5, 1.5, 0.0]")
    return mission_from_toml_string(text.format(vehicle=ROTOR_VEH, limits=ROTOR_LIM))


def test_min_torque_yaw_lowers_the_yaw_moment_and_keeps_every_limit():
    """The yaw stage (``PlanOptions(yaw="min_torque")``, :func:`planner.yaw.plan_yaw`): same
    load path, a yaw spline with a smaller peak yaw moment than the held heading (measured
    0.066 -> 0.054 N m on this L-shaped move), every limit still met at the dense check."""
    import dataclasses

    from planner.trajectory import FlatTrajectory
    from planner.yaw import plan_yaw

    m = _l_move()
    prof = plan(m, PlanOptions(yaw="profile"))
    opts = dataclasses.replace(prof.options, yaw="min_torque")
    traj, rep = plan_yaw(prof, opts)
    assert traj is not None, rep
    assert rep["status"] == "Solve_Succeeded" or rep["status"].startswith("Solved_To")
    np.testing.assert_array_equal(traj.control_points, prof.trajectory.control_points)
    assert min(rep["dense_check_margins"].values()) >= -PlanOptions().check_tol
    free = dataclasses.replace(prof, trajectory=traj)
    t = np.linspace(0.0, prof.duration, 2001)
    mz_prof = np.abs(prof.sample(t)["M"][:, 2]).max()
    mz_free = np.abs(free.sample(t)["M"][:, 2]).max()
    assert mz_free < 0.9 * mz_prof
    lim = m.limits
    assert mz_free <= m.vehicle.rotors.max_moments(lim.rotor_lower, lim.rotor_upper)[2]
    # the sidecar keeps the yaw spline and a reader rebuilds it exactly
    back = FlatTrajectory.from_dict(free.sidecar()["trajectory"])
    np.testing.assert_array_equal(back.flat_derivatives(t)[1], traj.flat_derivatives(t)[1])
    with pytest.raises(ValueError, match="option yaw must be one of profile, min_torque, joint"):
        PlanOptions(yaw="free")


def test_free_durations_trust_region_phases_meet_the_rotor_rows(monkeypatch):
    """The per-segment NLP's trust-region phases (planner.segsolve._solve_trust) on a
    rotor-limited L-shaped move: with the unbounded solve cut to 3 iterations (it fails, as
    the unbounded solve did on waypoints_3d with rotor rows: max_iter, then the fall-back) the
    phases with every time scale in [1/1.25, 1.25] return the plan themselves (measured:
    2.718 s then 2.300 s, against 2.302 s unbounded and 2.332 s with one time scale), inside
    every rotor limit on a fine grid. (waypoints_3d itself: 4.494 -> 3.671 s, 872 iterations,
    ~200 s CPU: docs/mintime.md, too slow for the suite.)"""
    import planner.segsolve as segsolve

    monkeypatch.setattr(segsolve, "FIRST_ITER", 3)
    m = _l_move()
    r = plan(m, PlanOptions(free_durations=1, yaw="profile"))
    assert r.stats["strategy"].startswith("segments")
    assert len(r.stats["attempts"]) == 1                       # no fall-back to the cascade
    phases = r.stats["phases"]
    assert phases[0][0] == "free" and phases[0][3] is None     # the cut unbounded solve failed
    assert len(phases) >= 2 and all(p[0] == pytest.approx(1.25) for p in phases[1:2])
    assert r.duration == pytest.approx(min(p[3] for p in phases if p[3] is not None))
    tol = PlanOptions().check_tol
    assert min(r.stats["dense_check_margins"].values()) >= -tol
    lim = m.limits
    s = r.sample(np.linspace(0.0, r.duration, 20001))
    fi = np.column_stack([s[f"rotor_{i}"] for i in range(1, 5)])
    assert fi.max() <= lim.rotor_upper * (1 + tol)
    assert fi.min() >= lim.rotor_lower - tol * lim.rotor_upper
    old = plan(m, PlanOptions(yaw="profile"))
    assert r.duration < old.duration


def test_rotor_rows_carry_their_backoff():
    """``PlanOptions.rotor_backoff``: ``backoff`` when ``None`` (default), else its value, on
    the NLP's rotor rows only (upper bound 1 - b of ``rotor_upper``, lower ``rotor_lower /
    rotor_upper + b``); the other rows keep ``backoff``."""
    o = PlanOptions()
    m = mission()
    lim = resolve_limits(m, o)
    rows = active_rows(lim)
    names = [n for n, k in rows for _ in range(k)]
    i = names.index("rotor")
    for opts, b in ((o, o.backoff), (o.replace(rotor_backoff=0.02), 0.02)):
        lo, hi, _ = row_parameters(lim, m.vehicle, opts, rows)
        assert hi[i:i + 4] == pytest.approx([1.0 - b] * 4)
        assert lo[i:i + 4] == pytest.approx([lim.rotor_lower / lim.rotor_upper + b] * 4)
        assert hi[names.index("thrust")] == pytest.approx(
            lim.thrust_upper * (1 - o.backoff) / m.vehicle.hover_thrust)
    with pytest.raises(ValueError, match="option rotor_backoff must be"):
        PlanOptions(rotor_backoff=0.5)


def test_multi_waypoint_rotor_plan_is_refined_where_its_rotor_rows_slip(monkeypatch):
    """waypoints_3d (the example's rotor model and limits, 8 samples per span): the rotor
    thrusts (A^-1 (f, M), M from x_L^(6)) slip ~1 % of ``rotor_upper`` between samples, more
    than the 0.5 % backoff, so the first grid's plan fails the dense check on the rotor rows
    and only the failing knot spans and their neighbours are refined (measured: 48 samples
    added to 249, one warm re-solve of 17 iterations; 3.0987 s, against 3.0993 s when the
    whole grid was doubled and 3.1072 s with a 1.5 % rotor backoff that passed on the first
    grid). Tried: with ``LOCAL_REFINEMENT`` off the ``extra_tau`` assertion fails."""
    from planner import refine

    structures = []
    real = refine.solve_nlp

    def spy(sv, inp, *a, **k):
        structures.append(sv.structure)
        return real(sv, inp, *a, **k)

    monkeypatch.setattr(refine, "solve_nlp", spy)
    r = plan(load_example("waypoints_3d"))
    assert r.stats["refinements"] >= 1
    assert structures[-1].extra_tau and structures[-1].n_samples < 2 * structures[0].n_samples
    margins = r.stats["dense_check_margins"]
    assert "rotor_upper" in margins and "rotor_lower" in margins
    assert min(margins.values()) >= -PlanOptions().check_tol
    assert r.duration < 3.105
