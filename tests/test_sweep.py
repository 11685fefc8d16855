"""``slung sweep`` (Monte-Carlo flight certificates on Dask) and ``slung plan --out-dir``.

The sweeps run for real: a LocalCluster of 2 (and 1) worker processes started by the CLI,
and an existing cluster (``dask scheduler`` + ``dask worker`` subprocesses on 127.0.0.1).
The plan is rest_to_rest (1.87 s of flight, ~0.1 s per flight with the compiled simulator).
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import slung.verify
from slung import cli
from slung.sweep import (
    SAMPLE_KEYS,
    Perturbations,
    clopper_pearson,
    error_quantiles,
    flight_spec,
    sample_flights,
)

REPO = Path(__file__).resolve().parents[1]
SLUNG = [sys.executable, "-m", "slung.cli"]
#: Mixed outcomes: |load mass error| above ~11 % exceeds 5 cm on rest_to_rest.
MIXED = ["--samples", "8", "--seed", "7", "--load-mass-error", "0.3", "--cable-length-error",
         "0.05", "--inertia-error", "0.1", "--position-offset", "0.02",
         "--attitude-offset-deg", "3"]
SUMMARY_KEYS = {"flights", "passed", "failed", "success_rate", "confidence_method",
                "confidence_level", "success_rate_lower", "success_rate_upper",
                "max_error_quantiles", "wall_time_s", "setup_time_s", "flights_per_second",
                "flights_per_second_per_core", "cores", "workers", "seed", "perturbations",
                "worst"}


def _run(argv, timeout=180):
    return subprocess.run(SLUNG + [str(a) for a in argv], capture_output=True, text=True,
                          timeout=timeout)


def _error_lines(err: str) -> list[str]:
    assert "Traceback" not in err, err
    return [ln for ln in err.splitlines() if ln.startswith("slung: error: ")]


@pytest.fixture(scope="module")
def plan_csv(tmp_path_factory, example_plan):
    return example_plan("rest_to_rest", tmp_path_factory.mktemp("sweep"), "rr")


def _sweep(plan_csv, name, *argv):
    js, png = plan_csv.parent / f"{name}.json", plan_csv.parent / f"{name}.png"
    t0 = time.perf_counter()
    r = _run(["sweep", plan_csv, *MIXED, "--json", js, "--plot", png, *argv])
    return r, json.loads(js.read_text()) if js.exists() else None, png, time.perf_counter() - t0


@pytest.fixture(scope="module")
def local_run(plan_csv):
    """The mixed sweep on a local cluster of 2 worker processes started by the CLI."""
    return _sweep(plan_csv, "local", "--workers", "2")


@pytest.fixture(scope="module")
def external_run(plan_csv, dask_cluster):
    """The same sweep on the existing 1-worker cluster, in batches of 3 flights."""
    return _sweep(plan_csv, "external", "--scheduler", dask_cluster, "--batch-size", "3")


# ---------------------------------------------------------------------------- sampling, stats

def test_flights_are_seed_sequence_children():
    bounds = Perturbations(load_mass_error=0.2, cable_length_error=0.1, inertia_error=0.3,
                           position_offset=0.05, attitude_offset_deg=10.0)
    flights = sample_flights(50, 123, bounds)
    children = np.random.SeedSequence(123).spawn(50)
    for i in (0, 7, 49):
        rng = np.random.default_rng(children[i])
        u, r, seed = rng.uniform(-1, 1, 3), rng.uniform(0, 1, 2), int(rng.integers(0, 2 ** 31))
        f = flights[i]
        assert f.index == i and f.seed == seed
        assert (f.load_mass_error, f.cable_length_error, f.inertia_error) == \
            (0.2 * u[0], 0.1 * u[1], 0.3 * u[2])
        assert (f.position_offset, f.attitude_offset_deg) == (0.05 * r[0], 10.0 * r[1])
        assert flight_spec(123, i, bounds) == f          # alone, without the other flights
    assert sample_flights(60, 123, bounds)[:50] == flights
    only_mass = sample_flights(50, 123, Perturbations(load_mass_error=0.2))
    assert [f.seed for f in only_mass] == [f.seed for f in flights]    # same streams
    assert all(f.cable_length_error == 0.0 and f.position_offset == 0.0 for f in only_mass)
    assert sample_flights(5, 124, bounds) != flights[:5]


def test_clopper_pearson_and_quantiles():
    assert clopper_pearson(10, 10) == pytest.approx((0.6915029, 1.0), abs=1e-6)
    assert clopper_pearson(0, 10) == pytest.approx((0.0, 0.3084971), abs=1e-6)
    assert clopper_pearson(5, 10) == pytest.approx((0.1870860, 0.8129140), abs=1e-6)
    assert clopper_pearson(1000, 1000)[0] == pytest.approx(0.025 ** (1 / 1000), rel=1e-12)
    q = error_quantiles([float(v) for v in range(1, 101)])
    assert q == {"p50": 50.0, "p90": 90.0, "p99": 99.0, "max": 100.0}
    assert error_quantiles([1.0, None])["max"] == float("inf")   # a failed simulation


def test_verify_without_monitor_same_verdict_and_inertia_error(plan_csv):
    from dynamics.errors import InvalidInputError
    from slung.verify import VerifyOptions, load_flight_file, verify

    kw = load_flight_file(plan_csv)
    opts = VerifyOptions(load_mass_error=0.15, inertia_error=0.3, position_offset=0.01, seed=3)
    full = verify(options=opts, **kw)
    light = verify(options=opts, monitor=False, **kw)
    assert (light.status, light.message) == (full.status, full.message)
    for key in ("load_error_max", "load_error_max_settled", "load_error_final"):
        assert light.metrics[key] == full.metrics[key]
    assert np.isnan(light.metrics["Psi_R_max"]) and light.monitor == {}
    nominal_inertia = verify(options=opts.replace(inertia_error=0.0), monitor=False, **kw)
    assert nominal_inertia.metrics["load_error_max"] != light.metrics["load_error_max"]
    with pytest.raises(InvalidInputError, match="inertia_error must be in"):
        VerifyOptions(inertia_error=-1.0)
    with pytest.raises(InvalidInputError, match="jit must be True or False"):
        VerifyOptions(jit=1)


# ---------------------------------------------------------------------------- local cluster

def test_local_cluster_two_workers_json_plot_and_exit_5(local_run):
    r, doc, png, wall = local_run
    assert r.returncode == 5, r.stderr
    errors = _error_lines(r.stderr)
    assert len(errors) == 1 and "sweep failed" in errors[0]
    assert "8/8 flights (100%)" in r.stderr and "flights/s" in r.stderr       # progress
    assert "sweep FAILED" in r.stdout and "Clopper-Pearson" in r.stdout
    assert "flights/s/core" in r.stdout and "slung verify " in r.stdout
    s = doc["summary"]
    assert SUMMARY_KEYS <= set(s)
    assert s["flights"] == 8 and 0 < s["passed"] < 8 and s["workers"] == 2 and s["cores"] == 2
    assert s["success_rate"] == s["passed"] / 8
    lo, hi = clopper_pearson(s["passed"], 8)
    assert (s["success_rate_lower"], s["success_rate_upper"]) == (lo, hi)
    assert s["confidence_method"] == "clopper-pearson" and s["confidence_level"] == 0.95
    assert set(s["max_error_quantiles"]) == {"p50", "p90", "p99", "max"}
    assert s["flights_per_second_per_core"] > 0 and s["wall_time_s"] > 0
    samples = doc["samples"]
    assert [x["index"] for x in samples] == list(range(8))        # seed order
    for x in samples:
        assert tuple(x) == SAMPLE_KEYS
        assert isinstance(x["max_error"], float) and isinstance(x["passed"], bool)
        assert x["passed"] == (x["max_error"] <= 0.05)
    assert s["max_error_quantiles"]["max"] == max(x["max_error"] for x in samples)
    expected = sample_flights(8, 7, Perturbations(0.3, 0.05, 0.1, 0.02, 3.0))
    assert [x["seed"] for x in samples] == [f.seed for f in expected]
    assert [x["load_mass_error"] for x in samples] == [f.load_mass_error for f in expected]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    print(f"2-worker sweep: {wall:.1f} s")


def test_same_results_for_one_and_two_workers(local_run, external_run):
    (r2, d2, _, w2), (r1, d1, _, w1) = local_run, external_run
    assert r1.returncode == r2.returncode == 5, r1.stderr
    assert d1["summary"]["workers"] == 1 and d1["summary"]["batch_size"] == 3
    assert d2["summary"]["workers"] == 2 and d2["summary"]["batch_size"] == 1
    assert d1["samples"] == d2["samples"]
    assert d1["summary"]["worst"] == d2["summary"]["worst"]
    print(f"sweeps: 2 local workers {w2:.1f} s, 1 existing worker {w1:.1f} s")


def test_worst_flight_reproduces_with_slung_verify(local_run, monkeypatch, capsys):
    doc = local_run[1]
    worst = doc["summary"]["worst"][0]
    sample = doc["samples"][worst["index"]]
    argv = shlex.split(worst["command"])
    assert argv[:2] == ["slung", "verify"] and f"--seed={sample['seed']}" in argv
    reports = []
    real = slung.verify.verify_file

    def spy(*a, **k):
        reports.append(real(*a, **k))
        return reports[-1]

    monkeypatch.setattr(slung.verify, "verify_file", spy)
    rc = cli.main(argv[1:])
    capsys.readouterr()
    assert rc == (0 if sample["passed"] else 5)
    assert reports[0].metrics["load_error_max_settled"] == sample["max_error"]   # bit for bit
    assert reports[0].options.load_mass_error == sample["load_mass_error"]


# ---------------------------------------------------------------------------- bad command lines

@pytest.mark.parametrize("argv, code, text", [
    (["--samples", "0"], 2, "--samples: expected an integer >= 1"),
    (["--load-mass-error", "1.5"], 2, "--load-mass-error: expected a fraction in [0, 1)"),
    (["--attitude-offset-deg", "200"], 2, "expected an angle in [0, 180) deg"),
    (["--position-offset", "-1"], 2, "expected a distance >= 0 m"),
    (["--scheduler", "localhost:8786"], 2, "expected an address like tcp://HOST:PORT"),
    (["--workers", "0"], 2, "--workers: expected an integer >= 1"),
    (["--bogus"], 2, "unrecognized arguments: --bogus"),
    (["--dt", "0.5"], 3, "VerifyOptions.dt must be in"),
    (["--json", "/nonexistent/dir/o.json"], 3, "--json: directory /nonexistent/dir"),
])
def test_bad_options_one_line(plan_csv, capsys, argv, code, text):
    rc = cli.main(["sweep", str(plan_csv), *argv])
    out, err = capsys.readouterr()
    lines = _error_lines(err)
    assert rc == code and len(lines) == 1 and text in lines[0], err
    assert out == ""


def test_bad_plan_is_invalid_input(tmp_path, capsys):
    rc = cli.main(["sweep", str(tmp_path / "missing.csv"), "--samples", "2"])
    lines = _error_lines(capsys.readouterr().err)
    assert rc == 3 and len(lines) == 1 and "missing.csv" in lines[0]


@pytest.mark.parametrize("argv, text", [
    (["plan", "a.toml", "b.toml"], "several missions need --out-dir DIR"),
    (["plan", "a.toml", "--out-dir", "d", "-o", "x.csv"], "-o/--output plans one mission"),
    (["plan", "a.toml", "--workers", "2"], "--scheduler and --workers are for batch planning"),
])
def test_plan_batch_usage_errors(capsys, argv, text):
    rc = cli.main(argv)
    lines = _error_lines(capsys.readouterr().err)
    assert rc == 2 and len(lines) == 1 and text in lines[0]


def test_sweep_is_a_registered_command(capsys):
    assert cli.main(["--help"]) == 0 and "sweep" in capsys.readouterr().out
    assert "slung.cli.sweep" in cli.COMMANDS


# ---------------------------------------------------------------------------- existing cluster

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=15)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """``dask scheduler`` + ``dask worker`` (1 process, 1 thread) on a free local port."""
    log = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "dask"]
    procs = []
    try:
        procs.append(subprocess.Popen(
            dask + ["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                    "--idle-timeout", "300"],
            stdout=subprocess.DEVNULL, stderr=open(log / "scheduler.log", "w")))
        procs.append(subprocess.Popen(
            dask + ["worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                    "--death-timeout", "60"],
            stdout=subprocess.DEVNULL, stderr=open(log / "worker.log", "w")))
        from dask.distributed import Client

        with Client(address, timeout=60) as c:     # up, with its worker
            c.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)


def test_sweep_on_an_existing_scheduler(plan_csv, dask_cluster, tmp_path):
    js = tmp_path / "ext.json"
    r = _run(["sweep", plan_csv, "--samples", "4", "--load-mass-error", "0.02",
              "--position-offset", "0.005", "--scheduler", dask_cluster, "--json", js])
    assert r.returncode == 0, r.stderr
    assert _error_lines(r.stderr) == [] and "sweep PASSED: 4/4" in r.stdout
    s = json.loads(js.read_text())["summary"]
    assert s["scheduler"] == dask_cluster and s["workers"] == 1 and s["passed"] == 4


def test_sweep_in_mujoco_on_an_existing_scheduler(plan_csv, dask_cluster, tmp_path):
    """``--engine mujoco``: every flight in MuJoCo (four rotor actuators: the example has the
    reference rotor model); the reproduce command names the engine."""
    js = tmp_path / "mj.json"
    r = _run(["sweep", plan_csv, "--samples", "2", "--load-mass-error", "0.02",
              "--engine", "mujoco", "--scheduler", dask_cluster, "--json", js, "--worst", "1"])
    assert r.returncode == 0, r.stderr
    assert "sweep PASSED: 2/2" in r.stdout and "--engine=mujoco" in r.stdout
    assert json.loads(js.read_text())["summary"]["passed"] == 2


def test_batch_planning_on_an_existing_scheduler(plan_csv, dask_cluster, tmp_path):
    text = (REPO / "slung/io/missions/rest_to_rest.toml").read_text()
    good, infeasible, bad = tmp_path / "hop.toml", tmp_path / "weak.toml", tmp_path / "bad.toml"
    good.write_text(text)
    infeasible.write_text(text.replace("thrust_max = 12.0", "thrust_max = 3.0"))
    bad.write_text("[vehicle]\nquad_mass = -1\n")
    out = tmp_path / "plans"
    r = _run(["plan", good, infeasible, bad, "--out-dir", out, "--scheduler", dask_cluster])
    assert r.returncode == 4, r.stderr                 # the first failed mission's code
    lines = _error_lines(r.stderr)
    assert len(lines) == 2
    assert "bad.toml" in lines[0] and "weak.toml: infeasible: hover thrust" in lines[1]
    duration = json.loads(plan_csv.with_suffix(".json").read_text())["duration"]
    assert f"hop: duration {duration:.4f} s" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["hop.csv", "hop.json"]   # nothing else
    assert (out / "hop.csv").read_bytes() == plan_csv.read_bytes()            # = slung plan


# ---------------------------------------------------------------------------- Ctrl-C

def _session_processes(sid: int) -> list[int]:
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            pids.append(int(stat.parent.name))
    return pids


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_ctrl_c_cancels_and_closes_the_local_cluster(plan_csv):
    proc = subprocess.Popen(SLUNG + ["sweep", str(plan_csv), "--samples", "400", "--workers",
                                     "1", "--batch-size", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        seen = ""
        while time.monotonic() < deadline:       # wait until the tasks are submitted
            line = proc.stderr.readline()
            seen += line
            if "400 flights of" in line or not line:
                break
        assert "400 flights of" in seen, seen
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)       # Ctrl-C: the whole foreground group
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=15)
    assert proc.returncode == 130, err
    assert _error_lines(seen + err) == ["slung: error: interrupted"] and out == ""
    time.sleep(0.5)
    assert _session_processes(proc.pid) == []    # no worker process left behind
