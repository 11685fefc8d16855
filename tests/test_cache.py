"""The solver caches are bounded (planner.cache): least recently used evicted, and freed."""

from __future__ import annotations

import gc
import weakref

import pytest

from benchmarks.cases import scaling_mission
from planner import nlp, nlp_rows
from planner.api import plan
from planner.cache import LRUCache
from planner.options import PlanOptions


def test_lru_cache_evicts_the_least_recently_used():
    c = LRUCache(2)
    c.put("a", 1)
    c.put("b", 2)
    assert c.hit("a") == 1               # "a" is now the most recent: "b" goes first
    c.put("c", 3)
    assert list(c) == ["a", "c"] and c.hit("b") is None
    c.put("a", 4)                        # replacing a key evicts nothing
    assert c == {"c": 3, "a": 4}


def test_plans_with_a_small_solver_cache_are_the_same_and_free_their_solvers(monkeypatch):
    """With room for 1 solver (the 4-waypoint zig-zag builds 2: the fixed and the free
    passage times' structures) the plan is the same as with the cache's default room, and
    the evicted solver is freed (measured before the bound: ~40 MB per solver, a process
    planning 8 random 8-waypoint missions grew 190 -> 554 MB)."""
    m = scaling_mission(4)
    ref = plan(m, PlanOptions())
    monkeypatch.setattr(nlp._SOLVERS, "size", 1)
    monkeypatch.setattr(nlp_rows._LINEAR, "size", 1)
    nlp._SOLVERS.clear()
    nlp_rows._LINEAR.clear()             # (entries of earlier tests are evicted on a put only)
    built = []
    real = nlp._build

    def tracked(*args, **kw):
        sv = real(*args, **kw)
        built.append(weakref.ref(sv))
        return sv

    monkeypatch.setattr(nlp, "_build", tracked)
    res = plan(m, PlanOptions())
    assert len(built) == 2 and len(nlp._SOLVERS) == 1 and len(nlp_rows._LINEAR) <= 1
    assert res.duration == pytest.approx(ref.duration, rel=1e-12)
    gc.collect()
    alive = [r for r in built if r() is not None]
    assert len(alive) == 1
    nlp._SOLVERS.clear()
