"""Fixtures shared by the test modules.

``example_plan(name, directory, stem=None)`` plans a built-in example with ``slung plan`` once
per session (planning is the costly part: the aggressive example takes tens of seconds with
its rotor model) and copies its ``.csv`` + ``.json`` into ``directory``, so that every module
can change its own copy without touching the others'.
"""

from __future__ import annotations

import pathlib
import shutil

import pytest

from dynamics.params import VehicleParams


@pytest.fixture(scope="session")
def reference_vehicle() -> VehicleParams:
    """The paper authors' vehicle (m_Q = 0.5 kg, m_L = 0.087 kg, l = 1 m)."""
    return VehicleParams.reference()


@pytest.fixture(scope="session")
def example_plan(tmp_path_factory):
    """``example_plan(name, directory, stem=None) -> path of the copied CSV``."""
    from slung import cli

    master = tmp_path_factory.mktemp("example_plans")
    planned: dict[str, pathlib.Path] = {}

    def get(name: str, directory, stem: str | None = None) -> pathlib.Path:
        if name not in planned:
            csv = master / f"{name}.csv"
            assert cli.main(["plan", "--example", name, "-o", str(csv), "--quiet"]) == 0
            planned[name] = csv
        src = planned[name]
        dst = pathlib.Path(directory) / f"{stem or name}.csv"
        shutil.copyfile(src, dst)
        shutil.copyfile(src.with_suffix(".json"), dst.with_suffix(".json"))
        return dst

    return get


@pytest.fixture
def vm_sample_functions(monkeypatch):
    """The flat NLPs built with the per-sample Functions in CasADi's VM (``SLUNG_NATIVE=off``):
    for tests that differentiate the whole NLP (compiled Functions carry no derivatives).
    The solver caches are emptied before and after, so no other test sees these solvers."""
    from dynamics.native import NATIVE_ENV
    from planner import nlp, sample_functions, segnlp

    def clear():
        sample_functions._compiled.cache_clear()
        nlp._SOLVERS.clear()
        segnlp._SOLVERS.clear()

    clear()
    monkeypatch.setenv(NATIVE_ENV, "off")
    yield
    monkeypatch.delenv(NATIVE_ENV)
    clear()

