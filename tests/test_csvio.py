"""Trajectory CSV + sidecar JSON I/O (planner/csvio.py): round trip, validation, atomicity."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from dynamics.errors import InvalidInputError, TrajectoryFileError
from dynamics.flatness import FlatnessMap
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory
from slung.io import trajectory_files as csvio
from slung.io.trajectory_files import (
    CSV_COLUMNS,
    EXTENSION_ORDER,
    TrajectoryFile,
    read_trajectory_files,
    write_trajectory_files,
)

# The spec's column list, typed out independently of the implementation.
SPEC_HEADER = (
    "t,xL_x,xL_y,xL_z,vL_x,vL_y,vL_z,aL_x,aL_y,aL_z,xQ_x,xQ_y,xQ_z,vQ_x,vQ_y,vQ_z,"
    "q_x,q_y,q_z,omega_x,omega_y,omega_z,R_11,R_12,R_13,R_21,R_22,R_23,R_31,R_32,R_33,"
    "Omega_x,Omega_y,Omega_z,f,M_x,M_y,M_z,tension,psi"
)

DURATION = 2.0


@pytest.fixture(scope="module")
def vehicle():
    return VehicleParams.reference()


@pytest.fixture(scope="module")
def samples(vehicle):
    """Exact flatness-map samples of the paper's circle (eq. 46) on a uniform grid."""
    ref = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.0, T0=4.0, duration=DURATION)
    t = np.linspace(0.0, DURATION, 201)
    return FlatnessMap(vehicle).at(ref, t)


@pytest.fixture(scope="module")
def sidecar(vehicle):
    return {"vehicle": vehicle.to_dict(),
            "limits": {"thrust_min": 0.5, "thrust_max": 12.0, "tension_min": 0.0},
            "duration": DURATION,
            "solver": {"status": "analytic", "success": True, "iterations": 0,
                       "solve_time_s": 0.0, "objective": DURATION}}


def spec_only(samples):
    return {k: samples[k] for k, _ in csvio.SPEC_FIELDS}


def test_columns_match_spec():
    assert ",".join(CSV_COLUMNS) == SPEC_HEADER
    assert len(CSV_COLUMNS) == 40


def test_round_trip_exact(tmp_path, samples, sidecar):
    csv_path, json_path = write_trajectory_files(tmp_path / "out.csv", samples, sidecar)
    assert json_path == str(tmp_path / "out.json")
    header = open(csv_path, encoding="utf-8").readline().rstrip("\n")
    assert header.startswith(SPEC_HEADER + ",")
    traj = read_trajectory_files(csv_path)
    assert isinstance(traj, TrajectoryFile)
    assert set(traj.samples) == set(samples)
    for key, value in samples.items():
        got = traj.samples[key]
        assert got.shape == np.asarray(value).shape, key
        np.testing.assert_array_equal(got, value, err_msg=key)  # bit-exact: repr floats
    assert traj.sidecar == sidecar
    assert traj.duration == DURATION and traj.vehicle == VehicleParams.reference()
    assert traj.json_path == json_path
    with pytest.raises(ValueError):
        traj.samples["t"][0] = 1.0  # read-only
    with pytest.raises(AttributeError):
        traj.path = "x"  # frozen


def test_extension_columns_order(tmp_path, samples, sidecar):
    s = spec_only(samples)
    n = len(s["t"])
    s["zeta"] = np.arange(n, dtype=float)            # unknown scalar: after known ones
    s["dOmega"] = samples["dOmega"]
    s["jL"] = np.ones((n, 3))
    s["aQ"] = samples["aQ"]
    s["Kmat"] = np.tile(np.eye(3), (n, 1, 1))        # unknown matrix, sorted before 'zeta'
    write_trajectory_files(tmp_path / "ext.csv", s, sidecar)
    header = open(tmp_path / "ext.csv", encoding="utf-8").readline().strip().split(",")
    tail = header[len(CSV_COLUMNS):]
    assert tail == (["jL_x", "jL_y", "jL_z", "aQ_x", "aQ_y", "aQ_z",
                     "dOmega_x", "dOmega_y", "dOmega_z"]
                    + [f"Kmat_{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)] + ["zeta"])
    assert EXTENSION_ORDER.index("jL") < EXTENSION_ORDER.index("aQ")
    back = read_trajectory_files(tmp_path / "ext.csv").samples
    np.testing.assert_array_equal(back["Kmat"], s["Kmat"])
    assert back["zeta"].shape == (n,) and back["jL"].shape == (n, 3)


def test_deterministic_bytes(tmp_path, samples, sidecar):
    write_trajectory_files(tmp_path / "a.csv", samples, sidecar)
    write_trajectory_files(tmp_path / "b.csv", dict(reversed(list(samples.items()))), sidecar)
    a1 = (tmp_path / "a.csv").read_bytes()
    write_trajectory_files(tmp_path / "a.csv", samples, sidecar)  # overwrite in place
    assert (tmp_path / "a.csv").read_bytes() == a1 == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert b"\r" not in a1 and a1.endswith(b"\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "a.json", "b.csv", "b.json"]


def test_ten_significant_digits_is_accepted(tmp_path, samples, sidecar):
    """The spec allows writers with >= 10 significant digits: the reader must accept them."""
    write_trajectory_files(tmp_path / "x.csv", samples, sidecar)
    lines = (tmp_path / "x.csv").read_text().splitlines()
    rounded = [lines[0]] + [",".join(f"{float(c):.10g}" for c in ln.split(",")) for ln in lines[1:]]
    (tmp_path / "x.csv").write_text("\n".join(rounded) + "\n")
    traj = read_trajectory_files(tmp_path / "x.csv")
    np.testing.assert_allclose(traj.samples["xL"], samples["xL"], rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------
# broken files
# ---------------------------------------------------------------------------

def _write_valid(tmp_path, samples, sidecar):
    write_trajectory_files(tmp_path / "t.csv", spec_only(samples), sidecar)
    return (tmp_path / "t.csv").read_text().splitlines(), json.loads(
        (tmp_path / "t.json").read_text())


def _cell_edit(row: int, col: str, value: str):
    def f(lines, side):
        j = CSV_COLUMNS.index(col)
        cells = lines[row].split(",")
        cells[j] = value
        lines[row] = ",".join(cells)
        return lines, side
    return f


def _col_edit(col: str, fn):
    """Apply fn(values ndarray) -> ndarray to a whole column."""
    def f(lines, side):
        j = CSV_COLUMNS.index(col)
        rows = [ln.split(",") for ln in lines[1:]]
        vals = fn(np.array([float(r[j]) for r in rows]))
        for r, v in zip(rows, vals):
            r[j] = repr(float(v))
        return [lines[0]] + [",".join(r) for r in rows], side
    return f


def _header_swap(a: str, b: str):
    def f(lines, side):
        h = lines[0].split(",")
        i, j = h.index(a), h.index(b)
        h[i], h[j] = h[j], h[i]
        lines[0] = ",".join(h)
        return lines, side
    return f


def _side(fn):
    def f(lines, side):
        fn(side)
        return lines, side
    return f


def _drop_col(col: str):
    def f(lines, side):
        j = CSV_COLUMNS.index(col)
        return [",".join(c for k, c in enumerate(ln.split(",")) if k != j) for ln in lines], side
    return f


def _flip_R_column(lines, side):
    # negate the third column of R: a reflection (det = -1), still orthogonal
    out, side = lines, side
    for name in ("R_13", "R_23", "R_33"):
        out, side = _col_edit(name, lambda v: -v)(out, side)
    return out, side


BROKEN = [
    ("missing-column", _drop_col("vL_y"), "missing column 'vL_y' (expected as column 6"),
    ("reordered-columns", _header_swap("xL_x", "xL_y"),
     "column 'xL_x' must be column 2 of the header, found it at column 3"),
    ("renamed-column", lambda ls, s: ([ls[0].replace("tension", "T")] + ls[1:], s),
     "missing column 'tension' (expected as column 39 of the header, found 'T')"),
    ("duplicate-extra-column", lambda ls, s: ([ls[0] + ",t"] + [r + ",0" for r in ls[1:]], s),
     "header repeats column 't'"),
    ("non-numeric", _cell_edit(5, "f", "abc"), "row 6 column 35 ('f') is not a number: 'abc'"),
    ("empty-cell", _cell_edit(3, "psi", ""), "row 4 column 40 ('psi') is not a number"),
    ("nan-cell", _cell_edit(7, "tension", "nan"), "row 8 column 39 ('tension') is not finite"),
    ("inf-cell", _cell_edit(2, "xL_z", "inf"), "row 3 column 4 ('xL_z') is not finite"),
    ("short-row", lambda ls, s: (ls[:4] + [ls[4].rsplit(",", 1)[0]] + ls[5:], s),
     "row 5 has 39 cells, the header has 40"),
    ("header-only", lambda ls, s: (ls[:1], s), "has a header but no data rows"),
    ("single-row", lambda ls, s: (ls[:2], s), "needs at least 2 samples, got 1"),
    ("t-not-monotonic", _cell_edit(10, "t", "0.05"), "t is not increasing at row 11"),
    ("t-not-uniform", _col_edit("t", lambda v: v ** 1.01 * DURATION / DURATION ** 1.01),
     "time step is not uniform"),
    ("t-not-from-zero", _col_edit("t", lambda v: v + 0.01), "t must start at 0"),
    ("q-not-unit", _col_edit("q_z", lambda v: 1.01 * v), "|q| ="),
    ("R-not-rotation", _flip_R_column, "R is not a rotation"),
    ("R-not-orthogonal", _col_edit("R_11", lambda v: v + 0.01), "R is not a rotation"),
    ("xQ-inconsistent", _col_edit("xQ_x", lambda v: v + 0.01), "xQ is not xL - l q"),
    ("duration-mismatch", _side(lambda s: s.update(duration=2.5)),
     "last t = 2.0 does not match the sidecar duration 2.5"),
    ("duration-negative", _side(lambda s: s.update(duration=-1.0)),
     "sidecar duration must be a positive number"),
    ("duration-string", _side(lambda s: s.update(duration="2.0")),
     "sidecar duration must be a positive number"),
    ("sidecar-no-vehicle", _side(lambda s: s.pop("vehicle")),
     "sidecar is missing the key 'vehicle'"),
    ("sidecar-no-cable", _side(lambda s: s["vehicle"].pop("cable_length")),
     "sidecar is missing the key 'vehicle.cable_length'"),
    ("sidecar-no-limits-key", _side(lambda s: s["limits"].pop("thrust_max")),
     "sidecar is missing the key 'limits.thrust_max'"),
    ("sidecar-no-solver-status", _side(lambda s: s["solver"].pop("status")),
     "sidecar is missing the key 'solver.status'"),
    ("sidecar-bad-mass", _side(lambda s: s["vehicle"].update(load_mass=-1)),
     "vehicle.load_mass must be > 0"),
    ("sidecar-bad-limit", _side(lambda s: s["limits"].update(thrust_max="big")),
     "sidecar limits.thrust_max must be a finite number"),
    ("sidecar-success-not-bool", _side(lambda s: s["solver"].update(success="yes")),
     "solver.success must be true or false"),
]


@pytest.mark.parametrize("mutate,fragment", [c[1:] for c in BROKEN], ids=[c[0] for c in BROKEN])
def test_broken_files(tmp_path, samples, sidecar, mutate, fragment):
    lines, side = _write_valid(tmp_path, samples, sidecar)
    lines, side = mutate(list(lines), json.loads(json.dumps(side)))
    (tmp_path / "t.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (tmp_path / "t.json").write_text(json.dumps(side), encoding="utf-8")
    with pytest.raises(TrajectoryFileError) as info:
        read_trajectory_files(tmp_path / "t.csv")
    msg = str(info.value)
    assert fragment in msg
    assert "\n" not in msg
    assert isinstance(info.value, InvalidInputError)


def test_missing_empty_and_malformed_files(tmp_path, samples, sidecar):
    with pytest.raises(TrajectoryFileError, match="trajectory CSV not found"):
        read_trajectory_files(tmp_path / "nope.csv")
    (tmp_path / "e.csv").write_text("")
    with pytest.raises(TrajectoryFileError, match="trajectory CSV is empty"):
        read_trajectory_files(tmp_path / "e.csv")
    (tmp_path / "b.csv").write_bytes(b"\xff\xfe\x00t,xL_x")
    with pytest.raises(TrajectoryFileError, match="not UTF-8"):
        read_trajectory_files(tmp_path / "b.csv")
    write_trajectory_files(tmp_path / "t.csv", samples, sidecar)
    os.unlink(tmp_path / "t.json")
    with pytest.raises(TrajectoryFileError, match=r"t\.json: sidecar JSON not found"):
        read_trajectory_files(tmp_path / "t.csv")
    (tmp_path / "t.json").write_text('{"vehicle": ')
    with pytest.raises(TrajectoryFileError, match="malformed sidecar JSON"):
        read_trajectory_files(tmp_path / "t.csv")
    (tmp_path / "t.json").write_text("[1, 2]")
    with pytest.raises(TrajectoryFileError, match="sidecar must be a JSON object"):
        read_trajectory_files(tmp_path / "t.csv")
    side = dict(sidecar)
    (tmp_path / "t.json").write_text(json.dumps(side).replace('"duration": 2.0',
                                                              '"duration": NaN'))
    with pytest.raises(TrajectoryFileError, match="NaN is not allowed"):
        read_trajectory_files(tmp_path / "t.csv")


# ---------------------------------------------------------------------------
# writer validation and atomicity
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("change,fragment", [
    (lambda s, d: s.pop("tension"), "samples is missing 'tension'"),
    (lambda s, d: s.update(f=s["f"][:-1]), "samples['f'] must have shape (201,)"),
    (lambda s, d: s.update(xL=s["xL"][:, :2]), "samples['xL'] must have shape (201, 3)"),
    (lambda s, d: s.update(M=np.where(np.arange(201)[:, None] == 9, np.nan, s["M"])),
     "sample 9 column 'M_x' is not finite"),
    (lambda s, d: d.update(duration=3.0), "does not match the sidecar duration 3.0"),
    (lambda s, d: d["solver"].update(objective=float("nan")), "cannot be written as JSON"),
    (lambda s, d: d["solver"].update(extra=object()), "cannot be written as JSON"),
    (lambda s, d: s.update({"bad,name": s["t"]}), "is not a valid column name"),
])
def test_writer_rejects_and_writes_nothing(tmp_path, samples, sidecar, change, fragment):
    s = {k: np.array(v) for k, v in samples.items()}
    d = json.loads(json.dumps(sidecar))
    change(s, d)
    with pytest.raises(TrajectoryFileError) as info:
        write_trajectory_files(tmp_path / "w.csv", s, d)
    assert fragment in str(info.value)
    assert list(tmp_path.iterdir()) == []


def _earlier_pair(tmp_path, samples, sidecar):
    old = dict(sidecar, solver=dict(sidecar["solver"], status="earlier"))
    write_trajectory_files(tmp_path / "out.csv", samples, old)
    return (tmp_path / "out.csv").read_bytes(), (tmp_path / "out.json").read_bytes()


def _new_samples(samples):
    s = dict(samples)
    s["psi"] = np.asarray(samples["psi"]) + 1.0  # differs from the earlier pair
    return s


@pytest.mark.parametrize("exc", [OSError("disk full"), KeyboardInterrupt()])
@pytest.mark.parametrize("fail_at", [1, 2])
def test_atomic_when_rename_fails(tmp_path, monkeypatch, samples, sidecar, exc, fail_at):
    before = _earlier_pair(tmp_path, samples, sidecar)
    real_replace = os.replace
    calls = []

    def flaky_replace(src, dst):
        calls.append(dst)
        if len(calls) == fail_at:
            raise exc
        return real_replace(src, dst)

    monkeypatch.setattr(csvio.os, "replace", flaky_replace)
    with pytest.raises(type(exc)):
        write_trajectory_files(tmp_path / "out.csv", _new_samples(samples), sidecar)
    monkeypatch.setattr(csvio.os, "replace", real_replace)
    after = (tmp_path / "out.csv").read_bytes(), (tmp_path / "out.json").read_bytes()
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv", "out.json"]
    read_trajectory_files(tmp_path / "out.csv")  # still a valid pair


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_atomic_when_json_dump_fails(tmp_path, monkeypatch, samples, sidecar, exc):
    before = _earlier_pair(tmp_path, samples, sidecar)

    def bad_dumps(*a, **k):
        raise exc

    monkeypatch.setattr(csvio.json, "dumps", bad_dumps)
    with pytest.raises(type(exc)):
        write_trajectory_files(tmp_path / "out.csv", _new_samples(samples), sidecar)
    monkeypatch.undo()
    assert ((tmp_path / "out.csv").read_bytes(), (tmp_path / "out.json").read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv", "out.json"]


def test_atomic_when_interrupted_mid_write(tmp_path, monkeypatch, samples, sidecar):
    """Ctrl-C while the second temp file is being written leaves no trace."""
    before = _earlier_pair(tmp_path, samples, sidecar)
    real_fsync = os.fsync
    n = []

    def interrupting_fsync(fd):
        n.append(fd)
        if len(n) == 2:
            raise KeyboardInterrupt
        return real_fsync(fd)

    monkeypatch.setattr(csvio.os, "fsync", interrupting_fsync)
    with pytest.raises(KeyboardInterrupt):
        write_trajectory_files(tmp_path / "out.csv", _new_samples(samples), sidecar)
    monkeypatch.undo()
    assert ((tmp_path / "out.csv").read_bytes(), (tmp_path / "out.json").read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv", "out.json"]


def test_fresh_target_failure_leaves_nothing(tmp_path, monkeypatch, samples, sidecar):
    real_replace = os.replace
    calls = []

    def flaky_replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:  # the sidecar is in place, the CSV rename fails
            raise OSError("gone")
        return real_replace(src, dst)

    monkeypatch.setattr(csvio.os, "replace", flaky_replace)
    with pytest.raises(OSError):
        write_trajectory_files(tmp_path / "new.csv", samples, sidecar)
    assert list(tmp_path.iterdir()) == []


def test_new_pair_replaces_earlier(tmp_path, samples, sidecar):
    _earlier_pair(tmp_path, samples, sidecar)
    write_trajectory_files(tmp_path / "out.csv", _new_samples(samples), sidecar)
    traj = read_trajectory_files(tmp_path / "out.csv")
    np.testing.assert_array_equal(traj.samples["psi"], np.asarray(samples["psi"]) + 1.0)
    assert traj.sidecar["solver"]["status"] == "analytic"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv", "out.json"]
