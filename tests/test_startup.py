"""What ``slung plan`` loads (issue 12: the whole command toward 0.5 s): no scipy on an
L-BFGS plan, and the numpy replacements of the scipy helpers it used."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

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


def test_repeated_rows_dm_is_the_sparse_dm_of_the_repeated_matrix():
    """planner.nlp_rows.repeated_rows_dm(A, r): the same structure and values, bit for bit,
    as sparse_dm(np.repeat(A, r, axis=0)) (the samples' chain-rule matrix of the NLP build),
    on a random sparse matrix, an all-zero one and a one-row one."""
    from planner.nlp_rows import repeated_rows_dm, sparse_dm

    rng = np.random.default_rng(1)
    A = rng.normal(size=(7, 11)) * (rng.uniform(size=(7, 11)) < 0.4)
    for M in (A, np.zeros((3, 4)), A[:1]):
        for reps in (1, 3):
            a, b = sparse_dm(np.repeat(M, reps, axis=0)), repeated_rows_dm(M, reps)
            assert a.sparsity() == b.sparsity()
            assert np.array_equal(np.array(a.nonzeros()), np.array(b.nonzeros()))


def _no_heavy_imports(code: str) -> None:
    """Run ``code`` in a fresh interpreter, then assert that it imported none of HEAVY."""
    code += ("\nimport sys\n"
             f"heavy = sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))\n"
             "assert not heavy, heavy\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr


def test_default_plan_imports_no_scipy(tmp_path):
    """``slung plan --example rest_to_rest`` (L-BFGS, the default) runs without importing
    scipy or any other heavy optional package."""
    out = tmp_path / "rr.csv"
    _no_heavy_imports("from slung import cli\n"
                      f"rc = cli.main(['plan', '--example', 'rest_to_rest', '-o', {str(out)!r}, "
                      "'-q'])\nassert rc == 0, rc")
    assert out.exists()


def test_exact_hessian_imports_no_scipy():
    """The exact-Hessian NLP of a multi-waypoint min_time plan (waypoints_3d's first
    strategy): built and its per-sample Hessian callback evaluated (planner.sample_hessian,
    RowSparse jets) without scipy (the whole plan takes ~30 s)."""
    _no_heavy_imports(
        "import numpy as np\n"
        "from planner import solve\n"
        "from planner.constraints import resolve_limits\n"
        "from planner.nlp import get_solver\n"
        "from planner.options import PlanOptions\n"
        "from slung.io.examples import load_example\n"
        "m = load_example('waypoints_3d')\n"
        "o = PlanOptions().resolved(m)\n"
        "prob = solve._Problem(m, o, resolve_limits(m, o), o.samples_per_span, 'exact')\n"
        "assert prob.structure.hessian == 'exact'\n"
        "sv, _ = get_solver(prob.structure, 0, 3, 1e-6)\n"
        "cb = sv.hess_cb\n"
        "H = cb(np.full(cb.size1_in(0), 0.1), np.ones(cb.size1_in(1)), 1.0,\n"
        "       np.ones(cb.size1_in(3)))\n"
        "assert H.nnz() > 0\n")


def _same_bits(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and np.array_equal(a, b) and np.array_equal(np.signbit(a),
                                                                          np.signbit(b))


def test_row_sparse_products_are_scipys_bits():
    """planner.sample_hessian.RowSparse @ X = segment_bases' scipy CSR @ X bit for bit (the
    jets of every Hessian evaluation), for one and several segments, 1-D and 2-D X, with
    +-0 entries in X (the sign of a zero sum is kept too)."""
    from planner.sample_hessian import RowSparse, segment_bases
    from planner.spline import basis_stack, clamped_uniform_knots

    rng = np.random.default_rng(5)
    for sizes in ([(16, 91)], [(16, 91), (12, 60), (20, 121)]):
        blocks = [basis_stack(clamped_uniform_knots(n, 7), 7, np.linspace(0, 1, N), 7)
                  for n, N in sizes]
        Bs, _ = segment_bases(blocks)
        R, Ry = RowSparse(blocks), RowSparse([B[:3] for B in blocks])
        Bys, _ = segment_bases([B[:3] for B in blocks])
        n = Bs.shape[1]
        assert R.shape == Bs.shape
        for trial in range(12):
            x = rng.normal(size=3 * n)
            x[rng.uniform(size=x.size) < 0.4] = (0.0, -0.0, 1.0)[trial % 3]
            P = x.reshape(n, 3, order="F")
            assert _same_bits(R @ P, Bs @ P)
            assert _same_bits(R @ x[:n], Bs @ x[:n])
            assert _same_bits(Ry @ x[:n], Bys @ x[:n])


def _env_without_threads():
    import os

    return {k: v for k, v in os.environ.items()
            if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}


def _output_with_threads(code: str, threads, timeout: float) -> str:
    """stdout of ``python -c code`` without the thread variables, ``OPENBLAS_NUM_THREADS``
    set to ``threads`` when given."""
    env = _env_without_threads()
    if threads:
        env["OPENBLAS_NUM_THREADS"] = threads
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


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
        assert _output_with_threads(code, user, 60) == expected


def test_library_plan_bytes_do_not_depend_on_blas_threads(tmp_path):
    """planner.api.plan from Python (no slung.cli, so numpy's BLAS starts on every core): the
    CSV bytes are those of a single-threaded process (planner.ipopt pins CasADi's OpenBLAS
    and, at plan(), numpy's; tests/test_cli.py checks the command line, which pins numpy's
    before it loads)."""
    import os

    if (os.cpu_count() or 1) < 2:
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


def test_library_plan_pins_numpy_blas_threads():
    """planner.api.plan (and plan_collocation) from Python run NumPy's BLAS on CasADi's
    thread count (planner.ipopt.pin_blas_threads): 1 by default, even when NumPy started with
    more, the user's ``OPENBLAS_NUM_THREADS`` when set. Without it the zig-zag of 32 waypoints
    planned 24.46 s on 2 threads and 18.20 s on 1 (planner.ipopt's docstring)."""
    code = ("from threadpoolctl import threadpool_info, threadpool_limits\n"
            "import numpy\n"
            "threadpool_limits(2, user_api='blas')\n"
            "def n():\n"
            "    return sorted({i['num_threads'] for i in threadpool_info()\n"
            "                   if i['user_api'] == 'blas'})\n"
            "before = n()\n"
            "from planner.api import plan; from slung.io.examples import load_example\n"
            "plan(load_example('rest_to_rest'))\n"
            "print(before, n())\n")
    for user, expected in ((None, "[2] [1]"), ("3", "[2] [3]")):
        assert _output_with_threads(code, user, 300) == expected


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
