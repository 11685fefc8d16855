"""Flying plans in MuJoCo (``slung verify --engine mujoco``, ``slung.verify.mujoco_engine``).

Tolerances:
- ``AGREE_TOL`` = 1 mm: largest ``|x_L^builtin - x_L^mujoco|`` on a benign plan with exact
  parameters. Observed 0.039 mm (rest_to_rest) and 0.002 mm (the circle) with the default cable
  ``solref = (0.002, 1)``; the residual is the MuJoCo cable's elasticity (a soft tendon limit,
  stretch ~ ``l |omega|^2 tau^2``: 29 um here), see ``slung.verify.compare``. With MuJoCo's
  own default ``solref = (0.02, 1)`` the same plan differs by 4.1 mm, which
  ``test_cable_stiffness_sets_the_residual`` checks (> 1 mm).
- ``PLANNED_MAX_ERR`` = 5 cm: the default verification tolerance (observed 1.1 mm).
"""

from __future__ import annotations

import json
import shutil
import sys

import mujoco
import numpy as np
import pytest

from dynamics.errors import InvalidInputError
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory
from slung import cli
from slung.verify import (
    MujocoOptions,
    VerifyOptions,
    compare_engines,
    compare_file,
    verify,
)
from slung.verify.closed_loop import sidecar_rotors
from slung.verify.mujoco_engine import MujocoVehicle
from slung.verify.mujoco_model import RotorModel, build_mjcf, rotor_model_from

AGREE_TOL = 1e-3
PLANNED_MAX_ERR = 0.05
P = VehicleParams.reference()
LIMITS = {"thrust_min": 0.5, "thrust_max": 12.0}
CIRCLE = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.5, T0=4.0, duration=1.5)
ROTORS = RotorModel(arm_length=0.17, torque_coefficient=0.016, layout="x", thrust_min=0.1,
                    thrust_max=3.0)


def run(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def planned(tmp_path_factory, example_plan):
    return example_plan("rest_to_rest", tmp_path_factory.mktemp("mujoco"))


@pytest.fixture(scope="module")
def comparison(planned):
    return compare_file(planned)


# ---------------------------------------------------------------------------- the model
@pytest.mark.parametrize("layout", ["x", "+"])
def test_rotor_actuators_match_the_spec_mixer(layout):
    """MuJoCo's wrench from four rotor commands is the spec's mixer A f (body frame)."""
    rot = RotorModel(arm_length=0.17, torque_coefficient=0.016, layout=layout)
    A = rot.mixer()
    assert np.allclose(A @ rot.inverse_mixer(), np.eye(4))
    assert np.allclose(A[1:, :] @ np.ones(4), 0.0)        # equal rotors: pure thrust
    m = mujoco.MjModel.from_xml_string(build_mjcf(P, MujocoOptions(), rotors=rot))
    d = mujoco.MjData(m)
    fi = np.array([1.0, 1.4, 0.7, 2.1])
    d.ctrl[:] = fi
    mujoco.mj_forward(m, d)
    # free joint: force in the world frame (R = I here), torque in the body frame
    assert np.allclose(d.qfrc_actuator[0:3], [0.0, 0.0, fi.sum()], atol=1e-12)
    assert np.allclose(d.qfrc_actuator[3:6], (A @ fi)[1:], atol=1e-12)
    assert np.allclose(d.qfrc_actuator[6:], 0.0)


def test_model_masses_inertia_cable_and_actuators():
    J = np.array([[2.3e-3, 1e-4, 0.0], [1e-4, 2.5e-3, 2e-5], [0.0, 2e-5, 4e-3]])
    veh = P.replace(inertia=J, load_mass=0.12, cable_length=0.8)
    m = mujoco.MjModel.from_xml_string(build_mjcf(veh, MujocoOptions(), timestep=1e-3,
                                                  thrust_range=(0.5, 12.0)))
    quad = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "quad")
    load = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "load")
    assert m.body_mass[quad] == pytest.approx(0.5) and m.body_mass[load] == pytest.approx(0.12)
    Rq = np.zeros(9)
    mujoco.mju_quat2Mat(Rq, m.body_iquat[quad])
    Rq = Rq.reshape(3, 3)
    assert np.allclose(Rq @ np.diag(m.body_inertia[quad]) @ Rq.T, J, atol=1e-12)
    assert m.opt.timestep == 1e-3 and np.allclose(m.opt.gravity, [0, 0, -9.81])
    assert m.tendon_limited[0] and np.allclose(m.tendon_range[0], [0.0, 0.8])
    assert np.allclose(m.tendon_solref_lim[0], MujocoOptions().cable_solref)
    assert m.nu == 4 and np.allclose(m.actuator_ctrlrange[0], [0.5, 12.0])
    assert np.allclose(m.actuator_gear[:, :6], np.hstack([np.zeros((4, 2)), np.eye(4)]))


def test_state_round_trip_and_hanging_tension():
    """full 30-state -> MuJoCo -> full 30-state; a hovering vehicle's cable holds m_L g."""
    veh = MujocoVehicle(P, MujocoOptions(), 1e-3, thrust_range=(0.5, 12.0))
    from dynamics.so3 import expm_so3
    from dynamics.state import full_from_taut, taut_state

    q = np.array([0.3, -0.2, -0.9])
    q /= np.linalg.norm(q)
    w = np.cross(q, [0.1, 0.4, 0.2])
    R = expm_so3(np.array([0.2, -0.1, 0.5]))
    full = full_from_taut(taut_state([1, 2, 3], [0.1, 0, -0.2], q, w, R, [0.3, -0.1, 0.2]),
                          P.cable_length)
    veh.set_state(full)
    assert np.allclose(veh.full_state(), full, atol=1e-12)
    assert veh.cable_length() == pytest.approx(P.cable_length, abs=1e-12)
    hang = full_from_taut(taut_state([0, 0, 0], [0, 0, 0], [0, 0, -1], [0, 0, 0], np.eye(3),
                                     [0, 0, 0]), P.cable_length)
    veh.set_state(hang, stretch=veh.stiffness["hover_stretch"])
    veh.actuate([P.hover_thrust, 0, 0, 0])
    for _ in range(50):
        mujoco.mj_step(veh.model, veh.data)
    mujoco.mj_forward(veh.model, veh.data)
    assert veh.tension() == pytest.approx(P.load_mass * P.gravity, rel=1e-3)
    assert np.linalg.norm(veh.full_state()[0:6]) < 1e-5          # the load stays put


def test_options_validation():
    with pytest.raises(InvalidInputError, match="engine must be one of builtin, mujoco"):
        VerifyOptions(engine="bullet")
    with pytest.raises(InvalidInputError, match="cable_solref"):
        MujocoOptions(cable_solref=(0.002, -1.0))
    with pytest.raises(InvalidInputError, match="cable_solimp"):
        MujocoOptions(cable_solimp=(0.9, 1.2, 0.001, 0.5, 2))
    with pytest.raises(InvalidInputError, match="RK4, Euler, implicitfast"):
        MujocoOptions(integrator="rk45")
    with pytest.raises(InvalidInputError, match="torque_coefficient is missing"):
        rotor_model_from({"arm_length": 0.17})
    with pytest.raises(InvalidInputError, match="rotor_layout must be one of x, \\+"):
        rotor_model_from({"arm_length": 0.17, "torque_coefficient": 0.01, "rotor_layout": "h"})
    assert rotor_model_from({"quad_mass": 0.5}) is None
    r = rotor_model_from({"arm_length": 0.2, "torque_coefficient": 0.01, "rotor_layout": "+"},
                         {"rotor_thrust_min": 0.1, "rotor_thrust_max": 3.0})
    assert (r.layout, r.thrust_min, r.thrust_max) == ("+", 0.1, 3.0)
    side = {"vehicle": {"arm_length": 0.17, "torque_coefficient": 0.016},
            "limits": {"thrust_min": 0.5, "thrust_max": 12.0, "rotor_thrust_max": 3.0}}
    assert sidecar_rotors(side) == RotorModel(0.17, 0.016, "x", 0.0, 3.0)


# ---------------------------------------------------------------------------- flights
def test_engines_agree_on_a_planned_example(comparison):
    """rest_to_rest with exact parameters: same verdict, same metrics, paths within 1 mm."""
    b, m = comparison.builtin, comparison.mujoco
    assert b.success and m.success and comparison.success
    assert comparison.load_path_max < AGREE_TOL, comparison.to_text()
    assert m.metrics["load_error_max"] < PLANNED_MAX_ERR
    assert abs(m.metrics["load_error_max"] - b.metrics["load_error_max"]) < AGREE_TOL
    assert set(m.metrics) == set(b.metrics)
    assert m.metrics["slack_time"] == 0 and m.metrics["saturation_time"] == 0
    # 0.02 N: the plan rides the rotor limits, where the MuJoCo cable's stretch (a spring of
    # ~1.8e4 N/m) shows in the tension transients (measured 0.015 N on rest_to_rest)
    assert m.metrics["min_tension"] == pytest.approx(b.metrics["min_tension"], abs=0.02)
    assert m.metrics["peak_thrust"] == pytest.approx(b.metrics["peak_thrust"], abs=0.05)
    assert m.stats["engine"] == "mujoco" and "MuJoCo" in m.to_text()
    assert np.array_equal(m.t, b.t)                               # same 1 kHz grid


def test_cable_stiffness_sets_the_residual(planned, comparison):
    """MuJoCo's default solref (20 ms) is a softer cable: the paths drift apart by mm."""
    soft = verify_mujoco(planned, MujocoOptions(cable_solref=(0.02, 1.0)))
    from slung.verify import load_path_difference

    d = load_path_difference(comparison.builtin.simulation, soft.simulation)["max"]
    assert 10 * comparison.load_path_max < d < 0.02, d
    assert soft.success


def verify_mujoco(path, mopts):
    from slung.verify import verify_file

    return verify_file(path, VerifyOptions(engine="mujoco", mujoco=mopts))


def test_perturbations_apply_the_same_way_in_both_engines():
    opts = VerifyOptions(load_mass_error=0.2, cable_length_error=0.1, position_offset=0.05,
                         attitude_offset_deg=10.0, max_error=0.2)
    cmp = compare_engines(CIRCLE, P, opts, limits=LIMITS)
    assert cmp.success and cmp.load_path_max < AGREE_TOL, cmp.to_text()
    assert cmp.mujoco.metrics["load_error_max"] > 0.05          # the offset is seen
    assert "load mass +20%, cable length +10%" in cmp.mujoco.to_text()


def test_rotor_actuators_fly_through_the_inverse_mixer():
    """Four rotors (exact parameters): the engines agree; a rotor range the plan cannot live
    with is clipped (counted as saturation) and fails."""
    cmp = compare_engines(CIRCLE, P, limits=LIMITS, rotors=ROTORS)
    assert cmp.success and cmp.load_path_max < AGREE_TOL, cmp.to_text()
    assert "4 rotors (x" in cmp.mujoco.to_text()
    assert cmp.mujoco.metrics["saturation_time"] == 0
    weak = RotorModel(0.17, 0.016, "x", thrust_min=0.1, thrust_max=1.3)  # hover needs 1.44 N
    rep = verify(CIRCLE, P, VerifyOptions(engine="mujoco"), limits=LIMITS, rotors=weak)
    assert not rep.success and rep.metrics["saturation_time"] > 1.0


# ---------------------------------------------------------------------------- CLI
def test_cli_mujoco_and_both(planned, capsys):
    rc, out, err = run(["verify", planned, "--engine", "mujoco"], capsys)
    assert rc == 0, err
    # the built-in examples carry the reference rotors: four rotor actuators
    assert "verification PASSED" in out and "MuJoCo" in out and "4 rotors (x" in out
    rc, out, err = run(["verify", planned, "--engine", "both", "--cable-solref", "0.002,1"],
                       capsys)
    assert rc == 0, err
    assert "[builtin] verification PASSED" in out and "[mujoco] verification PASSED" in out
    line = [ln for ln in out.splitlines() if ln.startswith("engines agree")][0]
    assert float(line.split("difference ")[1].split(" mm")[0]) < AGREE_TOL * 1e3


def test_cli_thrust_cut_fails_with_exit_5(planned, tmp_path, capsys):
    """The sidecar's thrust_max cut below the plan's peak (10.8 N): the actuator saturates."""
    csv = tmp_path / "cut.csv"
    shutil.copy(planned, csv)
    side = json.loads(planned.with_suffix(".json").read_text())
    side["limits"]["thrust_max"] = 7.0
    csv.with_suffix(".json").write_text(json.dumps(side))
    rc, out, err = run(["verify", csv, "--engine", "mujoco"], capsys)
    assert rc == 5
    assert "verification FAILED" in out and "peak 7 N" in out
    assert "slung: error: verification failed" in err


def test_cli_unavailable_engine_exits_3(planned, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mujoco", None)          # import mujoco -> ImportError
    rc, out, err = run(["verify", planned, "--engine", "mujoco"], capsys)
    assert rc == 3 and out == ""
    lines = [ln for ln in err.splitlines() if ln.startswith("slung: error: ")]
    assert len(lines) == 1 and "engine 'mujoco' is unavailable" in lines[0], err
    assert "Traceback" not in err
    rc, _, _ = run(["verify", planned, "--engine", "bullet"], capsys)
    assert rc == 2                                            # argparse choices
