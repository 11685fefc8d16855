"""Verification of trajectory CSVs whose sidecar has no exact spline (other tools, collocation)."""

import json

import numpy as np
import pytest

from planner.trajectory import FlatTrajectory
from slung.cli import main
from slung.io.trajectory_files import read_trajectory_files


@pytest.fixture(scope="module")
def flat_csv(tmp_path_factory, example_plan):
    return example_plan("rest_to_rest", tmp_path_factory.mktemp("fit"), "r")


def test_fit_reproduces_an_exact_spline(flat_csv):
    """A flat plan's own CSV rows determine its spline: the fit matches it closely.

    Tolerances: positions to 1e-5 m (measured 1.5e-6 m: the small snap penalty of the fit
    pulls it off the data by that much; 1e-5 m is 5000x below the 5 cm tracking tolerance)
    and accelerations to 1e-2 m/s^2 (the highest derivatives are less determined by 10 ms
    rows, so only low orders are held tight).
    """
    tf = read_trajectory_files(flat_csv)
    s = tf.samples
    fit, misfit = FlatTrajectory.fit_samples(s["t"], s["xL"], s["vL"], s["aL"], s["psi"])
    exact = FlatTrajectory.from_dict(tf.sidecar["trajectory"])
    assert misfit < 1e-5
    t = np.linspace(0, exact.duration, 501)
    a, _ = fit.flat_derivatives(t)
    b, _ = exact.flat_derivatives(t)
    assert np.max(np.abs(a[:, :, 0] - b[:, :, 0])) < 1e-5
    assert np.max(np.abs(a[:, :, 2] - b[:, :, 2])) < 1e-2


def test_verify_without_spline_uses_the_fit(flat_csv, tmp_path, capsys):
    csv = tmp_path / "nospline.csv"
    csv.write_bytes(flat_csv.read_bytes())
    side = json.loads(flat_csv.with_suffix(".json").read_text())
    del side["trajectory"]
    csv.with_suffix(".json").write_text(json.dumps(side))
    assert main(["verify", str(csv)]) == 0
    err = capsys.readouterr().err
    assert "no exact spline" in err and "misfit" in err


def test_verify_a_collocation_plan(tmp_path, capsys):
    """A collocation plan (no exact spline) is verified through the C^6 fit of its rows.

    Without the rotor model: with rotor limits the collocation optimum is bang-bang in the
    rotor thrusts, whose kinks no C^6 fit reproduces (the fitted plan asks for rotor thrusts
    of +-20 N, measured), so such plans are verified from the flat planner's exact spline.
    """
    from slung.io.examples import example_text

    mission = tmp_path / "r2r.toml"
    mission.write_text("\n".join(line for line in example_text("rest_to_rest").splitlines()
                                 if not line.startswith(("arm_length", "rotor_", "torque_"))))
    out = tmp_path / "c.csv"
    assert main(["plan", str(mission), "--method", "collocation", "-o", str(out),
                 "--quiet"]) == 0
    assert json.loads(out.with_suffix(".json").read_text())["solver"]["method"] == "collocation"
    assert main(["verify", str(out)]) == 0
    assert "verification PASSED" in capsys.readouterr().out


def test_time_varying_yaw_is_fitted_and_a_jumping_one_is_refused():
    """A smooth time-varying yaw (a collocation plan's, with rotor limits) is fitted on the
    load's knots within YAW_FIT_TOLERANCE; a yaw that jumps cannot be, and says so."""
    from planner.trajectory import YAW_FIT_TOLERANCE

    t = np.linspace(0, 1, 100)
    z = np.zeros((100, 3))
    psi = 0.3 * np.sin(2 * np.pi * t)
    traj, _ = FlatTrajectory.fit_samples(t, z, z, z, psi)
    fitted = traj.flat_derivatives(t)[1][:, 0]
    assert np.max(np.abs(fitted - psi)) <= YAW_FIT_TOLERANCE
    assert FlatTrajectory.from_dict(traj.to_dict()).to_dict() == traj.to_dict()
    with pytest.raises(ValueError, match="cannot rebuild the yaw"):
        FlatTrajectory.fit_samples(t, z, z, z, np.where(t < 0.5, 0.0, 1.0))
