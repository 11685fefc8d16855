"""Smoke test of the benchmark harness (benchmarks/): smallest sizes, no timing assertions."""

from __future__ import annotations

import json
import math

import pytest

from benchmarks.__main__ import main
from benchmarks.cases import scaling_mission, standard_cases
from benchmarks.run import (
    BenchOptions,
    loglog_slope,
    markdown_report,
    run_benchmarks,
    write_outputs,
)
from dynamics.errors import InvalidInputError


@pytest.fixture(scope="module")
def results():
    # the 8 s collocation limit lets rest_to_rest finish (~1 s) and usually stops scaling_2
    # (~10 s, 270 iterations), so the time-limit path is exercised too
    opts = BenchOptions(repeats=1, quick=True, cases=("rest_to_rest",), sizes=(2,),
                        sim_seconds=0.2, flatness_samples=200, colloc_time_limit=8.0)
    return run_benchmarks(opts)


def _finite_positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_figures_are_sane(results):
    assert _finite_positive(results["machine_ref_s"])
    rows = results["cases"] + results["scaling"]
    assert [r["name"] for r in rows] == ["rest_to_rest", "scaling_2"]
    for row in rows:
        for m in ("flat", "collocation"):
            f = row["methods"][m]
            if row["name"] == "scaling_2" and m == "collocation" and f["timed_out"]:
                assert f["successes"] == 0 and f["status"].startswith("Maximum_")
                assert _finite_positive(f["total_s"]) and _finite_positive(f["iterations"])
                continue
            assert f["runs"] == 1 and f["successes"] == 1, (row["name"], m, f["message"])
            for key in ("solve_s", "total_s", "cpu_s", "iterations", "duration_s"):
                assert _finite_positive(f[key]), (row["name"], m, key, f[key])
            assert f["setup_cold_s"] >= 0 and math.isfinite(f["setup_cold_s"])
            # both planners return trajectories that pass the same dense check
            assert 0.0 <= f["max_violation"] <= 1e-3
        ratios = row["ratio_collocation_over_flat"]
        assert _finite_positive(ratios["total_s"]) and _finite_positive(ratios["cpu_s"])
        if row["methods"]["collocation"]["successes"]:
            assert all(_finite_positive(v) for v in ratios.values()), ratios
    sim = results["simulation"]
    for k in ("cold", "warm"):
        assert sim[k]["status"] == "completed"
        assert _finite_positive(sim[k]["realtime_factor"])
    fl = results["flatness"]
    for k in ("vectorised_samples_per_s", "single_call_samples_per_s",
              "function_call_samples_per_s"):
        assert _finite_positive(fl[k])


def test_outputs_written(results, tmp_path):
    md, js = write_outputs(results, tmp_path / "out")
    text = open(md, encoding="utf-8").read()
    assert "| rest_to_rest | flat |" in text and "| rest_to_rest | collocation |" in text
    assert text == markdown_report(results)
    data = json.load(open(js, encoding="utf-8"))          # strict JSON: NaN written as null
    assert data["cases"][0]["name"] == "rest_to_rest"
    assert data["scaling_fit"]["flat_solve_s_slope"] is None   # one size: no slope


def test_loglog_slope():
    n = [2, 4, 8, 16]
    assert loglog_slope(n, [3.0 * x for x in n]) == pytest.approx(1.0)
    assert loglog_slope(n, [0.5 * x ** 2 for x in n]) == pytest.approx(2.0)
    assert math.isnan(loglog_slope([2, 4], [1.0, math.nan]))


def test_cases():
    assert [c.name for c in standard_cases()] == ["rest_to_rest", "waypoints_3d", "fixed_time",
                                                  "obstacle"]
    m = scaling_mission(8)
    assert len(m.waypoints) == 8 and m.objective.mode == "min_time"
    with pytest.raises(InvalidInputError, match="n_waypoints"):
        scaling_mission(1)


def test_bad_arguments_one_line(capsys):
    assert main(["--cases", "nope", "--out", "unused"]) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown benchmark case 'nope'" in err
    with pytest.raises(InvalidInputError, match="repeats"):
        BenchOptions(repeats=0)
