"""PlanOptions.free_stage_start: how the solves with free passage times start, and "both"
(planner.mintime._both_starts: the free stage and polish solved from the convexified and
from the exact start, the shorter plan kept, the first stage solved once)."""

from __future__ import annotations

import pytest

from benchmarks.ensemble_ab import random_zigzag
from dynamics.errors import InvalidInputError
from planner.api import PlanOptions, plan
from planner.both_starts import _usable_cpus
from planner.mintime import BOTH_STARTS_TIE


def test_free_stage_start_lists_its_values():
    with pytest.raises(InvalidInputError,
                       match="free_stage_start must be one of convex, exact, both, got 'Both'"):
        PlanOptions(free_stage_start="Both")


@pytest.fixture(scope="module")
def three_plans():
    """A random 4-waypoint mission whose exact start ends 7e-6 shorter than the convexified
    one (measured: 2.297723 vs 2.297739 s), planned with each of the three settings."""
    m = random_zigzag(4, 2)
    return {start: plan(m, PlanOptions(free_stage_start=start))
            for start in ("convex", "exact", "both")}


def test_both_keeps_the_shorter_start_with_the_first_stage_solved_once(three_plans):
    convex, exact, both = (three_plans[k] for k in ("convex", "exact", "both"))
    # the two starts are different solves (a shared flag would make them equal) ...
    assert exact.duration < convex.duration * (1.0 - BOTH_STARTS_TIE)
    cands = both.stats["free_stage_candidates"]
    assert cands["convex"] == (convex.duration, convex.stats["iterations"])
    # ... and "both" continues from the convexified solve's first stage: its exact start is
    # the "exact" plan bit for bit, without the first stage's iterations
    first_its = exact.stats["allocation_stages"][0]
    assert first_its[0] == "fixed"
    assert cands["exact"] == (exact.duration, exact.stats["iterations"] - first_its[2])
    assert both.stats["free_stage_start"] == "exact"
    assert both.duration == exact.duration
    assert (both.trajectory.control_points == exact.trajectory.control_points).all()
    assert both.stats["allocation_stages"] == exact.stats["allocation_stages"][1:]
    assert both.stats["iterations"] == (convex.stats["iterations"]
                                        + exact.stats["iterations"] - first_its[2])
    assert both.stats["allocation"] == "free" and both.success


def test_the_exact_start_in_a_child_process_is_the_one_solved_here(three_plans, monkeypatch):
    """With 2+ CPUs "both" runs the exact start in a child process (``python -m
    planner.both_starts``) beside the convexified one; when the child cannot run (here: a
    Python that exits at once) it is solved in this process instead, and the plan is the
    same bit for bit (the child receives the first stage's optimum as it is)."""
    import sys

    par = three_plans["both"]
    assert par.stats["free_stage_parallel"] == (_usable_cpus() >= 2)
    assert "free_stage_parallel_error" not in par.stats
    monkeypatch.setattr(sys, "executable", "/bin/false")
    seq = plan(random_zigzag(4, 2), PlanOptions(free_stage_start="both"))
    if _usable_cpus() >= 2:
        assert seq.stats["free_stage_parallel_error"] == "the child process exited with 1"
    assert not seq.stats["free_stage_parallel"]
    assert seq.duration == par.duration
    assert (seq.trajectory.control_points == par.trajectory.control_points).all()
    assert seq.stats["free_stage_candidates"] == par.stats["free_stage_candidates"]
