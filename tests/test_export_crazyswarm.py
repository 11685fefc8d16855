"""``slung export --format crazyswarm`` and :mod:`slung.io.crazyswarm` (issue 17).

The written pieces are evaluated independently (numpy's polynomial module on the CSV read
back with ``np.loadtxt``) against the rows of the plan's own CSV; cflib (the Crazyflie
Python library) packs them as it would upload them.
"""

from __future__ import annotations

import json
import math
import shutil
import struct

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from dynamics.flatness import FlatnessMap
from planner.spline import yaw_profile
from planner.trajectory import FlatTrajectory
from slung import cli
from slung.io import crazyswarm as cs
from slung.io import piecewise as pw
from slung.io.trajectory_files import read_trajectory_files

HEADER = ("Duration," + ",".join(f"{a}^{k}" for a in ("x", "y", "z", "yaw") for k in range(8)))


def run(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def plan(tmp_path_factory, example_plan):
    """The aggressive example, planned once: (csv path, TrajectoryFile, FlatTrajectory)."""
    csv = example_plan("aggressive", tmp_path_factory.mktemp("plan"))
    tf = read_trajectory_files(csv)
    return csv, tf, FlatTrajectory.from_dict(tf.sidecar["trajectory"])


def read_pieces(path):
    with open(path, encoding="utf-8") as fh:
        header = fh.readline().strip()
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    assert header == HEADER and rows.shape[1] == 33
    return rows


def evaluate(rows, t, deriv=0):
    """Independent piecewise evaluation: (N, 4) x, y, z, yaw at global times t."""
    dur = rows[:, 0]
    ends = np.cumsum(dur)
    idx = np.clip(np.searchsorted(ends, t, side="left"), 0, len(dur) - 1)
    loc = t - (ends - dur)[idx]
    out = np.empty((t.size, 4))
    for j in range(4):
        for i in np.unique(idx):
            m = idx == i
            c = rows[i, 1 + 8 * j:9 + 8 * j]
            out[m, j] = P.polyval(loc[m], P.polyder(c, deriv) if deriv else c)
    return out


def path_size(x):
    return float(np.linalg.norm(np.ptp(x, axis=0)))


# ---------------------------------------------------------------------------
# load body: exact
# ---------------------------------------------------------------------------

def test_load_export_is_exact(plan, tmp_path, capsys):
    csv, tf, traj = plan
    out = tmp_path / "traj.csv"
    rc, stdout, err = run(["export", csv, "--format", "crazyswarm", "-o", out], capsys)
    assert rc == 0, err
    assert err == ""                                  # 31 pieces fit: no warning
    rows = read_pieces(out)
    spans = np.unique(traj.knots).size - 1
    assert rows.shape[0] == spans == 31               # one piece per knot span
    assert math.isclose(rows[:, 0].sum(), tf.duration, rel_tol=1e-12)
    s = tf.samples
    got = evaluate(rows, s["t"])
    err_xL = np.max(np.linalg.norm(got[:, :3] - s["xL"], axis=1))
    assert err_xL <= 1e-9 * path_size(s["xL"])
    assert np.max(np.abs(got[:, 3] - s["psi"])) <= 1e-12
    # derivatives are the plan's too (exact polynomials): velocity and acceleration
    assert np.max(np.abs(evaluate(rows, s["t"], 1)[:, :3] - s["vL"])) <= 1e-8
    assert np.max(np.abs(evaluate(rows, s["t"], 2)[:, :3] - s["aL"])) <= 1e-7
    assert "pieces       31 over" in stdout and "4092 bytes" in stdout
    assert "exact" in stdout and "float32" in stdout


def test_load_export_python_api(plan):
    csv, tf, traj = plan
    res = cs.export_crazyswarm(csv)
    assert res.body == "load" and res.exact_position and res.exact_yaw_pieces == 31
    assert res.n_pieces == 31 and res.bytes == 31 * 132 == 4092 and res.fits_memory
    assert res.max_pieces == 31 and res.parts[0].n_pieces == 31 and not res.split
    assert res.max_error <= 1e-12 <= res.tolerance
    assert res.max_error <= res.max_error_float32 <= 1e-5    # float32 coefficient rounding
    assert res.max_error_firmware <= 1e-4
    with pytest.raises(AttributeError):
        res.body = "quadrotor"                                # frozen
    # the same pieces from the trajectory object itself
    res2 = cs.export_crazyswarm(traj)
    np.testing.assert_array_equal(res2.coefficients, res.coefficients)


def test_float32_rounded_pieces_stay_within_tolerance(plan, tmp_path):
    csv, tf, _ = plan
    for body, ref in (("load", "xL"), ("quadrotor", "xQ")):
        res = cs.export_crazyswarm(csv, body=body)
        rows32 = res.rows().astype(np.float32).astype(float)  # what the firmware holds
        got = evaluate(rows32, tf.samples["t"])
        err = np.max(np.linalg.norm(got[:, :3] - tf.samples[ref], axis=1))
        assert err <= res.tolerance
        assert res.max_error_float32 <= res.tolerance


# ---------------------------------------------------------------------------
# quadrotor body: fitted, C^3 joins
# ---------------------------------------------------------------------------

def test_quadrotor_export_within_tolerance(plan, tmp_path, capsys):
    csv, tf, traj = plan
    out = tmp_path / "quad.csv"
    rc, stdout, err = run(["export", csv, "--format", "crazyswarm", "--body", "quadrotor",
                           "-o", out], capsys)
    assert rc == 0, err
    rows = read_pieces(out)
    got = evaluate(rows, tf.samples["t"])
    err_xQ = np.max(np.linalg.norm(got[:, :3] - tf.samples["xQ"], axis=1))
    assert err_xQ <= 1e-3
    assert "max error" in stdout and "fitted" in stdout
    # a tighter tolerance refines (more pieces) and is met on the CSV rows
    res = cs.export_crazyswarm(csv, body="quadrotor", tolerance=1e-6)
    assert res.n_pieces > rows.shape[0]
    got = evaluate(res.rows(), tf.samples["t"])
    assert np.max(np.linalg.norm(got[:, :3] - tf.samples["xQ"], axis=1)) <= 1e-6
    assert res.max_error_float32 <= 1e-6
    # continuous up to the 3rd derivative at every join
    r = res.rows()
    for k in range(4):
        ends = [P.polyval(r[i, 0], P.polyder(r[i, 1 + 8 * j:9 + 8 * j], k))
                for i in range(len(r) - 1) for j in range(3)]
        starts = [P.polyval(0.0, P.polyder(r[i + 1, 1 + 8 * j:9 + 8 * j], k))
                  for i in range(len(r) - 1) for j in range(3)]
        scale = max(1.0, float(np.max(np.abs(ends))))
        assert np.max(np.abs(np.subtract(ends, starts))) <= 1e-9 * scale, k


def test_quadrotor_jets_match_the_flatness_map(plan):
    _, tf, traj = plan
    t = np.linspace(0.05, traj.duration - 0.05, 40)
    J = pw.quadrotor_jets(traj, tf.vehicle, t / traj.duration)
    fm = FlatnessMap(tf.vehicle)
    ref = fm.at(traj, t)
    for k, key in enumerate(("xQ", "vQ", "aQ")):
        np.testing.assert_allclose(J[:, :, k], ref[key], atol=1e-10)
    h = 1e-5
    jerk = (fm.at(traj, t + h)["aQ"] - fm.at(traj, t - h)["aQ"]) / (2 * h)
    np.testing.assert_allclose(J[:, :, 3], jerk, atol=1e-6 * np.max(np.abs(J[:, :, 3])))


# ---------------------------------------------------------------------------
# yaw, timescale, memory and split
# ---------------------------------------------------------------------------

def test_time_varying_yaw(plan):
    _, tf, traj = plan
    d = traj.to_dict()
    d["yaw_values"] = [0.0, 1.0, -0.5, 2.0, 2.0]       # breaks are not on knots
    yt = FlatTrajectory.from_dict(d)
    t = np.linspace(0.0, yt.duration, 2001)
    psi = yaw_profile(yt.yaw_breaks, yt.yaw_values, t / yt.duration)[:, 0]
    res = cs.export_crazyswarm(yt)
    assert res.n_pieces == 31 and 0 < res.exact_yaw_pieces < 31   # 3 pieces fitted
    got = evaluate(res.rows(), t)
    assert np.max(np.abs(got[:, 3] - psi)) <= res.tolerance
    assert res.max_yaw_error_float32 <= res.tolerance
    tight = cs.export_crazyswarm(yt, tolerance=1e-6)              # split at the breaks
    assert tight.exact_yaw_pieces == tight.n_pieces == 34
    assert np.max(np.abs(evaluate(tight.rows(), t)[:, 3] - psi)) <= 1e-9
    q = cs.export_crazyswarm(yt, body="quadrotor", vehicle=tf.vehicle)
    assert np.max(np.abs(evaluate(q.rows(), t)[:, 3] - psi)) <= q.tolerance


def test_timescale_stretches_like_the_firmware(plan, tmp_path, capsys):
    csv, tf, _ = plan
    base = cs.export_crazyswarm(csv)
    out = tmp_path / "slow.csv"
    rc, stdout, err = run(["export", csv, "--format", "crazyswarm", "--timescale", "2",
                           "-o", out], capsys)
    assert rc == 0, err
    rows = read_pieces(out)
    np.testing.assert_allclose(rows[:, 0], 2 * base.durations, rtol=1e-15)
    # coefficient k divided by 2^k: firmware poly4d_stretchtime
    k = np.tile(np.arange(8.0), 4)
    np.testing.assert_allclose(rows[:, 1:], base.rows()[:, 1:] / 2.0 ** k, rtol=1e-15)
    t = tf.samples["t"]
    got = evaluate(rows, 2 * t)                                  # same path, half the speed
    assert np.max(np.linalg.norm(got[:, :3] - tf.samples["xL"], axis=1)) <= 1e-9
    assert "timescale 2" in stdout


def test_over_memory_warns_and_split_parts_join(plan, tmp_path, capsys):
    csv, tf, _ = plan
    out = tmp_path / "t.csv"
    rc, stdout, err = run(["export", csv, "--format", "crazyswarm", "--memory", "1320",
                           "-o", out], capsys)
    assert rc == 0
    warnings = [ln for ln in err.splitlines() if ln.startswith("slung: warning: ")]
    assert len(warnings) == 1 and "4092 bytes" in warnings[0] and "--split" in warnings[0]
    full = read_pieces(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]

    rc, stdout, err = run(["export", csv, "--format", "crazyswarm", "--memory", "1320",
                           "--split", "-o", out], capsys)
    assert rc == 0 and err == ""
    names = [f"t_part{i}.csv" for i in (1, 2, 3, 4)]              # 31 pieces, 10 per part
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["t.csv"] + names)
    parts = [read_pieces(tmp_path / n) for n in names]
    assert [len(p) for p in parts] == [8, 8, 8, 7]
    assert all(len(p) * 132 <= 1320 for p in parts)
    np.testing.assert_array_equal(np.vstack(parts), full)
    start = 0.0
    for i, p in enumerate(parts):
        assert f"t_part{i + 1}.csv: start {start:.4f} s" in stdout
        start += p[:, 0].sum()
    for a, b in zip(parts[:-1], parts[1:]):                       # C^6 across the cut
        for k in range(7):
            for j in range(3):
                ca, cb = a[-1, 1 + 8 * j:9 + 8 * j], b[0, 1 + 8 * j:9 + 8 * j]
                end = P.polyval(a[-1, 0], P.polyder(ca, k))
                begin = P.polyval(0.0, P.polyder(cb, k))
                assert abs(end - begin) <= 1e-9 * max(1.0, abs(end)), (k, j)
    # the Python API reports the same parts
    res = cs.export_crazyswarm(csv, split=True, memory_bytes=1320)
    assert [p.n_pieces for p in res.parts] == [8, 8, 8, 7] and res.split


# ---------------------------------------------------------------------------
# cflib: the pieces as the Crazyflie Python library uploads them
# ---------------------------------------------------------------------------

def test_cflib_packs_the_pieces(plan):
    mem = pytest.importorskip("cflib.crazyflie.mem")
    csv, _, _ = plan
    res = cs.export_crazyswarm(csv, body="quadrotor")
    rows = res.rows()
    Poly4D = mem.Poly4D
    pieces = [Poly4D(float(r[0]), *(Poly4D.Poly([float(v) for v in r[1 + 8 * j:9 + 8 * j]])
                                     for j in range(4))) for r in rows]

    class Handler:                                  # stands in for the radio link
        def write(self, mem_element, addr, data, flush_queue=False):
            self.data = bytes(data)

    handler = Handler()
    traj_mem = mem.TrajectoryMemory(id=1, type=mem.MemoryElement.TYPE_TRAJ, size=4096,
                                    mem_handler=handler)
    traj_mem.trajectory = pieces
    n_bytes = traj_mem.write_data(lambda *a: None)
    assert n_bytes == len(handler.data) == res.bytes == 132 * res.n_pieces <= 4096
    assert all(len(p.pack()) == cs.BYTES_PER_PIECE for p in pieces)
    # unpacked: x, y, z, yaw coefficients then the duration, all float32-rounded
    vals = np.array(struct.unpack(f"<{33 * res.n_pieces}f", handler.data)).reshape(-1, 33)
    expect = np.concatenate([rows[:, 1:], rows[:, :1]], axis=1).astype(np.float32)
    np.testing.assert_array_equal(vals, expect.astype(float))


# ---------------------------------------------------------------------------
# errors: one line, exit 3 (bad values) or 2 (bad command line), nothing written
# ---------------------------------------------------------------------------

@pytest.fixture
def plan_copy(plan, tmp_path):
    csv, _, _ = plan
    d = tmp_path / "in"
    d.mkdir()
    shutil.copy(csv, d / "p.csv")
    shutil.copy(csv.with_suffix(".json"), d / "p.json")
    return d / "p.csv"


def _no_trajectory(p):
    j = p.with_suffix(".json")
    side = json.loads(j.read_text())
    del side["trajectory"]
    j.write_text(json.dumps(side))


def _bad_json(p):
    p.with_suffix(".json").write_text("{not json")


@pytest.mark.parametrize("extra,prepare,fragment", [
    ([], _no_trajectory, "no exact 'trajectory'"),
    ([], _bad_json, "malformed sidecar JSON"),
    ([], lambda p: p.unlink(), "not found"),
    (["--tolerance", "0"], None, "tolerance must be finite and > 0"),
    (["--tolerance", "nan"], None, "tolerance must be finite and > 0"),
    (["--timescale", "-1"], None, "timescale must be finite and > 0"),
    (["--memory", "100"], None, "memory must be an integer >= 132"),
    (["--tolerance", "1e-12"], None, "cannot reach tolerance"),
])
def test_bad_inputs_exit_3_and_write_nothing(plan_copy, tmp_path, capsys, extra, prepare,
                                             fragment):
    if prepare is not None:
        prepare(plan_copy)
    before = sorted(p.name for p in plan_copy.parent.iterdir())
    out = tmp_path / "out" / "traj.csv"
    out.parent.mkdir()
    rc, stdout, err = run(["export", plan_copy, "--format", "crazyswarm", "-o", out, *extra],
                          capsys)
    lines = [ln for ln in err.splitlines() if ln.startswith("slung: error: ")]
    assert rc == 3 and len(lines) == 1 and fragment in lines[0], err
    assert "Traceback" not in err and stdout == ""
    assert list(out.parent.iterdir()) == []
    assert sorted(p.name for p in plan_copy.parent.iterdir()) == before


@pytest.mark.parametrize("output,fragment", [
    ("traj.txt", "must end in .csv"),
    ("missing/traj.csv", "does not exist"),
    ("p.csv", "would overwrite the plan"),
])
def test_bad_output_exit_3(plan_copy, capsys, output, fragment):
    before = {p.name: p.read_bytes() for p in plan_copy.parent.iterdir()}
    rc, _, err = run(["export", plan_copy, "--format", "crazyswarm",
                      "-o", plan_copy.parent / output], capsys)
    assert rc == 3 and fragment in err and err.count("slung: error: ") == 1
    assert {p.name: p.read_bytes() for p in plan_copy.parent.iterdir()} == before


@pytest.mark.parametrize("argv,fragment", [
    (["--format", "bogus"], "invalid choice: 'bogus'"),
    ([], "the following arguments are required: --format"),
    (["--format", "crazyswarm", "--body", "tail"], "invalid choice: 'tail'"),
])
def test_usage_errors_exit_2(plan_copy, tmp_path, capsys, argv, fragment):
    rc, _, err = run(["export", plan_copy, "-o", tmp_path / "x.csv", *argv], capsys)
    assert rc == 2 and fragment in err
    assert not (tmp_path / "x.csv").exists()


def test_registered_and_documented(capsys):
    rc, out, _ = run(["--help"], capsys)
    assert rc == 0 and "export" in out
    from slung.cli import export
    assert "crazyswarm" in export.FORMATS and callable(export.FORMATS["crazyswarm"][1])
