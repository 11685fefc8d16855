"""The ``slung`` command line (planner/cli.py): framework, exit codes, plan end to end."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import planner.api
from dynamics.errors import InfeasibleError, SimulationError, SolverError
from slung import cli
from slung.io.trajectory_files import CSV_COLUMNS, read_trajectory_files

REPO = Path(__file__).resolve().parents[1]

MISSION = """\
[vehicle]
quad_mass = 0.5
load_mass = 0.087
cable_length = 1.0
inertia = [0.00232, 0.00232, 0.004]

[limits]
thrust_min = 0.5
thrust_max = 12.0

[objective]
mode = "min_time"

[[waypoints]]
position = [0.0, 0.0, 0.0]

[[waypoints]]
position = [3.0, 0.0, 0.0]
"""


def run(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("slung: error: ")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture
def mission_file(tmp_path):
    p = tmp_path / "hop.toml"
    p.write_text(MISSION, encoding="utf-8")
    return p


# ---------------------------------------------------------------------------
# framework
# ---------------------------------------------------------------------------

def test_help_and_version(capsys):
    rc, out, err = run(["--help"], capsys)
    assert rc == 0
    for name in ("plan", "examples", "exit codes"):
        assert name in out
    rc, out, err = run(["--version"], capsys)
    import importlib.metadata

    import slung
    assert rc == 0 and out.strip() == f"slung {slung.__version__}"
    assert importlib.metadata.version("slung") == slung.__version__   # one version string
    rc, out, err = run(["plan", "--help"], capsys)
    assert rc == 0 and "--example" in out and "--verify" in out and "--debug" in out


@pytest.mark.parametrize("argv,fragment", [
    ([], "no command given; choose one of: plan, examples"),
    (["fly"], "invalid choice: 'fly'"),
    (["plan"], "plan needs MISSION.toml or --example NAME"),
    (["plan", "m.toml", "--example", "rest_to_rest"], "not allowed with argument"),
    (["plan", "--bogus"], "unrecognized arguments: --bogus"),
    (["plan", "m.toml", "-o"], "expected one argument"),
])
def test_usage_errors_exit_2(tmp_path, monkeypatch, capsys, argv, fragment):
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(argv, capsys)
    assert rc == cli.EXIT_USAGE == 2
    assert fragment in error_line(err)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("out_name,fragment", [
    ("out.txt", "must end in .csv"),
    ("missing_dir/out.csv", "output directory"),
])
def test_bad_output_exit_3(tmp_path, capsys, mission_file, out_name, fragment):
    rc, out, err = run(["plan", mission_file, "-o", tmp_path / out_name], capsys)
    assert rc == 3 and fragment in error_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hop.toml"]


def test_unknown_example_suggests(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(["plan", "--example", "rest_to_rst"], capsys)
    assert rc == 3
    line = error_line(err)
    assert "unknown example 'rest_to_rst'" in line and "did you mean 'rest_to_rest'" in line
    assert list(tmp_path.iterdir()) == []


def test_list_examples(capsys):
    rc, out, err = run(["examples"], capsys)
    assert rc == 0
    names = [ln.split()[0] for ln in out.splitlines()]
    from slung.io.examples import list_examples
    assert names == list(list_examples()) and "rest_to_rest" in names
    rc2, out2, _ = run(["plan", "--list-examples"], capsys)
    assert rc2 == 0 and out2 == out


def test_bad_planner_option_exit_3(tmp_path, capsys):
    p = tmp_path / "opt.toml"
    p.write_text("[planner]\nsample_dtt = 0.01\n" + MISSION)
    rc, out, err = run(["plan", p, "-o", tmp_path / "o.csv"], capsys)
    assert rc == 3
    assert "[planner] unknown option 'sample_dtt'" in error_line(err)
    p.write_text("[planner]\nsample_dt = -1.0\n" + MISSION)
    rc, out, err = run(["plan", p, "-o", tmp_path / "o.csv"], capsys)
    assert rc == 3 and "sample_dt" in error_line(err)
    p.write_text('[planner]\nfree_stage_start = "best"\n' + MISSION)
    rc, out, err = run(["plan", p, "-o", tmp_path / "o.csv"], capsys)
    assert rc == 3 and ("option free_stage_start must be one of convex, exact, both, got 'best'"
                        in error_line(err))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["opt.toml"]


def test_both_free_stage_starts_are_summarised(tmp_path, capsys):
    """``[planner] free_stage_start = "both"`` on a 3-waypoint mission: the summary names the
    start kept and both candidates' durations, the plan's duration the shorter."""
    p = tmp_path / "both.toml"
    p.write_text('[planner]\nfree_stage_start = "both"\n' + MISSION.replace(
        "position = [3.0, 0.0, 0.0]", "position = [1.5, 1.0, 0.5]\n\n[[waypoints]]\n"
        "position = [3.0, 0.0, 0.0]"))
    rc, out, err = run(["plan", p, "-o", tmp_path / "o.csv"], capsys)
    assert rc == 0, err
    line = next(x for x in out.splitlines() if x.startswith("free stage"))
    kept, conv, exact = re.fullmatch(
        r"free stage +(convex|exact) start kept \(convex ([0-9.]+) s, exact ([0-9.]+) s\)",
        line).groups()
    dur = float(next(x for x in out.splitlines() if x.startswith("duration")).split()[1])
    assert dur == pytest.approx(min(float(conv), float(exact)), abs=1e-4)
    assert kept == ("exact" if float(exact) < float(conv) else "convex")


def _raising_plan(exc):
    def fake_plan(mission, options=None, *, progress=None):
        raise exc
    return fake_plan


@pytest.mark.parametrize("exc,rc_expected,fragments", [
    (KeyboardInterrupt(), 130, ["interrupted"]),
    (SolverError("Ipopt gave up", status="Maximum_Iterations_Exceeded",
                 worst_violation={"constraint": "tilt", "time": 1.25, "amount": 0.031}), 4,
     ["solver failed: Ipopt gave up", "status Maximum_Iterations_Exceeded",
      "worst violation: tilt by 0.031 at t = 1.250 s"]),
    (InfeasibleError("too short", worst_violation={"constraint": "thrust_upper"}), 4,
     ["infeasible: too short", "thrust_upper"]),
    (SimulationError("diverged"), 5, ["simulation failed: diverged"]),
    (PermissionError(13, "Permission denied", "/x/out.csv"), 3,
     ["Permission denied: /x/out.csv"]),
    (ZeroDivisionError("division by zero"), 1,
     ["internal error: ZeroDivisionError: division by zero", "--debug"]),
])
def test_exception_exit_codes(tmp_path, capsys, monkeypatch, mission_file, exc, rc_expected,
                              fragments):
    monkeypatch.setattr(planner.api, "plan", _raising_plan(exc))
    rc, out, err = run(["plan", mission_file, "-o", tmp_path / "o.csv"], capsys)
    assert rc == rc_expected
    line = error_line(err)
    for frag in fragments:
        assert frag in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hop.toml"]  # no partial files


def test_input_error_while_planning_with_sigint_ignored(tmp_path, capsys, monkeypatch,
                                                         mission_file):
    """Started with SIGINT ignored (``nohup``, a background job), an input error raised
    while planning (``InvalidInputError`` subclasses ValueError, e.g. a bad ``SLUNG_MALLOC``
    when the first solver is built) is still the one-line error with exit code 3: the
    interrupt guard around the plan used to catch it as its own ValueError ("not the main
    thread") and failed with "generator didn't stop after throw()" (found running the suite
    under nohup)."""
    import signal

    from dynamics.errors import InvalidInputError

    monkeypatch.setattr(planner.api, "plan",
                        _raising_plan(InvalidInputError("SLUNG_MALLOC must be one of on, off")))
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        rc, out, err = run(["plan", mission_file, "-o", tmp_path / "o.csv"], capsys)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert rc == 3
    assert "SLUNG_MALLOC must be one of on, off" in error_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hop.toml"]


def test_failed_plan_keeps_earlier_pair(tmp_path, capsys, monkeypatch, mission_file):
    (tmp_path / "o.csv").write_text("earlier csv")
    (tmp_path / "o.json").write_text("earlier json")
    monkeypatch.setattr(planner.api, "plan", _raising_plan(SolverError("no", status="X")))
    rc, out, err = run(["plan", mission_file, "-o", tmp_path / "o.csv"], capsys)
    assert rc == 4 and "status X" in error_line(err)
    assert (tmp_path / "o.csv").read_text() == "earlier csv"
    assert (tmp_path / "o.json").read_text() == "earlier json"


def test_debug_shows_traceback(tmp_path, capsys, monkeypatch, mission_file):
    monkeypatch.setattr(planner.api, "plan", _raising_plan(ZeroDivisionError("oops")))
    for argv in (["--debug", "plan", mission_file], ["plan", mission_file, "--debug"]):
        rc = cli.main([str(a) for a in argv] + ["-o", str(tmp_path / "o.csv")])
        err = capsys.readouterr().err
        assert rc == 1
        assert "Traceback" in err and "ZeroDivisionError: oops" in err
        assert err.strip().splitlines()[-1].startswith("slung: error: internal error")


class _FakeCommand:
    """A subcommand in the registry's shape, as other engineers provide them."""

    calls: list = []

    @staticmethod
    def add_parser(subparsers):
        p = subparsers.add_parser("fake", help="a test command")
        p.add_argument("value", type=int)
        q = subparsers.add_parser("fake2", help="a second command from the same module")
        q.add_argument("--flag", action="store_true")

    @staticmethod
    def run(args):
        _FakeCommand.calls.append(args)
        if getattr(args, "value", 0) == 5:
            return cli.EXIT_VERIFY_FAILED
        return 0


def test_registry_entries(capsys, monkeypatch):
    monkeypatch.setattr(cli, "COMMANDS", cli.COMMANDS + (_FakeCommand,))
    _FakeCommand.calls.clear()
    rc, out, err = run(["--help"], capsys)
    assert rc == 0 and "fake" in out and "fake2" in out
    assert run(["fake", "3"], capsys)[0] == 0
    assert run(["fake", "5", "--debug"], capsys)[0] == 5
    assert run(["fake2", "--flag"], capsys)[0] == 0
    assert [a.command for a in _FakeCommand.calls] == ["fake", "fake", "fake2"]
    assert _FakeCommand.calls[1].debug is True
    rc, out, err = run(["fake", "notint"], capsys)
    assert rc == 2 and "invalid int value" in error_line(err)


def test_registry_missing_module_is_an_error(capsys, monkeypatch):
    """A subcommand whose module cannot be imported fails loudly, never silently missing."""
    monkeypatch.setattr(cli, "COMMANDS", cli.COMMANDS + ("no_such_pkg.cli",))
    rc, out, err = run(["--help"], capsys)
    assert rc == 1
    assert "command module 'no_such_pkg.cli' failed to load: ModuleNotFoundError" in error_line(err)


def test_registry_broken_module_is_an_error(capsys, monkeypatch):
    broken = types.ModuleType("slung_test_broken_cmd")
    sys.modules["slung_test_broken_cmd"] = broken  # importable, but without add_parser
    monkeypatch.setattr(cli, "COMMANDS", cli.COMMANDS + ("slung_test_broken_cmd",))
    try:
        rc, out, err = run(["--help"], capsys)
    finally:
        del sys.modules["slung_test_broken_cmd"]
    assert rc == 1
    assert ("command module 'slung_test_broken_cmd' failed to load: AttributeError"
            in error_line(err))


def test_help_does_not_import_casadi():
    code = ("import sys; from slung import cli; rc = cli.main(['--help']); "
            "assert 'casadi' not in sys.modules, 'casadi imported'; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr


# ---------------------------------------------------------------------------
# the installed entry point (subprocess)
# ---------------------------------------------------------------------------

def _slung_cmd():
    exe = shutil.which("slung", path=os.path.dirname(sys.executable)) or shutil.which("slung")
    return [exe] if exe else [sys.executable, "-m", "slung.cli"]


def test_entry_point_subprocess(tmp_path):
    r = subprocess.run(_slung_cmd() + ["--version"], capture_output=True, text=True, timeout=60)
    import slung
    assert r.returncode == 0 and r.stdout.strip() == f"slung {slung.__version__}"
    bad = tmp_path / "bad.toml"
    bad.write_text(MISSION.replace("thrust_max = 12.0", "thrust_max = -12.0"))
    r = subprocess.run(_slung_cmd() + ["plan", str(bad), "-o", str(tmp_path / "o.csv")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 3
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("slung: error: ")
    assert "limits.thrust_max must be > thrust_min (0.5), got -12.0" in r.stderr
    assert r.stdout == "" and not (tmp_path / "o.csv").exists()


def test_module_entry_point_subprocess(tmp_path):
    r = subprocess.run([sys.executable, "-m", "slung.cli", "plan", str(tmp_path / "x.toml")],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 3
    assert r.stderr.strip() == f"slung: error: {tmp_path / 'x.toml'}: mission file not found"


# ---------------------------------------------------------------------------
# real planning
# ---------------------------------------------------------------------------

def test_plan_end_to_end_and_deterministic(tmp_path, monkeypatch, capsys, mission_file):
    """Plan a rest-to-rest hop twice: valid files, summary, byte-identical CSVs."""
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(["plan", mission_file], capsys)  # default output: hop.csv in cwd
    assert rc == 0, err
    assert "slung: iter 0 objective" in err  # progress on stderr
    traj = read_trajectory_files(tmp_path / "hop.csv")
    assert list(traj.samples)[: 14] == ["t", "xL", "vL", "aL", "xQ", "vQ", "q", "omega", "R",
                                        "Omega", "f", "M", "tension", "psi"]
    header = (tmp_path / "hop.csv").read_text().splitlines()[0].split(",")
    assert header[: len(CSV_COLUMNS)] == list(CSV_COLUMNS)
    s = traj.samples
    dur = traj.duration
    assert 0.5 < dur < 10.0 and s["t"][-1] == dur
    assert np.max(np.diff(s["t"])) <= 0.01 + 1e-12
    np.testing.assert_allclose(s["xL"][0], [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(s["xL"][-1], [3, 0, 0], atol=1e-9)
    lim = traj.sidecar["limits"]
    assert s["f"].max() <= lim["thrust_max"] and s["f"].min() >= lim["thrust_min"]
    assert s["tension"].min() >= lim["tension_min"]
    for needle in (f"duration     {dur:.4f} s", "thrust", "min tension", "Solve_Succeeded",
                   "hop.csv", "hop.json"):
        assert needle in out
    first = (tmp_path / "hop.csv").read_bytes()
    rc, out, err = run(["plan", mission_file, "-o", tmp_path / "again.csv", "--quiet"], capsys)
    assert rc == 0 and out == "" and err == ""
    assert (tmp_path / "again.csv").read_bytes() == first
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "again.csv", "again.json", "hop.csv", "hop.json", "hop.toml"]


def test_plan_plot_and_verify(tmp_path, capsys):
    """--plot writes OUT.png; --verify flies the written file: exit 0 if it passes, else 5."""
    rc, out, err = run(["plan", "--example", "rest_to_rest", "-o", tmp_path / "r.csv",
                        "--plot", "--verify"], capsys)
    png = tmp_path / "r.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "r.png" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.json", "r.png"]
    # the permissions of a normally created file (0666 minus the umask), not the owner-only
    # 0600 of the temporary files they are written through
    probe = tmp_path / "probe"
    probe.write_bytes(b"")
    normal = probe.stat().st_mode & 0o777
    probe.unlink()
    assert {n: (tmp_path / n).stat().st_mode & 0o777 for n in ("r.csv", "r.json", "r.png")} \
        == dict.fromkeys(("r.csv", "r.json", "r.png"), normal)
    if "verification PASSED" in out:
        assert rc == 0 and "slung: error" not in err
    else:
        assert "verification FAILED" in out or "SIMULATION_FAILED" in out
        assert rc == cli.EXIT_VERIFY_FAILED == 5
        assert error_line(err).startswith("slung: error: verification failed: ")


def test_ctrl_c_during_solve_exits_130_without_files(tmp_path):
    """SIGINT while Ipopt runs: exit 130 at once, one error line, nothing written."""
    import signal
    import time

    # As from a terminal: SIGINT unblocked and default-handled in the child, whatever the
    # test runner's own signal mask / dispositions are (both are inherited through exec).
    cmd = _slung_cmd() + ["plan", "--example", "aggressive", "-o", str(tmp_path / "a.csv")]
    launcher = ("import os, signal, sys; "
                "signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT]); "
                "signal.signal(signal.SIGINT, signal.SIG_DFL); "
                "os.execv(sys.argv[1], sys.argv[1:])")
    proc = subprocess.Popen([sys.executable, "-c", launcher] + cmd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path)
    try:
        lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # wait for the solver's first iteration
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            if "iter 0" in line:
                break
        assert any("iter 0" in ln for ln in lines), "".join(lines)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
        elapsed = time.monotonic() - t0
        rest = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert rc == 130
    assert elapsed < 10.0  # at once, not after the solve
    assert rest.strip().splitlines()[-1] == "slung: error: interrupted"
    assert list(tmp_path.iterdir()) == []


def test_plan_bytes_do_not_depend_on_the_blas_thread_count(tmp_path):
    """Same mission, same CSV bytes whatever the BLAS thread count (planner.ipopt pins
    CasADi's OpenBLAS under MUMPS to one thread unless the user sets it): a process with the
    variable unset (OpenBLAS then uses every core) and one with ``OPENBLAS_NUM_THREADS=1``
    (as Dask workers run). Before the pin the two differed at row 1 on a multi-core machine
    (63 vs 64 Ipopt iterations on rest_to_rest)."""
    if (os.cpu_count() or 1) < 2:
        pytest.skip("needs >= 2 cores for a multi-threaded BLAS")
    outs = []
    for name, threads in (("many", None), ("one", "1")):
        env = {k: v for k, v in os.environ.items()
               if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
        if threads:
            env["OPENBLAS_NUM_THREADS"] = threads
        out = tmp_path / f"{name}.csv"
        r = subprocess.run([sys.executable, "-m", "slung", "plan", "--example", "rest_to_rest",
                            "-o", str(out), "-q"], env=env, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
