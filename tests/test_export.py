"""``slung export PLAN.csv --format mcap|parquet``: read back with the mcap reader and pandas.

The MCAP and Parquet tests are skipped only when their packages (foxglove-sdk + mcap,
pyarrow + pandas) are not importable; the error paths run everywhere.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from interop_mission import plan_mission  # tests/interop_mission.py

from slung import cli
from slung.cli import export as export_cmd
from slung.io.trajectory_files import read_trajectory_files, write_plan, write_trajectory_files

PER_SAMPLE = ("/tf", "/scene", "/plot/thrust", "/plot/tension")


@pytest.fixture(scope="module")
def plan_csv(tmp_path_factory):
    """The interop plan as PLAN.csv + PLAN.json, and a copy with rotor_1..rotor_4 columns."""
    d = tmp_path_factory.mktemp("export")
    r = plan_mission()
    path = d / "plan.csv"
    write_plan(r, path)
    s = dict(r.samples())
    for i in range(4):   # any per-rotor split (the rotor model is not needed for the export)
        s[f"rotor_{i + 1}"] = s["f"] * (0.22 + 0.02 * i)
    side = r.sidecar()
    side["limits"] = {**side["limits"], "rotor_thrust_min": 0.05, "rotor_thrust_max": 3.0}
    rotors = d / "rotors.csv"
    write_trajectory_files(rotors, s, side)
    return path, rotors


def run(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _summary(path):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        messages = [(ch.topic, sch, msg) for sch, ch, msg in reader.iter_messages()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return summary, messages, metadata


def _decode(schema, data):
    """Decode a protobuf message with the schema's own FileDescriptorSet."""
    pytest.importorskip("google.protobuf")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return cls.FromString(data)


def test_mcap_export(plan_csv, capsys):
    pytest.importorskip("foxglove")
    pytest.importorskip("mcap")
    csv_path, _ = plan_csv
    traj = read_trajectory_files(csv_path)
    s, n = traj.samples, traj.samples["t"].size
    rc, out, err = run(["export", csv_path, "--format", "mcap"], capsys)   # default PLAN.mcap
    assert rc == 0, err
    mcap_path = csv_path.with_suffix(".mcap")
    assert out.strip() == str(mcap_path)
    summary, messages, metadata = _summary(mcap_path)

    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {*PER_SAMPLE, "/scene/static", "/paths"}   # no rotor columns
    schema = {t: summary.schemas[c.schema_id] for t, c in topics.items()}
    assert {t: (schema[t].name, schema[t].encoding) for t in topics} == {
        "/tf": ("foxglove.FrameTransforms", "protobuf"),
        "/scene": ("foxglove.SceneUpdate", "protobuf"),
        "/scene/static": ("foxglove.SceneUpdate", "protobuf"),
        "/paths": ("foxglove.PosesInFrame", "protobuf"),
        "/plot/thrust": ("slung.Thrust", "jsonschema"),
        "/plot/tension": ("slung.Tension", "jsonschema")}
    counts = {t: summary.statistics.channel_message_counts[c.id] for t, c in topics.items()}
    assert counts == {**{t: n for t in PER_SAMPLE}, "/scene/static": 1, "/paths": 2}
    ns = np.round(s["t"] * 1e9).astype(np.int64)
    assert summary.statistics.message_start_time == 0
    assert summary.statistics.message_end_time == ns[-1] == round(traj.duration * 1e9)
    for topic in PER_SAMPLE:
        times = [m.log_time for t, _, m in messages if t == topic]
        assert times == ns.tolist(), topic
    assert json.loads(metadata["slung.sidecar"]["json"]) == traj.sidecar

    # plottable channels: the samples and the sidecar's limits
    thrust = [json.loads(m.data) for t, _, m in messages if t == "/plot/thrust"]
    np.testing.assert_array_equal([d["f"] for d in thrust], s["f"])
    lim, enforced = traj.sidecar["limits"], traj.sidecar["enforced_limits"]
    assert thrust[0]["thrust_max"] == lim["thrust_max"]
    assert thrust[-1]["thrust_upper"] == enforced["thrust_upper"]
    tension = [json.loads(m.data) for t, _, m in messages if t == "/plot/tension"]
    np.testing.assert_array_equal([d["tension"] for d in tension], s["tension"])
    assert {d["tension_min"] for d in tension} == {lim["tension_min"]}

    # protobuf content: poses, the scene and its static part
    i = n // 3
    tf_msgs = [(sch, m) for t, sch, m in messages if t == "/tf"]
    tf = _decode(*(tf_msgs[i][0], tf_msgs[i][1].data))
    quad = next(x for x in tf.transforms if x.child_frame_id == "quadrotor")
    assert quad.parent_frame_id == "world"
    np.testing.assert_allclose([quad.translation.x, quad.translation.y, quad.translation.z],
                               s["xQ"][i], rtol=0, atol=1e-12)
    from scipy.spatial.transform import Rotation
    qq = [quad.rotation.x, quad.rotation.y, quad.rotation.z, quad.rotation.w]
    np.testing.assert_allclose(Rotation.from_quat(qq).as_matrix(), s["R"][i], atol=1e-12)
    assert quad.timestamp.seconds * 10**9 + quad.timestamp.nanos == ns[i]
    sch, m = next((sch, m) for t, sch, m in messages if t == "/scene/static")
    static = _decode(sch, m.data)
    ents = {e.id: e for e in static.entities}
    assert [sp.size.x for sp in ents["obstacles"].spheres] == pytest.approx([0.6])
    assert len(ents["waypoints"].spheres) == 3
    sch, m = [(sch, m) for t, sch, m in messages if t == "/scene"][i]
    scene = {e.id: e for e in _decode(sch, m.data).entities}
    assert set(scene) == {"quadrotor", "cable", "load"}
    pts = scene["cable"].lines[0].points
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in pts], [s["xQ"][i], s["xL"][i]],
                               atol=1e-12)
    paths = [(sch, m) for t, sch, m in messages if t == "/paths"]
    quad_path = _decode(paths[0][0], paths[0][1].data)
    assert len(quad_path.poses) == n and quad_path.frame_id == "world"


def test_mcap_rotor_channel(plan_csv, tmp_path, capsys):
    pytest.importorskip("foxglove")
    pytest.importorskip("mcap")
    _, rotors = plan_csv
    out = tmp_path / "r.mcap"
    rc, _, err = run(["export", rotors, "-f", "mcap", "-o", out], capsys)
    assert rc == 0, err
    summary, messages, _ = _summary(out)
    topics = {c.topic for c in summary.channels.values()}
    assert "/plot/rotors" in topics
    s = read_trajectory_files(rotors).samples
    rot = [json.loads(m.data) for t, _, m in messages if t == "/plot/rotors"]
    assert len(rot) == s["t"].size
    np.testing.assert_array_equal([d["rotor_3"] for d in rot], s["rotor_3"])
    assert rot[0]["rotor_thrust_max"] == 3.0 and rot[0]["rotor_thrust_min"] == 0.05


def test_parquet_export(plan_csv, tmp_path, capsys):
    pd = pytest.importorskip("pandas")
    pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    for src in plan_csv:
        out = tmp_path / (src.stem + ".parquet")
        rc, stdout, err = run(["export", src, "--format", "parquet", "-o", out], capsys)
        assert rc == 0, err
        df = pd.read_parquet(out)
        header = src.read_text().splitlines()[0].split(",")
        assert list(df.columns) == header
        csv = np.loadtxt(src, delimiter=",", skiprows=1)
        np.testing.assert_array_equal(df.to_numpy(), csv)     # bit-for-bit
        sidecar = json.loads(src.with_suffix(".json").read_text())
        assert df.attrs == {"sidecar": sidecar}
        raw = pq.read_schema(out).metadata[b"slung.sidecar"].decode()
        assert raw == src.with_suffix(".json").read_text()
    assert "rotor_4" in df.columns


# ---------------------------------------------------------------------------
# errors: one line, exit 3, nothing written
# ---------------------------------------------------------------------------

def _one_error(err):
    lines = [ln for ln in err.splitlines() if ln.startswith("slung: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("module,package,fmt", [("foxglove", "foxglove-sdk", "mcap"),
                                                ("pyarrow", "pyarrow", "parquet")])
def test_missing_package_exit_3(plan_csv, tmp_path, capsys, monkeypatch, module, package, fmt):
    monkeypatch.setitem(sys.modules, module, None)   # as if not installed
    out = tmp_path / f"x.{fmt}"
    rc, stdout, err = run(["export", plan_csv[0], "--format", fmt, "-o", out], capsys)
    assert rc == 3
    assert f"pip install {package}" in _one_error(err)
    assert list(tmp_path.iterdir()) == []


def test_bad_inputs_exit_3(plan_csv, tmp_path, capsys):
    csv_path, _ = plan_csv
    cases = [([tmp_path / "missing.csv", "-f", "parquet"], "not found"),
             ([csv_path, "-f", "mcap", "-o", tmp_path / "no" / "x.mcap"], "does not exist"),
             ([csv_path, "-f", "mcap", "-o", tmp_path], "is a directory"),
             ([csv_path, "-f", "parquet", "-o", csv_path], "overwrite the input")]
    before = sorted(p.name for p in csv_path.parent.iterdir())
    for argv, fragment in cases:
        rc, _, err = run(["export", *argv], capsys)
        assert rc == 3, (argv, err)
        assert fragment in _one_error(err)
    assert list(tmp_path.iterdir()) == []
    assert sorted(p.name for p in csv_path.parent.iterdir()) == before
    rc, _, err = run(["export", csv_path, "-f", "svg"], capsys)
    assert rc == 2 and "invalid choice" in _one_error(err)


def test_failed_write_keeps_earlier_file(plan_csv, tmp_path, capsys, monkeypatch):
    """A writer that fails halfway leaves the earlier output and no temporary file."""
    out = tmp_path / "keep.parquet"
    out.write_bytes(b"earlier")

    def broken(trajectory_file, path):
        from slung.io.atomic import write_atomically

        def write(tmp):
            with open(tmp, "wb") as fh:
                fh.write(b"partial")
            raise OSError(28, "No space left on device")
        return write_atomically(path, write)

    monkeypatch.setattr(export_cmd, "_writer", lambda fmt: broken)
    rc, _, err = run(["export", plan_csv[0], "-f", "parquet", "-o", out], capsys)
    assert rc == 3 and "No space left on device" in _one_error(err)
    assert out.read_bytes() == b"earlier"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.parquet"]


def test_formats_registry():
    assert {"mcap", "parquet"} <= set(export_cmd.FORMATS)
    for fmt in ("mcap", "parquet"):
        assert callable(export_cmd._writer(fmt))


def test_mcap_opens_in_rerun(plan_csv, tmp_path, capsys):
    """rerun (rerun-sdk's ``rerun`` CLI, checked with 0.46) reads the MCAP: its structural and
    timeline check passes and it converts the file to a recording (.rrd) with the Foxglove
    decoders."""
    pytest.importorskip("rerun")
    exe = os.path.join(os.path.dirname(sys.executable), "rerun")
    if not os.path.exists(exe):
        pytest.skip("rerun CLI not installed next to the interpreter")
    src = tmp_path / "plan.mcap"
    assert run(["export", plan_csv[0], "--format", "mcap", "-o", src], capsys)[0] == 0
    chk = subprocess.run([exe, "mcap", "check", str(src)], capture_output=True, text=True,
                         timeout=120)
    assert chk.returncode == 0, chk.stderr
    for topic in ("/tf", "/scene", "/plot/thrust", "/plot/tension"):
        assert "ok" in chk.stdout and topic in chk.stdout
    rrd = tmp_path / "plan.rrd"
    conv = subprocess.run([exe, "mcap", "convert", str(src), "-o", str(rrd)],
                          capture_output=True, text=True, timeout=120)
    assert conv.returncode == 0, conv.stderr
    assert rrd.stat().st_size > 10_000
