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


# ------------------------------------------- converged collocation reference (issue 12) ----

from benchmarks import converged as cv  # noqa: E402
from benchmarks.converged_reference import main as converged_main  # noqa: E402


def test_stopping_rule_synthetic():
    # the documented rest_to_rest series (12, 24, 48, 96, 192): changes 11.5, 4.4, 0.87, 0.09 %
    assert cv.converged_level([2.035, 1.800, 1.721, 1.706, 1.7045]) == 4
    assert cv.converged_level([1.0, 1.0019]) == 1          # 0.19 % < 0.2 %
    assert cv.converged_level([1.0, 0.9981]) == 1          # decreasing the same
    assert cv.converged_level([1.0, 1.0021]) is None       # 0.21 %: not converged
    assert cv.converged_level([1.0, 0.9979]) is None
    assert cv.converged_level([1.0, 1.0 + 2 ** -9], rel_tol=2 ** -9) is None  # "<", exactly
    assert cv.converged_level([1.0, 1.1, 1.1005]) == 2      # the first qualifying pair
    assert cv.converged_level([math.nan, 1.0, 1.0001]) == 2  # a failed level never counts
    assert cv.converged_level([1.0, math.nan, 1.0]) is None
    assert cv.converged_level([3.0]) is None and cv.converged_level([]) is None
    assert cv.converged_level([1.0, 1.009], rel_tol=0.01) == 1
    with pytest.raises(InvalidInputError, match="rel_tol"):
        cv.converged_level([1.0, 1.0], rel_tol=0.0)


class _FakeResult:
    def __init__(self, duration):
        self.duration = duration
        self.stats = {"iterations": 7, "n_variables": 100}


def _fake_collocation(monkeypatch, durations):
    """plan_collocation returning ``durations[k]`` at level k; records the meshes asked for."""
    import planner.collocation as pc

    calls = []

    def fake(mission, options, plan_options=None, initial_guess=None):
        calls.append((options.intervals_per_segment, options.max_refinements, initial_guess))
        return _FakeResult(durations[len(calls) - 1])

    monkeypatch.setattr(pc, "plan_collocation", fake)
    monkeypatch.setattr(cv, "dense_violation", lambda res, mission: (0.0, "thrust_upper"))
    return calls


def test_converged_collocation_stops_at_first_small_change(monkeypatch):
    mission = scaling_mission(2)
    calls = _fake_collocation(monkeypatch, [2.0, 1.8, 1.72, 1.718, 1.7])
    out = cv.converged_collocation(mission, max_levels=5)
    assert [c[0] for c in calls] == [12, 24, 48, 96]       # stops at 1.72 -> 1.718 (0.12 %)
    assert all(c[1] == 0 for c in calls)                   # no refinement inside a level
    assert calls[0][2] is None and isinstance(calls[1][2], _FakeResult)   # warm start
    assert out["converged"] and out["duration_s"] == 1.718
    assert out["reference_intervals"] == 96 and out["change"] == pytest.approx(0.002 / 1.72)
    assert out["stop_reason"].startswith("converged")


def test_converged_collocation_reports_not_converged(monkeypatch):
    mission = scaling_mission(2)
    _fake_collocation(monkeypatch, [2.0, 1.8, 1.72])
    out = cv.converged_collocation(mission, max_levels=3)
    assert not out["converged"] and out["stop_reason"] == "level cap"
    assert out["duration_s"] == 1.72 and len(out["levels"]) == 3    # finest level reported
    _fake_collocation(monkeypatch, [1.0, 1.0])
    out = cv.converged_collocation(mission, start=200, max_levels=3)  # 200, 400 (largest)
    assert out["converged"] and out["reference_intervals"] == 400
    calls = _fake_collocation(monkeypatch, [2.0, 1.8, 1.72])
    out = cv.converged_collocation(mission, start=200, max_levels=3)  # 800 > 400: not asked
    assert [c[0] for c in calls] == [200, 400]
    assert not out["converged"] and out["stop_reason"].startswith("mesh cap")
    assert out["duration_s"] == 1.8


def test_mission_variants_rotor_rows():
    from planner.constraints import resolve_limits
    from planner.options import PlanOptions

    (l0, m0), (l1, m1) = cv.reference_missions(["zigzag_4"])
    assert (l0, l1) == ("zigzag_4/no rotors", "zigzag_4/rotors")
    assert not resolve_limits(m0, PlanOptions()).has_rotors
    assert resolve_limits(m1, PlanOptions()).has_rotors
    assert m1.limits.rotor_thrust_max == 3.0 and len(m1.waypoints) == 4
    (_, r0), (_, r1) = cv.reference_missions(["rest_to_rest"])
    assert not resolve_limits(r0, PlanOptions()).has_rotors
    assert resolve_limits(r1, PlanOptions()).has_rotors
    with pytest.raises(InvalidInputError, match="not min_time"):
        cv.reference_missions(["fixed_time"])


def test_flat_run_cpu_cap():
    r = cv.flat_run(scaling_mission(4), {}, cpu_cap=1e-6)
    assert r["status"] == "cpu cap" and math.isnan(r["duration_s"])
    assert r["cpu_s"] > 0


def test_converged_reference_smallest_case(tmp_path):
    # rest_to_rest without rotor rows, two mesh levels (12, 24: ~10 s CPU), default flat
    # method; the scaling series at 2 waypoints without collocation
    out = tmp_path / "conv"
    assert converged_main(["--missions", "rest_to_rest", "--rotors", "off", "--max-levels", "2",
                           "--methods", "flat_default", "--colloc-cap", "60", "--sizes", "2,4",
                           "--scaling-colloc-cap", "0", "--flat-cap", "60",
                           "--out", str(out)]) == 0
    data = json.load(open(out / "converged.json", encoding="utf-8"))
    (row,) = data["missions"]
    assert row["label"] == "rest_to_rest/no rotors" and row["rotor_rows"] is False
    col = row["collocation"]
    assert [lv["intervals_per_segment"] for lv in col["levels"]] == [12, 24]
    t12, t24 = (lv["duration_s"] for lv in col["levels"])
    assert t24 < t12 and abs(t24 - t12) / t12 > cv.REL_TOL     # documented: 2.035 -> 1.800
    assert col["converged"] is False and col["stop_reason"] == "level cap"
    assert col["duration_s"] == t24 and col["cpu_s"] >= sum(lv["cpu_s"] for lv in col["levels"])
    f = row["flat"]["flat_default"]
    assert f["status"] == "ok" and 0 <= f["max_violation"] <= 1e-3
    assert f["gap"] == pytest.approx((f["duration_s"] - t24) / t24)
    assert f["cpu_ratio"] == pytest.approx(col["cpu_s"] / f["cpu_s"])
    sc = data["scaling"]
    assert [r["n_waypoints"] for r in sc["rows"]] == [2, 4]
    assert all(r["collocation"]["status"] == "skipped" for r in sc["rows"])
    fit = sc["fit"]["flat_default"]
    assert fit["sizes"] == [2, 4] and fit["complete"] and math.isfinite(fit["slope"])
    t = [r["flat"]["flat_default"]["cpu_s"] for r in sc["rows"]]
    assert fit["slope"] == pytest.approx(math.log(t[1] / t[0]) / math.log(2))
    md = (out / "converged.md").read_text(encoding="utf-8")
    assert "NOT converged: level cap" in md and "| rest_to_rest | no | 24 | ok |" in md
    assert "- flat_default: " in md


def test_converged_reference_bad_arguments(capsys):
    assert converged_main(["--missions", "nope", "--out", "unused"]) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown mission 'nope'" in err
    assert converged_main(["--max-levels", "9", "--out", "unused"]) == 3


def test_merge_unites_runs(tmp_path):
    from benchmarks.converged_reference import merge

    def flat(status, cpu):
        return {"status": status, "cpu_s": cpu, "duration_s": 1.0, "cpu_cap_s": 100.0}

    env = {"environment": {"python": "3", "casadi": "3"}, "missions": []}
    runs = {
        "a": {**env, "scaling": {"colloc_cap_s": 60.0, "flat_cap_s": 100.0, "rows": [
            {"n_waypoints": 2, "flat": {"flat_default": flat("ok", 1.0)},
             "collocation": {"status": "ok", "cpu_s": 5.0, "duration_s": 0.9}},
            {"n_waypoints": 4, "flat": {"flat_default": flat("ok", 2.0)},
             "collocation": {"status": "Maximum_CpuTime_Exceeded", "cpu_s": 60.0,
                             "duration_s": None}}]}},
        "b": {**env, "scaling": {"colloc_cap_s": 0.001, "flat_cap_s": 100.0, "rows": [
            {"n_waypoints": 2, "flat": {"flat_free": flat("ok", 3.0)},
             "collocation": {"status": "skipped"}},
            {"n_waypoints": 4, "flat": {"flat_free": flat("cpu cap", 100.0)},
             "collocation": {"status": "skipped"}}]}},
        "c": {**env, "scaling": {"colloc_cap_s": 60.0, "rows": [   # a collocation re-run
            {"n_waypoints": 4, "flat": {}, "collocation": {"status": "ok", "cpu_s": 20.0,
                                                           "duration_s": 1.9}}]}},
    }
    for name, data in runs.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "converged.json").write_text(json.dumps(data), encoding="utf-8")
    out = merge([tmp_path / n for n in "abc"], str(tmp_path / "m"))
    rows = out["scaling"]["rows"]
    assert [r["n_waypoints"] for r in rows] == [2, 4]
    assert set(rows[1]["flat"]) == {"flat_default", "flat_free"}
    assert rows[1]["collocation"]["cpu_s"] == 20.0              # the later run that ran
    assert out["scaling"]["colloc_cap_s"] == 60.0                # not the run without it
    fit = out["scaling"]["fit"]
    assert fit["flat_default"]["slope"] == pytest.approx(1.0) and fit["flat_default"]["complete"]
    assert fit["flat_free"]["sizes"] == [2] and not fit["flat_free"]["complete"]
    assert fit["collocation"]["slope"] == pytest.approx(2.0)
    md = (tmp_path / "m" / "converged.md").read_text(encoding="utf-8")
    assert "| 4 | 1.0000 | 2.00 | cpu cap | 100.00 | 1.9000 | 20.0 |" in md


def test_sqp_alternatives_same_nlp():
    # benchmarks.sqp_alternatives (branch h-sqp): the captured NLP re-solved by Ipopt gives
    # the plan's duration, and sqpmethod + DAQP (measured: 81 iterations) the same optimum
    from benchmarks.converged import mission_variant
    from benchmarks.sqp_alternatives import capture, run
    from slung.io.examples import load_example

    r, rec = capture(mission_variant(load_example("rest_to_rest"), False))
    assert (rec["solver"].n_x, rec["solver"].n_g) == (67, 520)
    ip = run(rec, "ipopt/lbfgs")
    assert ip["status"] == "Solve_Succeeded" and ip["rel_diff"] == 0.0
    assert abs(ip["duration_s"] - r.duration) < 1e-6 and ip["dense_check"]
    sq = run(rec, "sqp/bfgs/daqp/default")
    assert sq["status"] == "Solve_Succeeded" and abs(sq["rel_diff"]) < 1e-4 and sq["dense_check"]


# ------------------------------------ free stage's sensitivity to its start (issue 12) ----


def test_free_stage_sensitivity_perturbs_only_the_free_start():
    """``eps = 0`` is the plain plan to the last bit; a perturbation reaches the free stage
    (another path) and nothing else (the fixed stage's iterations are the same)."""
    from benchmarks.free_stage_sensitivity import perturbed_plan
    from planner.api import PlanOptions, plan

    m = scaling_mission(4)
    ref = plan(m, PlanOptions())
    same = perturbed_plan(m, 0.0)
    assert same.duration == ref.duration
    assert same.stats["allocation_stages"] == ref.stats["allocation_stages"]
    moved = perturbed_plan(m, 1e-3)
    assert moved.stats["allocation_stages"][0] == ref.stats["allocation_stages"][0]
    assert moved.stats["allocation_stages"][1:] != ref.stats["allocation_stages"][1:]
    assert moved.stats["waypoint_miss_m"] < 1e-5


def test_free_stage_sensitivity_bad_arguments(capsys):
    from benchmarks.free_stage_sensitivity import main as sens_main

    for argv, what in ((["--waypoints", "2"], "--waypoints"), (["--eps", "x"], "--eps")):
        with pytest.raises(SystemExit) as e:
            sens_main(argv)
        assert e.value.code == 2 and what in capsys.readouterr().err


def test_passage_build_benchmark_compares_the_same_rows():
    """benchmarks.passage_build on the smallest zig-zag: both formulations built and timed,
    and they agree (the same polynomials in another summation order)."""
    from benchmarks.passage_build import measure

    r = measure(4)
    assert r["rows"] > 0 and r["waypoints"] == 4
    for key in ("expansion_s", "windows_cold_s", "windows_warm_s"):
        assert math.isfinite(r[key]) and r[key] >= 0
    assert all(_finite_positive(v) for v in r["jac_ms"] + r["hess_ms"])
    assert r["rel_diff"]["g"] == 0.0
    assert r["rel_diff"]["jac"] < 1e-12 and r["rel_diff"]["hess"] < 1e-12


def test_kkt_fill_benchmark_counts_the_waypoint_rows_and_solves_both():
    """benchmarks.kkt_fill on a small zig-zag: the dense waypoint rows span every control
    point of their axis, the span rows the d + 1 of their knot span (+ the time scale in the
    velocity rows), the span variant's KKT fill is the smaller, and both NLPs solve to the
    same optimum (the same rows)."""
    from benchmarks.kkt_fill import measure

    r = measure(6, solve=True)
    d, s = r["dense"], r["span"]
    assert d["n_x"] == s["n_x"] and d["n_g"] == s["n_g"]
    assert s["wp_row_nnz_max"] == 7 + 2 and d["wp_row_nnz_max"] >= (d["n_x"] - 1) // 3
    assert s["jac_nnz"] < d["jac_nnz"] and s["L_nnz"] < d["L_nnz"] and r["flops_ratio"] > 1
    assert d["status"] == s["status"] == "Solve_Succeeded"
    assert s["f"] == pytest.approx(d["f"], rel=1e-6)        # Ipopt's tol


def test_ensemble_summary_compares_cpu_wall_and_durations():
    """``benchmarks.ensemble_ab.summary``: per variant against the first, over the missions
    both planned: CPU and wall-time ratios (geometric means), shorter / longer plans."""
    from benchmarks.ensemble_ab import summary

    rows = [{"a": {"cpu_s": 2.0, "wall_s": 2.0, "duration_s": 4.0},
             "b": {"cpu_s": 4.0, "wall_s": 2.2, "duration_s": 3.8}},
            {"a": {"cpu_s": 1.0, "wall_s": 1.0, "duration_s": 2.0},
             "b": {"cpu_s": 1.0, "wall_s": 1.1, "duration_s": 2.0}},
            {"a": {"cpu_s": 1.0, "wall_s": 1.0, "duration_s": 2.0}, "b": {"error": "x"}}]
    a, b = summary(rows, ["a", "b"])
    assert a == "a: planned 3/3 (failed 0), median CPU 1.00 s"
    assert b.startswith("b: planned 2/3 (failed 1), median CPU 2.50 s; CPU / a: geometric "
                        "mean 1.41, median 1.50 (min 1.00, max 2.00); duration: 1 shorter, "
                        "0 longer (> 0.1 %), mean -2.50 %")
    assert b.endswith("; wall / a: geometric mean 1.10")
