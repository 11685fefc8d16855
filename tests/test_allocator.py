"""planner.allocator: glibc's thresholds set once, the same plans with and without them, and a
bad SLUNG_MALLOC is a one-line error."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _glibc() -> bool:
    import ctypes

    try:
        getattr(ctypes.CDLL("libc.so.6"), "gnu_get_libc_version")  # noqa: B009
    except (OSError, AttributeError):
        return False
    return sys.platform.startswith("linux")


def _child(label: str, mode: str) -> dict:
    env = dict(os.environ, SLUNG_MALLOC=mode)
    r = subprocess.run([sys.executable, "-m", "benchmarks.allocator", "--child", label],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_same_plan_with_and_without_the_thresholds():
    """zigzag of 4 waypoints (exact Hessian, MUMPS workspace freed and reused every
    iteration): identical control points with SLUNG_MALLOC=on and off, and the thresholds
    are set only with ``on`` (on glibc)."""
    on, off = _child("zigzag_4/n", "on"), _child("zigzag_4/n", "off")
    assert on["sha256"] == off["sha256"]
    assert on["iterations"] == off["iterations"]
    assert off["tuned"] is False
    assert on["tuned"] is _glibc()


def test_tune_allocator_once_per_process(monkeypatch):
    from planner import allocator

    monkeypatch.setattr(allocator, "_state", {})
    monkeypatch.setenv(allocator.MALLOC_ENV, "off")
    assert allocator.tune_allocator() is False
    monkeypatch.setenv(allocator.MALLOC_ENV, "on")
    assert allocator.tune_allocator() is False          # decided once, by the first call
    monkeypatch.setattr(allocator, "_state", {})
    assert allocator.tune_allocator() is _glibc()


def test_bad_mode_is_a_one_line_error(monkeypatch, tmp_path):
    from dynamics.errors import InvalidInputError
    from planner import allocator

    monkeypatch.setattr(allocator, "_state", {})
    monkeypatch.setenv(allocator.MALLOC_ENV, "sometimes")
    with pytest.raises(InvalidInputError, match="SLUNG_MALLOC must be one of on, off"):
        allocator.tune_allocator()
    out = tmp_path / "rr.csv"
    env = dict(os.environ, SLUNG_MALLOC="sometimes")
    r = subprocess.run([sys.executable, "-m", "slung.cli", "plan", "--example", "rest_to_rest",
                        "-o", str(out), "-q"], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "SLUNG_MALLOC must be one of on, off" in lines[0], r.stderr
    assert not out.exists()


_HEAP_PROBE = """
import ctypes, json
import numpy as np
from planner.allocator import tune_allocator

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
tuned = tune_allocator()
a = np.ones(50 * 2**20 // 8)          # 50 MiB, like MUMPS' workspace on 16 waypoints
mapped = libc.mallinfo2().hblkhd
del a
print(json.dumps({"tuned": tuned, "mapped_mib": mapped / 2**20,
                  "free_heap_mib": libc.mallinfo2().fordblks / 2**20}))
"""


@pytest.mark.skipif(not _glibc(), reason="glibc's mallinfo2")
def test_a_large_block_is_reused_from_the_heap():
    """With the thresholds a 50 MiB block comes from the heap and stays there when freed
    (reused by the next factorisation); without them glibc maps it and unmaps it on free."""
    res = {}
    for mode in ("on", "off"):
        r = subprocess.run([sys.executable, "-c", _HEAP_PROBE], cwd=REPO,
                           env=dict(os.environ, SLUNG_MALLOC=mode), capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        res[mode] = json.loads(r.stdout)
    assert res["on"]["tuned"] and res["on"]["mapped_mib"] < 1.0
    assert res["on"]["free_heap_mib"] >= 50.0
    assert not res["off"]["tuned"] and res["off"]["mapped_mib"] >= 50.0
    assert res["off"]["free_heap_mib"] < 50.0
