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
