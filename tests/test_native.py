"""Compiled per-sample Functions (dynamics.native, planner.sample_functions).

The claim that matters: a compiled Function gives the *same bits* as CasADi's VM, so a plan
does not depend on whether a C compiler was found. Checked on the limit rows, their Jacobian
and the per-sample Hessian (the Functions the NLP evaluates), with and without the rotor rows
and the joint yaw, at random jets; then on a whole plan. The cache, the policy switch and the
failure paths (no compiler, compile error) are checked on a small Function in a temporary
cache folder.
"""

from __future__ import annotations

import shutil
import warnings

import casadi as ca
import numpy as np
import pytest

from dynamics import native
from dynamics.errors import InvalidInputError
from dynamics.native import NativeUnavailableError, compile_native, native_mode

HAVE_CC = native._compiler() is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler on this machine")

ROTOR_ROWS = (("thrust", 1), ("tension", 1), ("tilt", 1), ("cable_angle", 1), ("rotor", 4))
PLAIN_ROWS = (("thrust", 1), ("tension", 1), ("tilt", 1), ("cable_angle", 1),
              ("obstacle", 2))


@pytest.fixture
def tmp_cache(tmp_path, monkeypatch):
    """An empty cache folder and an empty in-process table, for this test only."""
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(native, "_LOADED", {})
    monkeypatch.setattr(native, "_WARNED", set())
    return tmp_path


def _small(k: float = 2.0) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("slung_test_fn", [x], [ca.sin(x) * x[0] ** k + ca.sqrt(x[1])])


def _random_inputs(fn: ca.Function, rng, n: int):
    """``n`` samples of every input of ``fn``, O(1) and positive where the map needs it
    (vehicle masses, lengths, the time scale), side by side (``fn.map(n)``'s inputs)."""
    args = []
    for i in range(fn.n_in()):
        shape = (fn.size1_in(i), fn.size2_in(i) * n)
        name = fn.name_in(i)
        if name in ("p", "lp", "c"):
            args.append(rng.uniform(0.3, 1.5, shape))
        else:
            args.append(rng.normal(0.0, 1.0, shape))
    return args


@needs_cc
@pytest.mark.parametrize("rows,yaw", [(ROTOR_ROWS, True), (ROTOR_ROWS, False),
                                      (PLAIN_ROWS, False)])
def test_compiled_sample_functions_are_bit_identical(rows, yaw):
    from planner.sample_functions import point_hessian_sx, point_sx

    fns = [*point_sx(rows, yaw), point_hessian_sx(rows, yaw)]
    compiled = [nf.function for nf in compile_native(fns)]
    rng = np.random.default_rng(7)
    n = 400
    for src, ext in zip(fns, compiled, strict=True):
        assert ext is not src and ext.n_out() == src.n_out()
        args = _random_inputs(src, rng, n)
        want = src.map(n, "serial")(*args)
        got = ext.map(n, "serial")(*args)
        want = want if isinstance(want, (list, tuple)) else [want]
        got = got if isinstance(got, (list, tuple)) else [got]
        for a, b in zip(want, got, strict=True):
            a, b = np.array(a), np.array(b)
            assert np.isfinite(a).mean() > 0.9, "inputs must exercise the map, not NaN it"
            assert np.array_equal(a, b, equal_nan=True), (
                f"{src.name()}: compiled differs from the VM by "
                f"{np.nanmax(np.abs(a - b)):.3e}")


@needs_cc
def test_cache_compiles_once_and_reloads_from_disk(tmp_cache):
    fn = _small()
    (first,) = compile_native([fn])
    assert first.compile_s > 0 and first.path.exists()
    assert first.path.parent.parent == tmp_cache
    assert not [p for p in first.path.parent.iterdir() if p.suffix != ".so"]   # no temp files
    (again,) = compile_native([fn])
    assert again is first                                   # this process: no reload
    native._LOADED.clear()
    (disk,) = compile_native([fn])                          # a later process: from disk
    assert disk.compile_s == 0.0 and disk.path == first.path
    x = [0.3, 0.7, -1.2]
    assert np.array_equal(np.array(disk.function(x)), np.array(fn(x)))
    (other,) = compile_native([_small(3.0)])                # another Function, another file
    assert other.path != first.path


def test_mode_off_and_bad_mode(monkeypatch, tmp_cache):
    fn = _small()
    monkeypatch.setenv(native.NATIVE_ENV, "off")
    assert native.native([fn]) == [fn]
    assert not any(tmp_cache.iterdir())
    monkeypatch.setenv(native.NATIVE_ENV, "fast")
    with pytest.raises(InvalidInputError, match="SLUNG_NATIVE must be one of auto, off, require"):
        native_mode()


def test_no_compiler_falls_back_with_one_warning(monkeypatch, tmp_cache):
    fn = _small()
    monkeypatch.setenv("CC", "/nonexistent/slung-cc")
    monkeypatch.setenv(native.NATIVE_ENV, "auto")
    with pytest.warns(RuntimeWarning, match="in the VM"):
        assert native.native([fn]) == [fn]
    with warnings.catch_warnings():
        warnings.simplefilter("error")                      # the same reason warns once
        assert native.native([fn]) == [fn]
    with pytest.raises(NativeUnavailableError, match="cannot compile"):
        native.native([fn], mode="require")


@pytest.mark.skipif(shutil.which("false") is None, reason="needs the 'false' program")
def test_compile_error_is_reported_and_leaves_no_files(monkeypatch, tmp_cache):
    monkeypatch.setenv("CC", shutil.which("false"))
    with pytest.raises(NativeUnavailableError, match="compiler exited with 1"):
        compile_native([_small()])
    assert not [p for p in tmp_cache.rglob("*") if p.is_file()]


@needs_cc
def test_plan_is_the_same_with_and_without_compiling(monkeypatch):
    """The whole rest_to_rest plan (rotor rows, joint yaw): same duration and control points
    to the last bit in the VM and compiled."""
    from planner import nlp, plan, sample_functions
    from slung.io.examples import load_example

    mission = load_example("rest_to_rest")
    out = {}
    for mode in ("off", "require"):
        monkeypatch.setenv(native.NATIVE_ENV, mode)
        sample_functions._compiled.cache_clear()
        nlp._SOLVERS.clear()
        r = plan(mission)
        assert r.success
        assert r.stats["sample_functions"] == ("vm" if mode == "off" else "compiled")
        out[mode] = (r.duration, np.asarray(r.trajectory.control_points))
    sample_functions._compiled.cache_clear()
    nlp._SOLVERS.clear()
    assert out["off"][0] == out["require"][0]
    assert np.array_equal(out["off"][1], out["require"][1])
