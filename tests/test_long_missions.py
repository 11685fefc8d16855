"""Long missions (issue 14): cost follows the spline, not the duration; bounded memory.

- a fixed duration whose CSV would be unreasonably large is refused BEFORE solving, in one
  line that tells the user to set ``[planner] sample_dt`` (exit 3 from the CLI, no files);
- the CSV is written chunk by chunk with the same bytes as one evaluation of all rows;
- the dense check, chunked and through de Boor's algorithm, finds the margins of the exact
  one-shot evaluation;
- a 600 s mission is planned and written with a peak RSS independent of its 60,001 rows.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from benchmarks.long_missions import long_mission_dict
from dynamics.errors import InvalidInputError
from planner.api import plan
from planner.constraints import check_samples, dense_check, resolve_limits
from planner.options import PlanOptions
from slung.cli import main
from slung.io.csv_format import _csv_text, _layout
from slung.io.mission_toml import mission_from_dict
from slung.io.trajectory_files import write_plan

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def result_60s():
    return plan(mission_from_dict(long_mission_dict(60.0), name="long60"))


def test_huge_csv_refused_before_solving():
    m = mission_from_dict(long_mission_dict(100_000.0), name="day")
    t0 = time.process_time()
    with pytest.raises(InvalidInputError) as info:
        plan(m)
    assert time.process_time() - t0 < 1.0            # nothing was built or solved
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("day: ")
    assert "10,000,001 CSV rows" in msg and "[planner] sample_dt" in msg
    # a coarser step is accepted (not solved here: the check alone)
    from planner.api import _check_grid_size
    _check_grid_size(m, PlanOptions(sample_dt=0.1, dense_dt=0.005))
    with pytest.raises(InvalidInputError, match="dense_dt"):
        _check_grid_size(m, PlanOptions(sample_dt=0.1))   # 2 ms dense check: 5e7 points


def test_huge_csv_cli_exit_3_without_files(tmp_path, capsys):
    d = long_mission_dict(100_000.0)
    lines = ["[vehicle]"] + [f"{k} = {v!r}".replace("'", '"') for k, v in d["vehicle"].items()]
    lines += ["[limits]"] + [f"{k} = {v!r}" for k, v in d["limits"].items()]
    lines += ["[objective]", 'mode = "fixed_time"', "duration = 100000.0"]
    for w in d["waypoints"]:
        lines += ["[[waypoints]]", f"position = {w['position']!r}"]
    (tmp_path / "day.toml").write_text("\n".join(lines) + "\n")
    rc = main(["plan", str(tmp_path / "day.toml"), "-o", str(tmp_path / "day.csv"), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and len(err) == 1 and "sample_dt" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["day.toml"]


def test_chunked_csv_has_the_bytes_of_one_evaluation(result_60s, tmp_path):
    r = result_60s
    t = r.sample_times()
    assert t.size == 6001 > 4096                     # two chunks
    write_plan(r, tmp_path / "l.csv")
    one_shot = _csv_text(_layout(r.sample(t)))       # all rows in one evaluation
    assert (tmp_path / "l.csv").read_text() == one_shot
    s = r.samples()
    assert all(np.array_equal(s[k], v) for k, v in r.sample(t).items())


def test_chunked_dense_check_matches_one_shot(result_60s):
    r = result_60s
    from dynamics.flatness import FlatnessMap

    lim = resolve_limits(r.mission, r.options)
    fmap = FlatnessMap(r.mission.vehicle)
    t = np.linspace(0.0, r.duration, int(np.ceil(r.duration / 0.002)) + 1)
    exact = check_samples(fmap.at(r.trajectory, t), lim)
    chunked = dense_check(fmap, r.trajectory, lim, 0.002, chunk=1000)
    assert exact.keys() == chunked.keys()
    for k in exact:
        assert abs(exact[k][0] - chunked[k][0]) < 1e-9 and exact[k][1] == chunked[k][1], k


@pytest.mark.slow
def test_600s_mission_memory_does_not_follow_the_rows(tmp_path):
    """60,001 rows (73 MB of CSV); the old code peaked at 1.16 GB, now ~170 MB (of which
    ~150 MB is the interpreter with casadi, numpy, scipy)."""
    if not os.path.exists("/proc/self/status"):
        pytest.skip("needs Linux /proc (VmHWM)")
    # VmHWM: the peak RSS of this process image (ru_maxrss would include the forking
    # pytest process's size: Linux carries it over fork + exec)
    code = ("from benchmarks.long_missions import _one; "
            f"_one(600.0, {str(tmp_path / 'l.csv')!r}); "
            "print([ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0])")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=600, env=dict(os.environ, PYTHONPATH=ROOT))
    assert out.returncode == 0, out.stderr[-2000:]
    peak_mb = int(out.stdout.split()[-2]) / 1024
    assert peak_mb < 400, peak_mb
