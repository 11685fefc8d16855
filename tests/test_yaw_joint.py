"""The joint yaw (``PlanOptions(yaw="joint")``, :mod:`planner.yaw_joint`): the yaw spline's
control points are variables of the load-path NLP (:mod:`planner.nlp`).

Tolerances: rotor thrusts to the dense check's relative tolerance ``PlanOptions().check_tol``
of the rotor range (the planner's guarantee between samples); waypoint yaws to 1e-7 rad
(Ipopt's constraint tolerance ``tol`` = 1e-6 on rows of O(1) rad, measured ~1e-10).
"""

from __future__ import annotations

import numpy as np
import pytest
from hessian_check import callback_and_ad_hessians  # tests/hessian_check.py

from dynamics.errors import InvalidInputError
from dynamics.flatness import FlatnessMap
from planner.api import plan
from planner.constraints import dense_check, resolve_limits
from planner.options import PlanOptions
from planner.trajectory import FlatTrajectory
from slung.io.mission_toml import mission_from_toml_string

VEHICLE = """
[vehicle]
quad_mass = 0.5
load_mass = 0.087
cable_length = 1.0
inertia = [0.00232, 0.00232, 0.004]
arm_length = 0.17
rotor_layout = "x"
torque_coefficient = 0.016
[limits]
thrust_min = 0.5
thrust_max = 12.0
rotor_thrust_min = 0.125
rotor_thrust_max = 3.0
"""
#: an L-shaped min-time move (climb, then a right-angle turn): the load swings about two axes
L_MOVE = VEHICLE + """
[[waypoints]]
position = [0.0, 0.0, 0.0]
[[waypoints]]
position = [1.5, 0.0, 0.3]
[[waypoints]]
position = [1.5, 1.5, 0.0]
"""
TOL = PlanOptions().check_tol


def _mission(text=L_MOVE):
    return mission_from_toml_string(text)


@pytest.fixture(scope="module")
def held():
    return plan(_mission(), PlanOptions(yaw="profile"))


@pytest.fixture(scope="module")
def joint():
    return plan(_mission(), PlanOptions(yaw="joint"))


def _rotor_margins(mission, traj):
    lim = resolve_limits(mission, PlanOptions())
    m = dense_check(FlatnessMap(mission.vehicle), traj, lim, 0.002)
    return min(m["rotor_upper"][0], m["rotor_lower"][0]), m


def test_joint_yaw_keeps_the_rotors_in_range_where_a_held_yaw_cannot(held, joint):
    """The joint plan is no longer than the held-yaw plan and every rotor stays in range at
    the dense check; flying the same load path with the heading held asks the rotors for
    thrusts far outside their range (measured: 2.40 s vs 2.50 s, held replay -138 %)."""
    m = joint.mission
    assert joint.trajectory.yaw_control_points is not None
    assert joint.stats["yaw_mode"] == "joint" and held.stats["yaw_mode"] == "profile"
    assert joint.duration <= held.duration * (1 + 1e-9)
    worst, margins = _rotor_margins(m, joint.trajectory)
    assert worst >= -TOL
    assert min(v[0] for v in margins.values()) >= -TOL
    # the yaw really is used: the heading turns (not the constant profile)
    t = np.linspace(0.0, joint.duration, 2001)
    psi = joint.trajectory.flat_derivatives(t)[1][:, 0]
    assert np.ptp(psi) > 0.1
    # rest ends: the yaw rate vanishes (the state, planner.boundary); the yaw acceleration
    # (the yaw moment's, an input) is left free and the optimum uses it (measured ~2 rad/s^2);
    # the start keeps the profile's yaw (0)
    ends = joint.trajectory.flat_derivatives([0.0, joint.duration])[1]
    np.testing.assert_allclose(ends[:, 1], 0.0, atol=1e-7)
    assert np.abs(ends[:, 2]).max() > 1e-2
    assert ends[0, 0] == pytest.approx(0.0, abs=1e-7)
    # the same load path with the yaw held at 0
    tr = joint.trajectory
    held_replay = FlatTrajectory(duration=tr.duration, degree=tr.degree, knots=tr.knots,
                                 control_points=tr.control_points,
                                 yaw_breaks=np.array([0.0, 1.0]), yaw_values=np.zeros(2))
    worst_held, _ = _rotor_margins(m, held_replay)
    assert worst_held < -0.1
    # the held-yaw yaw moment of that path exceeds the rotors' yaw authority
    lim = m.limits
    auth = m.vehicle.rotors.max_moments(lim.rotor_lower, lim.rotor_upper)[2]
    S = FlatnessMap(m.vehicle).at(held_replay, t)
    assert np.abs(S["M"][:, 2]).max() > auth


def test_joint_yaw_sidecar_round_trip(joint, tmp_path):
    """The sidecar keeps the yaw spline; a reader rebuilds every flat derivative exactly, and
    the CSV's yaw column is that spline's."""
    from slung.io.trajectory_files import read_trajectory_files, write_plan

    side = joint.sidecar()["trajectory"]
    assert len(side["yaw_control_points"]) == joint.trajectory.control_points.shape[0]
    back = FlatTrajectory.from_dict(side)
    t = np.linspace(0.0, joint.duration, 997)
    for a, b in zip(back.flat_derivatives(t), joint.trajectory.flat_derivatives(t),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    csv, _ = write_plan(joint, tmp_path / "l.csv")
    tf = read_trajectory_files(csv, check_rows=True)
    assert tf.rows_checked
    rebuilt = FlatTrajectory.from_dict(tf.sidecar["trajectory"])
    np.testing.assert_array_equal(rebuilt.yaw_control_points, joint.trajectory.yaw_control_points)
    psi = rebuilt.flat_derivatives(np.asarray(tf.samples["t"]))[1][:, 0]
    np.testing.assert_allclose(np.asarray(tf.samples["psi"]), psi, rtol=0, atol=1e-12)


def test_given_yaws_are_met_exactly_fixed_time_via_cli(tmp_path, capsys):
    """``slung plan`` with ``[planner] yaw = "joint"`` on a fixed-time mission with yaws at
    the start, an interior waypoint and the goal: each is met exactly, the rotors stay in
    range, and the written files carry the yaw spline."""
    from slung import cli
    from slung.io.trajectory_files import read_trajectory_files

    text = ('[planner]\nyaw = "joint"\n[objective]\nmode = "fixed_time"\nduration = 4.0\n'
            + VEHICLE + """
[[waypoints]]
position = [0.0, 0.0, 0.0]
yaw = 0.2
[[waypoints]]
position = [1.5, 0.0, 0.3]
yaw = 0.9
[[waypoints]]
position = [1.5, 1.5, 0.0]
yaw = -0.4
""")
    src = tmp_path / "yawed.toml"
    src.write_text(text, encoding="utf-8")
    out = tmp_path / "yawed.csv"
    rc = cli.main(["plan", str(src), "-o", str(out), "-q"])
    capsys.readouterr()
    assert rc == 0
    tf = read_trajectory_files(out, check_rows=True)
    traj = FlatTrajectory.from_dict(tf.sidecar["trajectory"])
    assert traj.yaw_control_points is not None and traj.duration == pytest.approx(4.0)
    times = [w["time"] for w in tf.sidecar["waypoints"]]
    Y = traj.flat_derivatives(times)[1]
    np.testing.assert_allclose(Y[:, 0], [0.2, 0.9, -0.4], rtol=0, atol=1e-7)
    np.testing.assert_allclose(Y[[0, -1], 1], 0.0, atol=1e-7)       # at rest: psi' = 0
    m = mission_from_toml_string(text)
    worst, margins = _rotor_margins(m, traj)
    assert min(v[0] for v in margins.values()) >= -TOL
    # the yaw between the waypoints is planned, not the smoothstep profile
    from planner.spline import yaw_profile

    tau = np.linspace(0.0, 1.0, 401)
    prof = yaw_profile(np.array(times) / traj.duration, [0.2, 0.9, -0.4], tau)[:, 0]
    assert np.abs(traj.flat_derivatives(tau * traj.duration)[1][:, 0] - prof).max() > 1e-3


def test_auto_yaw_is_joint_for_min_time_rotor_missions_without_given_yaws():
    """``PlanOptions().yaw == "auto"`` (the default, chosen by measurement: on the built-in
    examples the joint yaw was never longer and took 0.7-1.1x the CPU time) resolves to the
    joint yaw only for min_time missions with rotor limits and no waypoint yaw or time
    (with an interior time the bisection of fixed-time solves was no shorter, at 1.9x CPU)."""
    from planner.yaw_joint import joint_yaw

    def resolved(text, **opts):
        m = mission_from_toml_string(text)
        o = PlanOptions(**opts)
        return joint_yaw(m, o, resolve_limits(m, o))

    assert PlanOptions().yaw == "auto"
    assert resolved(L_MOVE)
    assert not resolved(L_MOVE, yaw="profile") and resolved(L_MOVE, yaw="joint")
    assert not resolved(L_MOVE, free_durations=1)
    assert not resolved(L_MOVE.replace("[1.5, 1.5, 0.0]", "[1.5, 1.5, 0.0]\nyaw = 0.3"))
    assert not resolved(L_MOVE.replace("[1.5, 0.0, 0.3]", "[1.5, 0.0, 0.3]\ntime = 1.6"))
    no_rotor_limits = L_MOVE.replace("rotor_thrust_min = 0.125\nrotor_thrust_max = 3.0\n", "")
    assert not resolved(no_rotor_limits)
    assert not resolved('[objective]\nmode = "fixed_time"\nduration = 4.0\n' + L_MOVE)


def test_joint_yaw_option_errors():
    with pytest.raises(InvalidInputError, match="option yaw must be one of profile, "
                                                "min_torque, joint, auto, got 'free'"):
        PlanOptions(yaw="free")
    with pytest.raises(InvalidInputError, match="yaw = 'joint' cannot be combined with "
                                                "free_durations = 1"):
        PlanOptions(yaw="joint", free_durations=1)
    m = mission_from_toml_string('[planner]\nyaw = "joint"\nfree_durations = 1\n' + L_MOVE)
    with pytest.raises(InvalidInputError, match="cannot be combined"):
        plan(m)


@pytest.mark.parametrize("yaw", [False, True])
def test_sample_hessian_matches_automatic_differentiation(yaw, vm_sample_functions):
    """The per-sample exact Lagrangian Hessian (:class:`planner.sample_hessian.SampleHessian`),
    with and without the yaw variables, equals casadi's AD Hessian of the whole NLP's
    Lagrangian (relative 1e-12) at an arbitrary point with arbitrary multipliers."""
    from planner.limits import active_rows
    from planner.nlp import Structure, get_solver

    m = _mission()
    lim = resolve_limits(m, PlanOptions())
    st = Structure(degree=7, n_ctrl=20, n_colloc=2 * (20 - 7) + 1, n_interior=1,
                   rows=active_rows(lim), smoothness_order=4, hessian="exact", yaw=yaw)
    sv, _ = get_solver(st, 0, 10, 1e-6)
    rng = np.random.default_rng(1)
    x = rng.normal(size=sv.n_x) * 0.3
    x[-1] = 1.0
    got, ref = callback_and_ad_hessians(sv, x, rng)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    if yaw:                                              # the yaw block on its own scale
        y = slice(3 * st.n_ctrl, 4 * st.n_ctrl)
        assert np.abs(ref[y]).max() > 0
        np.testing.assert_allclose(got[y], ref[y], rtol=0, atol=1e-9 * np.abs(ref[y]).max())
