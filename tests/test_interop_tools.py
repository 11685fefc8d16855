"""The interop adapters against the real packages (optional extra ``interop``).

Each test is skipped only when its package is not importable (``pip install 'slung[interop]'``).

- rotorpy: its quadrotor model (Hummingbird parameters with the plan's m_Q and J_Q, no
  aerodynamic drag) with its own SE3Control flies the plan's quadrotor path x_Q (a free
  quadrotor: rotorpy has no cable); the flown position must stay within ROTORPY_TOL of x_Q.
- udaan: its flatness map ``Flat2State.quadrotor_payload`` fed with ``get_jet`` reproduces the
  plan's samples up to the second derivatives (x_Q, v_Q, a_Q, q, dq, ddq, f, R); its moment map
  ``Flat2State.compute_moment`` fed with the adapter's exact x_Q jerk/snap reproduces Omega and
  dOmega (udaan writes R with the b_i as rows, so its Omega has the opposite sign; its own
  ``quadrotor_payload`` gets Omega wrong: its q^(3), q^(4) formulas differ from D^k q);
  its payload controller, given ``setpoint = sp`` at the plan's state, commands the plan's q.
- drake: ``BsplineTrajectory`` values and derivatives 0..6 equal the plan's.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from interop_mission import MISSION, plan_mission  # tests/interop_mission.py

#: Max distance between rotorpy's flown position and the plan's x_Q, m (measured 0.021 m).
ROTORPY_TOL = 0.05
#: ... and at the end (0.5 s of hover after the plan): measured 0.012 m.
ROTORPY_FINAL_TOL = 0.03


@pytest.fixture(scope="module")
def result():
    return plan_mission()


@pytest.fixture(scope="module")
def result_yaw0():
    """udaan holds b1d = e1 (yaw 0): the same mission without the yaw turn."""
    wps = [{"position": w["position"]} for w in MISSION["waypoints"]]
    return plan_mission(waypoints=wps)


def test_rotorpy_flies_the_quadrotor_path(result):
    pytest.importorskip("rotorpy")
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.environments import Environment
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor
    from scipy.spatial.transform import Rotation

    v = result.mission.vehicle
    J = np.asarray(v.inertia)
    params = copy.deepcopy(quad_params)
    params.update(mass=v.quad_mass, Ixx=J[0, 0], Iyy=J[1, 1], Izz=J[2, 2])
    traj = result.rotorpy_trajectory()          # body="quadrotor"
    start = traj.update(0.0)
    hover_speed = np.sqrt(v.quad_mass * 9.81 / 4 / params["k_eta"])
    x0 = {"x": start["x"], "v": start["x_dot"], "q": np.array([0.0, 0.0, 0.0, 1.0]),
          "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, hover_speed)}
    env = Environment(vehicle=Multirotor(params, initial_state=x0, aero=False),
                      controller=SE3Control(params), trajectory=traj, sim_rate=100,
                      safety_margin=0.1)
    res = env.run(t_final=result.duration + 0.5, use_mocap=False, terminate=False, plot=False,
                  animate_bool=False, verbose=False)
    t, x = res["time"], res["state"]["x"]
    assert t[-1] >= result.duration + 0.49
    inside = t <= result.duration
    planned = result.sample(t[inside])
    err = np.linalg.norm(x[inside] - planned["xQ"], axis=1)
    assert err.max() < ROTORPY_TOL, f"max {err.max():.4f} m at t = {t[inside][err.argmax()]}"
    final = np.linalg.norm(x[-1] - traj.update(np.inf)["x"])
    assert final < ROTORPY_FINAL_TOL
    R_end = Rotation.from_quat(res["state"]["q"][-1]).as_matrix()
    assert np.arctan2(R_end[1, 0], R_end[0, 0]) == pytest.approx(0.6, abs=np.radians(2))
    # rotorpy recorded exactly what the adapter returned
    np.testing.assert_allclose(res["flat"]["x_dddot"][10], traj.update(t[10])["x_dddot"])


@pytest.mark.filterwarnings("ignore::DeprecationWarning")   # udaan on numpy 2
def test_udaan_flatness_and_controller(result_yaw0):
    pytest.importorskip("udaan")
    from udaan.control.quadrotor_cspayload import QuadCSPayloadController
    from udaan.manif import S2, TS2
    from udaan.models.quadrotor_cspayload import QuadrotorCsPayloadState
    from udaan.utils.flat2state import Flat2State

    r = result_yaw0
    v = r.mission.vehicle
    J = np.asarray(v.inertia)
    sp = r.udaan_setpoint()
    t = np.linspace(0.0, r.duration, 41)
    s = r.sample(t)
    X, P = r.trajectory.flat_derivatives(t)
    quad_jet = r.rotorpy_trajectory()            # exact x_Q jerk and snap
    ctrl = QuadCSPayloadController()
    ctrl._quad_mass, ctrl._payload_mass, ctrl._cable_length = \
        v.quad_mass, v.load_mass, v.cable_length
    ctrl.setpoint = sp
    worst = {}

    def check(name, theirs, ours):
        e = np.abs(np.asarray(theirs) - ours).max() / max(1.0, np.abs(ours).max())
        worst[name] = max(worst.get(name, 0.0), float(e))

    for i, ti in enumerate(t):
        u = Flat2State.quadrotor_payload(sp.get_jet(ti, 6), mQ=v.quad_mass, mL=v.load_mass,
                                         cable_len=v.cable_length, J=J)
        for theirs, ours in (("xQ", "xQ"), ("vQ", "vQ"), ("aQ", "aQ"), ("q", "q"),
                             ("dq", "dq"), ("d2q", "ddq"), ("omega", "omega"),
                             ("domega", "domega"), ("f", "f")):
            check(theirs, u[theirs], s[ours][i])
        check("R", np.asarray(u["R"]).T, s["R"][i])            # udaan: rows b1, b2, b3
        j = quad_jet.update(ti)
        Tp = -v.load_mass * (X[i, :, 2] + np.array([0.0, 0.0, v.gravity]))
        m = Flat2State.compute_moment(j["x_ddot"], j["x_dddot"], j["x_ddddot"],
                                      mQ=v.quad_mass, J=J, Tp=Tp, dTp=-v.load_mass * X[i, :, 3],
                                      d2Tp=-v.load_mass * X[i, :, 4])
        for name in ("Omega", "dOmega"):   # (udaan's M adds Omega_u x J Omega_u: not -M)
            check(name, -np.asarray(m[name]), s[name][i])
        check("f_moment", m["f"], s["f"][i])
        # udaan's payload controller at the plan's exact state (zero tracking error): it
        # reads the setpoint and commands the plan's cable force (q . f R e3) q plus its
        # cable-rate damping k_d dq (udaan's TODO: it takes dq_d = 0)
        state = QuadrotorCsPayloadState()
        state.payload_position = s["xL"][i].copy()
        state.payload_velocity = s["vL"][i].copy()
        state.cable_attitude = S2(s["q"][i].copy())
        state.cable_angular_velocity = TS2(s["omega"][i].copy())
        thrust = ctrl.compute(ti, state) - ctrl._gain_cable.kd * state.dq()
        fRe3 = s["f"][i] * s["R"][i][:, 2]
        check("controller", thrust, np.dot(s["q"][i], fRe3) * s["q"][i])
    assert max(worst.values()) < 1e-9, worst


def test_drake_bspline(result):
    pytest.importorskip("pydrake")
    from pydrake.trajectories import BsplineTrajectory

    d = result.to_drake()
    assert isinstance(d, BsplineTrajectory)
    assert d.start_time() == 0.0 and d.end_time() == result.duration
    assert d.basis().order() == result.trajectory.degree + 1
    t = np.linspace(0.0, result.duration, 101)
    X, _ = result.trajectory.flat_derivatives(t)
    for k in range(7):
        vals = np.array([(d.value(ti) if k == 0 else d.EvalDerivative(ti, k)).ravel()
                         for ti in t])
        assert np.abs(vals - X[:, :, k]).max() < 1e-9 * max(1.0, np.abs(X[:, :, k]).max())
