"""The automatic spline options of one-segment ``min_time`` moves (PlanOptions.resolved)."""

from __future__ import annotations

import pytest

from dynamics.errors import InvalidInputError
from planner.api import PlanOptions, plan
from planner.mission import mission_from_dict, mission_to_dict
from planner.options import ONE_SEGMENT_DEFAULTS, ONE_SEGMENT_ROTOR_SAMPLES, SPLINE_DEFAULTS
from slung.io.examples import load_example


def _variant(name="rest_to_rest", rotors=True, **changes):
    d = mission_to_dict(load_example(name))
    d.pop("name", None)
    if not rotors:
        d["limits"].pop("rotor_thrust_min", None)
        d["limits"].pop("rotor_thrust_max", None)
    d.update(changes)
    return mission_from_dict(d, name=f"{name}_variant")


def _spline(o):
    return (o.ctrl_per_segment, o.samples_per_span, o.smoothness_weight)


def test_the_rule_picks_the_one_segment_values_only_for_one_segment_moves():
    auto = PlanOptions()
    assert _spline(auto) == (None, None, None)
    one = (ONE_SEGMENT_DEFAULTS["ctrl_per_segment"], SPLINE_DEFAULTS["samples_per_span"],
           ONE_SEGMENT_DEFAULTS["smoothness_weight"])
    general = (SPLINE_DEFAULTS["ctrl_per_segment"], SPLINE_DEFAULTS["samples_per_span"],
               SPLINE_DEFAULTS["smoothness_weight"])
    assert one != general
    assert _spline(auto.resolved(_variant(rotors=False))) == one
    assert _spline(auto.resolved(_variant())) == (one[0], ONE_SEGMENT_ROTOR_SAMPLES, one[2])
    # not one-segment moves: 3+ waypoints, an obstacle, a fixed duration, a goal time
    for m in (load_example("waypoints_3d"), load_example("obstacle"),
              load_example("fixed_time")):
        assert _spline(auto.resolved(m)) == general, m.name
    d = mission_to_dict(load_example("rest_to_rest"))
    d["waypoints"][-1]["time"] = 3.0
    assert _spline(auto.resolved(mission_from_dict(d))) == general


def test_values_the_user_sets_are_kept_and_still_validated():
    m = _variant()
    o = PlanOptions(ctrl_per_segment=6, smoothness_weight=1e-2).resolved(m)
    assert _spline(o) == (6, ONE_SEGMENT_ROTOR_SAMPLES, 1e-2)
    assert PlanOptions(samples_per_span=8).resolved(m).samples_per_span == 8
    r = PlanOptions().resolved(m)
    assert r.resolved(m) is r                       # idempotent
    for bad in ({"ctrl_per_segment": 0}, {"samples_per_span": 1},
                {"smoothness_weight": -1.0}, {"ctrl_per_segment": 2.5}):
        with pytest.raises(InvalidInputError):
            PlanOptions(**bad)


def test_one_segment_defaults_plan_a_shorter_rest_to_rest_move():
    """Without rotor rows (0.2-0.5 s per plan): the automatic values beat the general ones
    (measured 1.8017 -> 1.7377 s) and the result carries the values used."""
    m = _variant(rotors=False)
    general = plan(m, PlanOptions(**SPLINE_DEFAULTS))
    auto = plan(m)
    assert auto.options.ctrl_per_segment == ONE_SEGMENT_DEFAULTS["ctrl_per_segment"]
    assert auto.options.smoothness_weight == ONE_SEGMENT_DEFAULTS["smoothness_weight"]
    assert auto.stats["strategy"] == f"lbfgs/ctrl{ONE_SEGMENT_DEFAULTS['ctrl_per_segment']}"
    assert auto.duration < general.duration * 0.98
    assert min(auto.stats["dense_check_margins"].values()) >= -auto.options.check_tol


def test_the_one_segment_benchmark_runs_a_move():
    from benchmarks.one_segment import GOALS, moves, run_move

    [(label, m)] = moves(["x1/n"])
    assert label == "x1/n" and tuple(m.waypoints[-1].position) == GOALS["x1"]
    assert m.limits.rotor_thrust_max is None
    r = run_move(m, {})
    assert r["status"] == "ok" and r["cpu_s"] > 0
    assert r["spline"] == (ONE_SEGMENT_DEFAULTS["ctrl_per_segment"],
                           SPLINE_DEFAULTS["samples_per_span"],
                           ONE_SEGMENT_DEFAULTS["smoothness_weight"])
