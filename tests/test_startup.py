"""What ``slung plan`` loads (issue 12: the whole command toward 0.5 s): no scipy on an
L-BFGS plan, and the numpy replacements of the scipy helpers it used."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: Packages a default ``slung plan`` must not import (measured: scipy.interpolate and
#: scipy.sparse cost ~0.35 s of CPU there, before any solve).
HEAVY = ("scipy", "matplotlib", "dask", "mujoco")


def test_sparse_dm_keeps_the_structural_zeros():
    """planner.nlp._sparse: structural non-zeros exactly where A != 0 (-0.0 is a zero),
    values and column-major order as scipy's CSC, also for an all-zero matrix."""
    from planner.nlp import _sparse

    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 9)) * (rng.uniform(size=(6, 9)) < 0.4)
    A[0, 0] = -0.0
    for M in (A, np.zeros((3, 4)), A[:1]):
        dm = _sparse(M)
        assert dm.shape == M.shape
        rows, cols = dm.sparsity().get_triplet()
        assert sorted(zip(cols, rows)) == sorted(zip(*np.nonzero(M.T)))
        assert list(zip(cols, rows)) == sorted(zip(cols, rows))        # column-major
        assert np.array_equal(np.array(dm), M)


def test_default_plan_imports_no_scipy(tmp_path):
    """``slung plan --example rest_to_rest`` (L-BFGS, the default) runs without importing
    scipy or any other heavy optional package."""
    out = tmp_path / "rr.csv"
    code = ("import sys; from slung import cli; "
            f"rc = cli.main(['plan', '--example', 'rest_to_rest', '-o', {str(out)!r}, '-q']); "
            f"heavy = sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})); "
            "assert rc == 0, rc; assert not heavy, heavy")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert out.exists()


def _env_without_threads():
    import os

    return {k: v for k, v in os.environ.items()
            if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}


def test_cli_pins_numpy_blas_threads_before_numpy_loads():
    """slung.cli sets OPENBLAS_NUM_THREADS=1 before numpy is imported (numpy's OpenBLAS
    reads it when it loads), the variable planner.ipopt pins; a user's value is kept."""
    from planner.ipopt import BLAS_THREADS_ENV
    from slung.cli import BLAS_THREADS_ENV as CLI_VAR

    assert CLI_VAR == BLAS_THREADS_ENV
    code = ("import os, sys\n"
            "seen = []\n"
            "class Spy:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'numpy':\n"
            f"            seen.append(os.environ.get({BLAS_THREADS_ENV!r}))\n"
            "sys.meta_path.insert(0, Spy())\n"
            "import slung.cli\n"
            "print(seen[0])\n")
    for user, expected in ((None, "1"), ("3", "3")):
        env = _env_without_threads()
        if user:
            env[BLAS_THREADS_ENV] = user
        r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == expected


def test_library_plan_bytes_do_not_depend_on_blas_threads(tmp_path):
    """planner.api.plan from Python (no slung.cli, so numpy's BLAS keeps its threads): the
    CSV bytes are those of a single-threaded process (planner.ipopt pins CasADi's OpenBLAS;
    tests/test_cli.py checks the command line, which now pins numpy's too)."""
    import os

    if (os.cpu_count() or 1) < 2:
        import pytest

        pytest.skip("needs >= 2 cores for a multi-threaded BLAS")
    outs = []
    for name, threads in (("many", None), ("one", "1")):
        env = _env_without_threads()
        if threads:
            env["OPENBLAS_NUM_THREADS"] = threads
        out = tmp_path / f"{name}.csv"
        code = ("from planner.api import plan; from slung.io.examples import load_example; "
                "from slung.io.trajectory_files import write_plan; "
                f"write_plan(plan(load_example('rest_to_rest')), {str(out)!r})")
        r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]


def test_sweep_package_names_are_lazy():
    """slung.sweep resolves every public name on first use; ``slung plan`` imports
    slung.sweep.plans (plan_options) without the runner, statistics and reports."""
    import slung.sweep as sweep

    assert sorted(sweep._LAZY) == sorted(sweep.__all__)
    for name in sweep.__all__:
        assert getattr(sweep, name) is not None
    code = ("import sys; import slung.sweep.plans; "
            "loaded = sorted(m for m in sys.modules if m.startswith('slung.sweep.')); "
            "assert loaded == ['slung.sweep.plans'], loaded")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
