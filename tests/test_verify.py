"""Closed-loop verification (slung.verify, ``slung verify``).

Tolerances:
- ``PLANNED_MAX_ERR`` = 5 cm: the brief's figure for planned missions with exact parameters
  (observed 1-4 mm; the residual is the zero-order hold of the input at 1 ms).
- ``MASS_ERR_BOUND`` = 0.2 m with a 20% load-mass error: the controller has no integral action,
  so the load sags by about ``0.2 m_L g / k_x = 74 mm`` at rest (k_x = 2.3 N/m), plus transient
  lag (observed 76-90 mm on rest_to_rest and obstacle); 0.2 m states "bounded" with margin.
"""

import json

import numpy as np
import pytest

from dynamics.errors import InvalidInputError
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory
from slung.io.trajectory_files import write_plan
from slung.verify import VerificationReport, VerifyOptions, verify, verify_file

PLANNED_MAX_ERR = 0.05
MASS_ERR_BOUND = 0.2
P = VehicleParams.reference()
CIRCLE = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.5, T0=4.0, duration=4.0)


@pytest.mark.parametrize("kw, match", [
    ({"load_mass_error": -1.0}, r"load_mass_error must be in \(-1"),
    ({"cable_length_error": 1.5}, r"cable_length_error must be in"),
    ({"dt": 0.1}, r"dt must be in"),
    ({"max_error": 0}, r"max_error must be in \(0"),
    ({"derivatives": "x"}, "nominal, computed, model"),
    ({"position_offset": [1, 2]}, "position_offset must be a distance"),
    ({"seed": -1}, "seed must be an integer"),
])
def test_options_validation(kw, match):
    with pytest.raises(InvalidInputError, match=match):
        VerifyOptions(**kw)


def test_verify_circle_exact_and_perturbed():
    rep = verify(CIRCLE, P, limits={"thrust_min": 0.5, "thrust_max": 12.0})
    assert isinstance(rep, VerificationReport) and rep.success and rep.status == "passed"
    m = rep.metrics
    assert m["load_error_max"] < 1e-3                # exact initial state, exact feedforward
    assert m["slack_time"] == 0 and m["saturation_time"] == 0 and m["events"] == 0
    assert m["min_tension"] > 0 and 5.0 < m["peak_thrust"] < 12.0
    assert "PASSED" in rep.to_text() and rep.sample(1.0)["full"].shape == (30,)
    # perturbed: position and attitude offsets with a settle time, 20% heavier load
    opts = VerifyOptions(position_offset=0.3, attitude_offset_deg=30.0, seed=4,
                         load_mass_error=0.2, settle_time=3.0, max_error=0.1)
    rep2 = verify(CIRCLE, P, opts)
    assert rep2.metrics["load_error_max"] > 0.29          # the offset is seen at t = 0
    assert rep2.metrics["load_error_max_settled"] < 0.1, rep2.to_text()
    again = verify(CIRCLE, P, opts)                       # deterministic
    assert again.metrics == rep2.metrics
    strict = verify(CIRCLE, P, opts.replace(max_error=1e-4))
    assert not strict.success and strict.status == "failed" and "max_error" in strict.message


@pytest.fixture(scope="module")
def planned():
    from planner.api import plan
    from slung.io.examples import load_example

    return {name: plan(load_example(name)) for name in ("rest_to_rest", "obstacle")}


@pytest.mark.parametrize("name", ["rest_to_rest", "obstacle"])
def test_planned_missions_tracked(planned, name):
    from slung.verify import verify_result

    r = planned[name]
    exact = verify_result(r)
    assert exact.success, exact.to_text()
    assert exact.metrics["load_error_max"] < PLANNED_MAX_ERR
    heavy = verify_result(r, VerifyOptions(load_mass_error=0.2))
    assert heavy.simulation.success
    assert heavy.metrics["load_error_max"] < MASS_ERR_BOUND, heavy.to_text()
    print(f"{name}: exact max {exact.metrics['load_error_max'] * 1e3:.2f} mm, +20% load mass "
          f"max {heavy.metrics['load_error_max'] * 1e3:.1f} mm")


def test_cli_verify(planned, tmp_path, capsys):
    from slung.cli import main

    csv = tmp_path / "r2r.csv"
    write_plan(planned["rest_to_rest"], str(csv))
    rep = verify_file(str(csv))
    assert rep.success and rep.metrics["load_error_max"] < PLANNED_MAX_ERR
    prefix = str(tmp_path / "fig")
    assert main(["verify", str(csv), "--plot", prefix]) == 0
    out = capsys.readouterr().out
    assert "verification PASSED" in out
    assert (tmp_path / "fig_errors.png").stat().st_size > 1000
    assert (tmp_path / "fig_paths.png").stat().st_size > 1000
    assert main(["verify", str(csv), "--load-mass-error", "0.2", "--max-error", "0.01"]) == 5
    assert "verification failed" in capsys.readouterr().err
    assert main(["verify", str(csv), "--load-mass-error", "-2"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "load_mass_error" in err
    # without the exact trajectory the rows are fitted (tests/test_verify_fit.py); rows
    # that no C^6 spline fits (here a yaw jumping 0.5 rad every row) cannot be verified:
    # invalid input, one line
    side = json.loads(csv.with_suffix(".json").read_text())
    del side["trajectory"]
    csv.with_suffix(".json").write_text(json.dumps(side))
    lines = csv.read_text().splitlines()
    col = lines[0].split(",").index("psi")
    rows = [lines[0]]
    for i, line in enumerate(lines[1:]):
        cells = line.split(",")
        cells[col] = repr(0.5 * (i % 2))
        rows.append(",".join(cells))
    csv.write_text("\n".join(rows) + "\n")
    assert main(["verify", str(csv)]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'trajectory'" in err


def test_report_metrics_consistent_with_simulation():
    rep = verify(CIRCLE, P, VerifyOptions(derivatives="nominal"))
    sim = rep.simulation
    assert rep.metrics["peak_thrust"] == pytest.approx(sim.inputs[:, 0].max())
    assert rep.metrics["load_error_final"] == pytest.approx(rep.load_error[-1])
    rms = np.sqrt(np.sum(np.diff(rep.t) * rep.load_error[:-1] ** 2) / rep.t[-1])
    assert rep.metrics["load_error_rms"] == pytest.approx(rms, rel=1e-12)
