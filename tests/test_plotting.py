"""planner/plotting.py and the ``slung plot`` / ``slung animate`` subcommands.

The trajectory used here is eq. (46) (A_x = 1, A_y = 1.5, T0 = 3 s, half a period) through
the flatness map, written as a real OUT.csv + OUT.json pair with slung.io.trajectory_files.
"""

import importlib
import os
import shutil
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.figure import Figure

from dynamics.errors import InvalidInputError
from dynamics.flatness import FlatnessMap
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory
from slung import viz as pl

P = VehicleParams.reference()
LIMITS = {"thrust_min": 0.5, "thrust_max": 12.0, "tension_min": 0.2, "control_reserve": 0.1,
          "max_tilt_deg": 60.0, "max_cable_angle_deg": 50.0, "max_body_rate": 10.0,
          "max_load_speed": 5.0}
DT = 0.02
DURATION = 1.5
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
GIF_MAGIC = (b"GIF87a", b"GIF89a")


@pytest.fixture(scope="module")
def samples():
    t = np.round(np.arange(0.0, DURATION + DT / 2, DT), 12)
    return FlatnessMap(P).at(CircularLoadTrajectory(1.0, 1.5, 0.5, 3.0), t)


@pytest.fixture(scope="module")
def sidecar():
    return {"vehicle": P.to_dict(), "limits": dict(LIMITS), "duration": DURATION,
            "solver": {"status": "Solve_Succeeded", "success": True, "iterations": 1,
                       "solve_time_s": 0.0, "objective": DURATION}}


@pytest.fixture
def csv_file(tmp_path, samples, sidecar):
    csvio = importlib.import_module("slung.io.trajectory_files")
    keys = ("t", "xL", "vL", "aL", "xQ", "vQ", "q", "omega", "R", "Omega", "f", "M",
            "tension", "psi")
    path = tmp_path / "traj.csv"
    csvio.write_trajectory_files(str(path), {k: samples[k] for k in keys}, sidecar)
    return path


def _lines(ax):
    return ax.get_lines()


# --------------------------------------------------------------------------- library
def test_normalize_limits_reserved_bounds():
    d = pl.normalize_limits(LIMITS)
    assert d["thrust_lower"] == pytest.approx(0.5 + 0.1 * 11.5)
    assert d["thrust_upper"] == pytest.approx(12.0 - 0.1 * 11.5)
    mission = importlib.import_module("slung.io.mission_toml")
    lim = mission.Limits(thrust_min=0.5, thrust_max=12.0, control_reserve=0.2)
    d2 = pl.normalize_limits(lim)
    assert d2["thrust_upper"] == pytest.approx(lim.thrust_upper)
    assert "max_tilt_deg" not in d2
    assert pl.normalize_limits(None) == {}
    with pytest.raises(InvalidInputError):
        pl.normalize_limits(3.0)


def test_derived_signals_against_definitions(samples):
    s = pl.derived_signals(samples)
    i = 17
    b3 = samples["R"][i][:, 2]
    assert s["tilt_deg"][i] == pytest.approx(np.degrees(np.arccos(b3 @ [0, 0, 1])), abs=1e-9)
    assert s["cable_angle_deg"][i] == pytest.approx(
        np.degrees(np.arccos(-samples["q"][i] @ [0, 0, 1])), abs=1e-9)
    # circle: |v_L| = w sqrt(Ax^2 cos^2 + Ay^2 sin^2)
    w = 2 * np.pi / 3.0
    t = samples["t"][i]
    assert s["load_speed"][i] == pytest.approx(
        w * np.hypot(1.0 * np.cos(w * t), 1.5 * np.sin(w * t)), rel=1e-12)


def test_draw_vehicle_artists(samples):
    fig = Figure()
    ax = fig.add_subplot(projection="3d")
    arts = pl.draw_vehicle(ax, samples["xQ"][0], samples["R"][0], samples["xL"][0])
    # 2 arms + 4 rotors + thrust axis + cable + load marker
    assert len(arts) == 9
    cable = arts[7]
    x, y, z = cable.get_data_3d()
    np.testing.assert_allclose([x[0], y[0], z[0]], samples["xQ"][0])
    np.testing.assert_allclose([x[1], y[1], z[1]], samples["xL"][0])
    # rotor circles lie in the body b1-b2 plane at arm_length along +-b1, +-b2
    R = samples["R"][0]
    ring = np.array(arts[2].get_data_3d()).T
    np.testing.assert_allclose((ring - samples["xQ"][0]) @ R[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(ring.mean(axis=0)[:2],
                               (samples["xQ"][0] + 0.15 * R[:, 0])[:2], atol=0.01)
    assert len(pl.draw_vehicle(ax, samples["xQ"][0], samples["R"][0], axes=False)) == 6


def test_paths_3d(samples):
    fig = pl.paths_3d(samples, n_vehicles=4, obstacles=[{"center": [0, 0, 0.5], "radius": 0.3}])
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 1 and fig.axes[0].name == "3d"
    ax = fig.axes[0]
    lines = _lines(ax)
    # 2 paths + 4 vehicles x 9 + start + goal
    assert len(lines) == 2 + 4 * 9 + 2
    np.testing.assert_allclose(np.array(lines[0].get_data_3d()).T, samples["xL"])
    np.testing.assert_allclose(np.array(lines[1].get_data_3d()).T, samples["xQ"])
    assert len(ax.collections) >= 1                  # the obstacle sphere
    # equal aspect: box aspect proportional to the axis spans
    spans = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
    np.testing.assert_allclose(ax.get_box_aspect() / ax.get_box_aspect().max(),
                               spans / spans.max(), rtol=1e-6)
    # drawing into an existing axes returns that figure
    fig2 = Figure()
    ax2 = fig2.add_subplot(projection="3d")
    assert pl.paths_3d(samples, n_vehicles=0, ax=ax2) is fig2
    assert len(ax2.get_lines()) == 4


def test_time_series_limits(samples):
    fig = pl.time_series(samples, LIMITS)
    assert isinstance(fig, Figure) and len(fig.axes) == 5
    thrust_ax, tension_ax, angle_ax, rate_ax, speed_ax = fig.axes
    # thrust: signal + thrust_min/max + the two reserved bounds
    assert len(_lines(thrust_ax)) == 5
    ys = sorted(ln.get_ydata()[0] for ln in _lines(thrust_ax)[1:])
    np.testing.assert_allclose(ys, [0.5, 1.65, 10.85, 12.0])
    np.testing.assert_allclose(_lines(thrust_ax)[0].get_ydata(), samples["f"])
    assert len(_lines(tension_ax)) == 2
    assert len(_lines(angle_ax)) == 4
    assert len(_lines(rate_ax)) == 2 and len(_lines(speed_ax)) == 2
    # without limits only the signals
    bare = pl.time_series(samples)
    assert [len(_lines(a)) for a in bare.axes] == [1, 1, 2, 1, 1]


def test_plan_figure(samples, sidecar):
    fig = pl.plan_figure(samples, dict(sidecar, mission="circle"))
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 6
    assert sum(a.name == "3d" for a in fig.axes) == 1
    title = fig.get_suptitle()
    assert "circle" in title and "1.500 s" in title and "Solve_Succeeded" in title
    # waypoints and obstacles of the sidecar are drawn in the 3D view
    wps = [{"position": [0.0, 1.5, 0.5], "time": 0.0}, {"position": [0.0, -1.5, 0.5],
                                                          "time": 1.5}]
    fig = pl.plan_figure(samples, dict(sidecar, name="circle", waypoints=wps,
                                       obstacles=[{"center": [0, 0, 0.5], "radius": 0.2}]))
    ax3 = next(a for a in fig.axes if a.name == "3d")
    marks = [ln for ln in ax3.get_lines() if ln.get_marker() == "x"]
    assert len(marks) == 1
    np.testing.assert_allclose(np.array(marks[0].get_data_3d()).T,
                               [w["position"] for w in wps])
    assert len(ax3.collections) >= 1


def _fake_result(samples, dx, angle_R, angle_q):
    """A SimulationResult-like object: the reference with known errors.

    Position offset ``dx`` (m); R rotated by ``angle_R`` about its b3 (Psi_R = 1 - cos a);
    q rotated by ``angle_q`` in the plane of q and e1 x q (Psi_q = 1 - cos a).
    """
    n = len(samples["t"])
    c, s = np.cos(angle_R), np.sin(angle_R)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    R = samples["R"] @ Rz
    q = samples["q"]
    perp = np.cross(q, [1.0, 0.0, 0.0])
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    qe = np.cos(angle_q) * q + np.sin(angle_q) * perp
    full = np.zeros((n, 30))
    full[:, 0:3] = samples["xL"] + dx
    full[:, 3:6] = samples["vL"]
    full[:, 6:9] = samples["xQ"]
    full[:, 12:15] = qe
    full[:, 18:27] = R.reshape(n, 9)
    full[:, 27:30] = samples["Omega"]
    return SimpleNamespace(t=samples["t"].copy(), full=full)


def test_tracking_errors_known_values(samples):
    dx = np.array([0.3, -0.4, 0.0])
    res = _fake_result(samples, dx, np.radians(178.0), np.radians(40.0))
    e = pl.tracking_errors(res, samples)
    np.testing.assert_allclose(e["ex_norm"], 0.5, rtol=1e-12)
    np.testing.assert_allclose(e["psi_R"], 1 - np.cos(np.radians(178.0)), rtol=1e-12)
    np.testing.assert_allclose(e["psi_q"], 1 - np.cos(np.radians(40.0)), rtol=1e-12)
    # a reference on a 3x coarser grid (dt = 0.06 s) is interpolated linearly: error at most
    # dt^2/8 max|a_L| = 0.06^2/8 * 1.5 w^2 = 3.0e-3 m (w = 2 pi/3 rad/s)
    coarse = {k: samples[k][::3] for k in ("t", "xL", "q", "R")}
    res2 = _fake_result(samples, dx, 0.0, 0.0)
    e2 = pl.tracking_errors(res2, coarse)
    assert np.max(np.abs(e2["ex_norm"] - 0.5)) < 3.1e-3
    assert np.max(e2["psi_R"]) < 1e-4 and np.max(np.abs(e2["psi_q"])) < 1e-4
    with pytest.raises(InvalidInputError, match="cover"):
        pl.tracking_errors(res2, {k: v[:10] for k, v in coarse.items()})


def test_error_plots(samples):
    res = _fake_result(samples, np.array([0.1, 0, 0]), 0.5, 0.2)
    fig = pl.error_plots(res, samples, title="test")
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    assert len(_lines(fig.axes[0])) == 4          # x, y, z components + norm
    np.testing.assert_allclose(_lines(fig.axes[1])[0].get_ydata(), 1 - np.cos(0.5), rtol=1e-12)
    np.testing.assert_allclose(_lines(fig.axes[2])[0].get_ydata(), 1 - np.cos(0.2), rtol=1e-12)
    # with the controller's commanded errors: solid commanded + dashed reference curves
    cmd = {"t": samples["t"], "Psi_R": np.full(len(samples["t"]), 0.3),
           "Psi_q": np.full(len(samples["t"]), 0.1)}
    fig = pl.error_plots(res, samples, commanded=cmd)
    for ax, val in ((fig.axes[1], 0.3), (fig.axes[2], 0.1)):
        solid, dashed = _lines(ax)
        assert solid.get_linestyle() == "-" and dashed.get_linestyle() == "--"
        np.testing.assert_allclose(solid.get_ydata(), val)


def test_samples_from_simulation_layout(samples):
    from dynamics.simulate import SimulationResult

    res = _fake_result(samples, np.zeros(3), 0.0, 0.0)
    n = len(samples["t"])
    inputs = np.column_stack([samples["f"], samples["M"]])
    sim = SimulationResult(t=res.t, full=res.full, inputs=inputs, tension=samples["tension"],
                           mode=np.zeros(n, dtype=int), events=(), status="completed",
                           message="")
    s = pl.samples_from_simulation(sim)
    for k in ("xL", "xQ", "R", "Omega", "f", "tension"):
        np.testing.assert_array_equal(s[k], samples[k] if k != "xL" else res.full[:, 0:3])
    np.testing.assert_array_equal(s["M"], samples["M"])
    cut = pl.samples_from_simulation(sim, t_max=0.5)
    assert cut["t"][-1] == pytest.approx(0.5) and len(cut["xL"]) == len(cut["t"]) == 26
    # the simulated flight plots like a plan
    assert len(pl.time_series(s).axes) == 5


def test_animate_gif(tmp_path, samples):
    from PIL import Image

    out = tmp_path / "a.gif"
    assert pl.animate(samples, out, fps=4, dpi=40) == str(out)
    assert out.read_bytes()[:6] in GIF_MAGIC
    with Image.open(out) as im:
        # floor(1.5 s * 4 fps) + 1 = 7 frames (the last is the final sample); Pillow may merge
        # identical frames, these all differ
        assert im.n_frames == 7
    assert sorted(os.listdir(tmp_path)) == ["a.gif"]       # no temporary file left
    # permissions of a normally created file, not mkstemp's owner-only 0600
    probe = tmp_path / "probe"
    probe.write_bytes(b"")
    assert (out.stat().st_mode & 0o777) == (probe.stat().st_mode & 0o777)


def test_animate_bad_input(tmp_path, samples):
    with pytest.raises(InvalidInputError, match=r"\.gif"):
        pl.animate(samples, tmp_path / "a.avi")
    with pytest.raises(InvalidInputError, match="fps"):
        pl.animate(samples, tmp_path / "a.gif", fps=0)
    with pytest.raises(InvalidInputError, match="speed"):
        pl.animate(samples, tmp_path / "a.gif", speed=-1.0)
    with pytest.raises(InvalidInputError, match="max_frames"):
        pl.animate(samples, tmp_path / "a.gif", fps=100, max_frames=10)
    if shutil.which("ffmpeg") is None:
        with pytest.raises(InvalidInputError, match="ffmpeg"):
            pl.animate(samples, tmp_path / "a.mp4")
    assert os.listdir(tmp_path) == []


# --------------------------------------------------------------------------- CLI
def _main():
    cli = importlib.import_module("slung.cli")
    return cli.main


def test_cli_plot_default_and_explicit_output(csv_file, capsys):
    main = _main()
    assert main(["plot", str(csv_file)]) == 0
    png = csv_file.with_suffix(".png")
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 10_000
    other = csv_file.parent / "dash.png"
    assert main(["plot", str(csv_file), "-o", str(other), "--dpi", "50"]) == 0
    assert other.read_bytes()[:8] == PNG_MAGIC
    assert str(other) in capsys.readouterr().out
    assert not [f for f in os.listdir(csv_file.parent) if f.startswith(".slung")]
    umask = os.umask(0)
    os.umask(umask)
    assert (png.stat().st_mode & 0o777) == (0o666 & ~umask)


def test_cli_animate(csv_file):
    main = _main()
    out = csv_file.parent / "flight.gif"
    assert main(["animate", str(csv_file), "-o", str(out), "--fps", "4", "--speed", "1.5",
                 "--dpi", "40"]) == 0
    assert out.read_bytes()[:6] in GIF_MAGIC


def test_cli_bad_csv_exit3_nothing_written(tmp_path, csv_file, capsys):
    main = _main()
    bad = tmp_path / "bad.csv"
    bad.write_text("t,xL_x\n0,1\n")
    before = set(os.listdir(tmp_path))
    assert main(["plot", str(bad)]) == 3
    assert main(["animate", str(bad), "-o", str(tmp_path / "bad.gif")]) == 3
    assert main(["plot", str(tmp_path / "missing.csv")]) == 3
    # wrong output suffix, from a good CSV
    assert main(["plot", str(csv_file), "-o", str(tmp_path / "x.jpg")]) == 3
    assert main(["animate", str(csv_file), "-o", str(tmp_path / "x.avi")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(line.startswith("slung: error:") for line in err)
    assert "Traceback" not in "".join(err)
    assert set(os.listdir(tmp_path)) == before


def test_console_script_plot(csv_file):
    """The installed entry point (one subprocess: checks the real `slung` wiring)."""
    exe = shutil.which("slung") or os.path.join(os.path.dirname(sys.executable), "slung")
    if not os.path.exists(exe):
        pytest.skip("slung console script not installed")
    out = csv_file.parent / "cs.png"
    r = subprocess.run([exe, "plot", str(csv_file), "-o", str(out)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:8] == PNG_MAGIC
