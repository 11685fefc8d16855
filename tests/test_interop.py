"""planner/interop.py adapters, without the third-party packages (see test_interop_tools.py).

The quadrotor jet (x_Q jerk and snap from q^(3), q^(4)) is checked against the flatness map
(orders 0..2 identical) and against central finite differences of itself (orders 3, 4).
"""

from __future__ import annotations

import numpy as np
import pytest
from interop_mission import plan_mission  # tests/interop_mission.py

from dynamics.errors import InvalidInputError, MissingDependencyError, import_optional
from dynamics.flatness import FlatnessMap
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory
from planner.interop import RotorpyTrajectory, UdaanSetpoint


@pytest.fixture(scope="module")
def result():
    return plan_mission()


def test_quadrotor_jet_matches_flatness_map_and_finite_differences():
    P = VehicleParams.reference()
    fm = FlatnessMap(P)
    ref = CircularLoadTrajectory(1.0, 1.5, 0.5, 3.0)
    t = np.linspace(0.1, 1.4, 40)
    jet = fm.quadrotor_jet_at(ref, t)
    out = fm.at(ref, t)
    assert jet["xQ_d"].shape == jet["q_d"].shape == (40, 3, 5)
    for k, (xq, q) in enumerate([("xQ", "q"), ("vQ", "dq"), ("aQ", "ddq")]):
        np.testing.assert_array_equal(jet["xQ_d"][:, :, k], out[xq])
        np.testing.assert_array_equal(jet["q_d"][:, :, k], out[q])
    np.testing.assert_allclose(
        jet["xQ_d"], ref.flat_derivatives(t)[0][:, :, :5] - P.cable_length * jet["q_d"],
        rtol=0, atol=1e-12)
    h = 1e-4
    plus, minus = fm.quadrotor_jet_at(ref, t + h), fm.quadrotor_jet_at(ref, t - h)
    for k in (3, 4):
        fd = (plus["xQ_d"][:, :, k - 1] - minus["xQ_d"][:, :, k - 1]) / (2 * h)
        scale = np.abs(jet["xQ_d"][:, :, k]).max()
        assert np.abs(fd - jet["xQ_d"][:, :, k]).max() < 1e-6 * max(1.0, scale)
        fdq = (plus["q_d"][:, :, k - 1] - minus["q_d"][:, :, k - 1]) / (2 * h)
        assert np.abs(fdq - jet["q_d"][:, :, k]).max() < 1e-6 * max(1.0, scale)


def test_rotorpy_trajectory_quadrotor_and_load(result):
    s = result.samples()
    quad, load = result.rotorpy_trajectory(), result.rotorpy_trajectory("load")
    keys = {"x", "x_dot", "x_ddot", "x_dddot", "x_ddddot", "yaw", "yaw_dot", "yaw_ddot"}
    X, _ = result.trajectory.flat_derivatives(s["t"])
    for i in (0, 57, 200, len(s["t"]) - 1):
        q, l_ = quad.update(s["t"][i]), load.update(s["t"][i])
        assert set(q) == set(l_) == keys
        assert all(q[k].shape == (3,) for k in keys if k.startswith("x"))
        assert all(isinstance(q[k], float) for k in ("yaw", "yaw_dot", "yaw_ddot"))
        for k, name in (("x", "xQ"), ("x_dot", "vQ"), ("x_ddot", "aQ")):
            np.testing.assert_allclose(q[k], s[name][i], rtol=0, atol=1e-12)
        for j, k in enumerate(("x", "x_dot", "x_ddot", "x_dddot", "x_ddddot")):
            np.testing.assert_allclose(l_[k], X[i, :, j], rtol=0, atol=1e-12)
        assert q["yaw"] == l_["yaw"] == pytest.approx(s["psi"][i], abs=1e-15)
    # jerk/snap of x_Q: finite differences of the adapter's own acceleration/jerk
    h = 1e-4
    for t in (0.7, 1.9, 3.1):
        up, um, u = quad.update(t + h), quad.update(t - h), quad.update(t)
        np.testing.assert_allclose((up["x_ddot"] - um["x_ddot"]) / (2 * h), u["x_dddot"],
                                   atol=1e-5)
        np.testing.assert_allclose((up["x_dddot"] - um["x_dddot"]) / (2 * h), u["x_ddddot"],
                                   atol=1e-4)
        np.testing.assert_allclose((up["yaw_dot"] - um["yaw_dot"]) / (2 * h), u["yaw_ddot"],
                                   atol=1e-5)


def test_setpoint_time_handling(result):
    T = result.duration
    quad, sp = result.rotorpy_trajectory(), result.udaan_setpoint()
    for obj_get in (lambda t: quad.update(t)["x"], lambda t: sp.get(t)[0]):
        np.testing.assert_array_equal(obj_get(-5.0), obj_get(0.0))
        np.testing.assert_array_equal(obj_get(T + 7.0), obj_get(T))
    hover = quad.update(np.inf)
    np.testing.assert_allclose(hover["x"], [2.0, 0.0, 1.5], atol=1e-9)  # above the goal
    assert all(np.all(hover[k] == 0.0) for k in ("x_dot", "x_ddot", "x_dddot", "x_ddddot"))
    assert hover["yaw"] == pytest.approx(0.6) and hover["yaw_dot"] == hover["yaw_ddot"] == 0.0
    pos, vel, acc = sp.get(np.inf)
    np.testing.assert_allclose(pos, [2.0, 0.0, 0.5], atol=1e-9)
    assert not vel.any() and not acc.any()
    with pytest.raises(InvalidInputError, match="nan"):
        quad.update(float("nan"))
    with pytest.raises(InvalidInputError, match="number of seconds"):
        sp.get("soon")


def test_udaan_setpoint_jet(result):
    sp = result.udaan_setpoint()
    X, P = result.trajectory.flat_derivatives([1.3])
    jet = sp.get_jet(1.3)
    assert list(jet) == ["x", "dx", "d2x", "d3x", "d4x", "d5x", "d6x", "yaw", "dyaw", "d2yaw"]
    for k in range(7):
        np.testing.assert_array_equal(jet[["x", "dx"][k] if k < 2 else f"d{k}x"], X[0, :, k])
    assert (jet["yaw"], jet["dyaw"], jet["d2yaw"]) == tuple(float(v) for v in P[0])
    assert list(sp.get_jet(1.3, order=2)) == ["x", "dx", "d2x", "yaw", "dyaw", "d2yaw"]
    pos, vel, acc = sp(1.3)   # callable: udaan's controllers call setpoint(t)
    np.testing.assert_array_equal(np.stack([pos, vel, acc], axis=1), X[0, :, :3])
    for bad in (7, -1, 2.0, True):
        with pytest.raises(InvalidInputError, match="order"):
            sp.get_jet(1.0, order=bad)


def test_to_scipy_is_the_same_spline(result):
    bs = result.to_scipy()
    traj = result.trajectory
    assert bs.k == traj.degree == 7
    np.testing.assert_array_equal(bs.c, traj.control_points)
    np.testing.assert_allclose(bs.t, traj.knots * traj.duration, rtol=0, atol=0)
    t = np.linspace(0.0, result.duration, 401)
    X, _ = traj.flat_derivatives(t)
    for k in range(7):
        scale = max(1.0, np.abs(X[:, :, k]).max())
        assert np.abs(bs(t, nu=k) - X[:, :, k]).max() < 1e-9 * scale   # measured 4e-11
    assert np.isnan(bs(result.duration + 0.1)).all()


def test_bad_arguments():
    with pytest.raises(InvalidInputError, match="body"):
        RotorpyTrajectory(object(), None, body="payload")
    with pytest.raises(InvalidInputError, match="params"):
        RotorpyTrajectory(object(), None, body="quadrotor")
    assert UdaanSetpoint.__call__ is UdaanSetpoint.get


def test_missing_optional_dependency_is_one_line(monkeypatch):
    with pytest.raises(MissingDependencyError) as info:
        import_optional("slung_no_such_module_xyz", "no-such-pkg", "the frobnicator")
    msg = str(info.value)
    assert "\n" not in msg and "pip install no-such-pkg" in msg and "frobnicator" in msg
    assert isinstance(info.value, InvalidInputError)


def test_to_drake_without_drake(result, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pydrake", None)   # as if not installed
    with pytest.raises(MissingDependencyError, match="pip install drake"):
        result.to_drake()
