"""Fuzz the mission TOML reader and the trajectory CSV/JSON reader.

Seeded random bytes and random mutations of valid files: the readers must either
succeed or raise an :class:`InvalidInputError` subclass with a one-line message --
never any other exception.  Bounded: a few hundred cases each, a few seconds.
"""

from __future__ import annotations

import json
import random
import re

import numpy as np
import pytest

from dynamics.errors import InvalidInputError, MissionError, TrajectoryFileError
from dynamics.flatness import FlatnessMap
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory
from slung.io.mission_toml import load_mission, mission_from_dict, mission_from_toml_string
from slung.io.trajectory_files import read_trajectory_files, write_trajectory_files

N_CASES = 300

VALID_TOML = """\
[vehicle]
quad_mass = 0.5
load_mass = 0.087
cable_length = 1.0
inertia = [[0.00232, 0.0, 0.0], [0.0, 0.00232, 0.0], [0.0, 0.0, 0.004]]
gravity = 9.81

[limits]
thrust_min = 0.5
thrust_max = 12.0
tension_min = 0.1
control_reserve = 0.1
max_body_rate = 12.0
max_tilt_deg = 60.0
max_cable_angle_deg = 60.0
max_load_speed = 6.0

[objective]
mode = "fixed_time"
duration = 4.0

[planner]
sample_dt = 0.01

[[waypoints]]
position = [0.0, 0.0, 0.0]
time = 0.0

[[waypoints]]
position = [1.0, 0.5, 0.2]
velocity = [1.0, 0.0, 0.0]
yaw = 0.5
time = 2.0

[[waypoints]]
position = [2.0, 1.0, 0.5]
time = 4.0

[[obstacles]]
center = [1.0, -0.6, 0.2]
radius = 0.3
"""

# tokens that are valid TOML values of the wrong kind, or edge values
TOKENS = ["nan", "inf", "-inf", "-1", "0", "0.0", "1e400", "true", "false", '"x"', "[]", "[1]",
          "[1, 2, 3]", "[[1, 2], [3]]", "{}", "{a = 1}", "1979-05-27", "-0.0", "1e-320",
          '"min_time"', '"fixed_time"', "[nan, 0, 0]", "9999999999999999999999", "0x10"]
PUNCT = list("[]{}=,.\"'#\n \t\\") + ["[[", "]]", '"""', "\x00", "\ufeff", "\u00e9"]


def _mutate_text(text: str, rng: random.Random) -> str:
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(7)
        if not text:
            text = rng.choice(PUNCT)
            continue
        i = rng.randrange(len(text))
        if op == 0:  # delete a span
            text = text[:i] + text[i + rng.randint(1, 8):]
        elif op == 1:  # insert punctuation
            text = text[:i] + rng.choice(PUNCT) + text[i:]
        elif op == 2:  # replace a value with a token
            lines = text.split("\n")
            k = rng.randrange(len(lines))
            if "=" in lines[k]:
                key = lines[k].split("=", 1)[0]
                lines[k] = f"{key}= {rng.choice(TOKENS)}"
            text = "\n".join(lines)
        elif op == 3:  # swap two lines
            lines = text.split("\n")
            a, b = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[a], lines[b] = lines[b], lines[a]
            text = "\n".join(lines)
        elif op == 4:  # duplicate a line (duplicate keys / tables)
            lines = text.split("\n")
            k = rng.randrange(len(lines))
            lines.insert(k, lines[k])
            text = "\n".join(lines)
        elif op == 5:  # drop a line
            lines = text.split("\n")
            del lines[rng.randrange(len(lines))]
            text = "\n".join(lines)
        else:  # perturb a digit
            digits = [j for j, c in enumerate(text) if c.isdigit()]
            if digits:
                j = rng.choice(digits)
                text = text[:j] + rng.choice("0123456789-.e") + text[j + 1:]
    return text


def _check_invalid(exc: BaseException, cls=InvalidInputError) -> None:
    assert isinstance(exc, cls), f"{type(exc).__name__}: {exc}"
    assert "\n" not in str(exc) and str(exc)


# Every mission error names WHERE the problem is, not only what kind it is: a field path
# (``limits.thrust_max``, ``waypoints[1].position``, a table ``[vehicle]``), an unknown key,
# or, for TOML syntax errors, the line and column (or the end of the document).
_SECTIONS = r"(?:vehicle|limits|objective|planner|waypoints|obstacles|name)"
_PATH = _SECTIONS + r"(?:\[\d+\])?(?:\.[A-Za-z_]\w*)*"
_MISSION_WHERE = re.compile(
    r"^(?:invalid TOML: .* \(at (?:line \d+, column \d+|end of document)\)$"
    r"|unknown key [^\s;]+[;( ]"
    rf"|(?:missing required key )?{_PATH}(?:[ :;(]|$)"
    rf"|\[{_PATH}\] )")
_PATH_TOKEN = re.compile(rf"(?<![\w.\[]){_PATH}")


def _check_names_field(msg: str, mutated=None) -> None:
    """``msg`` (without the source prefix) starts by naming the field; with ``mutated``
    (the paths a fuzz case changed) it names one of them or one of their tables."""
    assert _MISSION_WHERE.match(msg), f"error does not name the field: {msg!r}"
    if mutated is None or msg.startswith("unknown key "):
        return
    tokens = _PATH_TOKEN.findall(msg)
    ok = any(tok == m or tok.startswith((m + ".", m + "[")) or m.startswith((tok + ".", tok + "["))
             for tok in tokens for m in mutated)
    assert ok, f"error names {tokens}, the case changed {sorted(mutated)}: {msg!r}"


def test_valid_base_files_parse():
    m = mission_from_toml_string(VALID_TOML)
    assert len(m.waypoints) == 3 and m.planner_options == {"sample_dt": 0.01}


def test_fuzz_mission_mutations():
    rng = random.Random(20130512)
    outcomes = {"ok": 0, "error": 0}
    for _ in range(N_CASES):
        text = _mutate_text(VALID_TOML, rng)
        try:
            mission_from_toml_string(text, source="fuzz.toml")
            outcomes["ok"] += 1
        except MissionError as exc:
            _check_invalid(exc, MissionError)
            assert str(exc).startswith("fuzz.toml: ")
            _check_names_field(str(exc)[len("fuzz.toml: "):])
            outcomes["error"] += 1
    # the mutations must exercise both paths, mostly the error one
    assert outcomes["error"] > N_CASES // 2 and outcomes["ok"] > 0, outcomes


def test_fuzz_mission_random_bytes(tmp_path):
    rng = random.Random(7)
    path = tmp_path / "m.toml"
    for i in range(N_CASES):
        if i % 3 == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))
        elif i % 3 == 1:  # printable garbage, more likely to reach the TOML parser
            data = "".join(rng.choice("ab=[]{}.,\"' \n0123456789#") for _ in range(
                rng.randint(0, 200))).encode()
        else:  # a valid file with random bytes spliced in
            raw = VALID_TOML.encode()
            j = rng.randrange(len(raw))
            data = raw[:j] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 6))) + raw[j:]
        path.write_bytes(data)
        try:
            load_mission(path)
        except MissionError as exc:
            _check_invalid(exc, MissionError)
            msg = str(exc).split(": ", 1)[1]
            if not msg.startswith(("mission file is not UTF-8", "mission file is empty")):
                _check_names_field(msg)


def _random_value(rng: random.Random, depth: int = 0):
    choices = [None, True, 1, -1, 0.0, float("nan"), float("inf"), 1e300, "x", "min_time",
               [0.0, 0.0, 0.0], [1, 2], np.float64(2.0), np.array([1.0, 2.0, 3.0]),
               np.array([[1.0, 0, 0], [0, 1, 0]]), {"position": [0, 0, 0]}, {}, [],
               [[1, 0, 0], [0, 1, 0], [0, 0, 1]], object(), b"bytes", 10 ** 400]
    if depth < 2 and rng.random() < 0.2:
        return [_random_value(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    return rng.choice(choices)


def test_fuzz_mission_from_dict_structures():
    """The dict API gets non-TOML types too (numpy, None, objects, huge ints)."""
    import tomllib

    base = tomllib.loads(VALID_TOML)
    rng = random.Random(11)
    for _ in range(N_CASES):
        d = json.loads(json.dumps(base))
        mutated = set()          # the paths changed, as the errors spell them
        for _ in range(rng.randint(1, 3)):
            section = rng.choice(list(d))
            target = d[section]
            where = section
            if isinstance(target, list):
                items = target
                target = rng.choice(target) if target and rng.random() < 0.8 else d
                if target is d:
                    d[section] = _random_value(rng)
                    mutated.add(section)
                    continue
                where = f"{section}[{next(i for i, it in enumerate(items) if it is target)}]"
            if isinstance(target, dict) and target:
                key = rng.choice(list(target) + ["extra"])
                target[key] = _random_value(rng)
                mutated.add(f"{where}.{key}")
            else:
                d[section] = _random_value(rng)
                mutated.add(section)
        try:
            mission_from_dict(d)
        except MissionError as exc:
            _check_invalid(exc, MissionError)
            _check_names_field(str(exc), mutated)


# ---------------------------------------------------------------------------
# CSV / JSON
# ---------------------------------------------------------------------------

# Every CSV/sidecar error names where: a row, a column, a sidecar key, a position (line and
# column, byte), or it is about the file as a whole (the listed cases).
_CSV_WHERE = re.compile(
    r"\brow \d+\b|column '[^']+'|header column \d+|\bline \d+\b|\bbyte \d+\b"
    r"|^t (?:must|is) |^last t = |^sidecar (?:is missing the key '[\w.]+'|[a-z_]+(?:\.[a-z_]+)*"
    r" (?:must|is)|'[a-z_]+' must)|^sidecar must be a JSON object"
    r"|^trajectory CSV (?:is empty|has a header but no data rows)|^needs at least 2 samples"
    r"|^(?:trajectory CSV|sidecar JSON) not found|^is a directory")


def _check_csv_names_where(exc: BaseException) -> None:
    msg = str(exc).split(": ", 1)[1]      # after the file name
    assert _CSV_WHERE.search(msg), f"error does not say where: {msg!r}"

@pytest.fixture(scope="module")
def valid_pair(tmp_path_factory):
    v = VehicleParams.reference()
    t = np.linspace(0.0, 1.0, 21)
    s = FlatnessMap(v).at(CircularLoadTrajectory(duration=1.0), t)
    side = {"vehicle": v.to_dict(),
            "limits": {"thrust_min": 0.5, "thrust_max": 12.0, "tension_min": 0.0},
            "duration": 1.0,
            "solver": {"status": "analytic", "success": True, "iterations": 0,
                       "solve_time_s": 0.0, "objective": 1.0}}
    d = tmp_path_factory.mktemp("pair")
    write_trajectory_files(d / "v.csv", s, side)
    return (d / "v.csv").read_text(), (d / "v.json").read_text()


def test_fuzz_csv_mutations(tmp_path, valid_pair):
    csv_text, json_text = valid_pair
    rng = random.Random(42)
    outcomes = {"ok": 0, "error": 0}
    for i in range(N_CASES):
        c, j = csv_text, json_text
        if i % 4 == 3:
            j = _mutate_text(j, rng)
        else:
            c = _mutate_text(c, rng)
        (tmp_path / "f.csv").write_text(c, encoding="utf-8")
        (tmp_path / "f.json").write_text(j, encoding="utf-8")
        try:
            read_trajectory_files(tmp_path / "f.csv")
            outcomes["ok"] += 1
        except TrajectoryFileError as exc:
            _check_invalid(exc, TrajectoryFileError)
            _check_csv_names_where(exc)
            outcomes["error"] += 1
    assert outcomes["error"] > N_CASES // 2, outcomes


def test_fuzz_csv_random_bytes(tmp_path, valid_pair):
    csv_text, json_text = valid_pair
    rng = random.Random(3)
    (tmp_path / "r.json").write_text(json_text)
    for i in range(N_CASES):
        if i % 2 == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
            target = "r.csv"
        else:
            raw = (csv_text if i % 4 == 1 else json_text).encode()
            k = rng.randrange(len(raw))
            data = raw[:k] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 6))) + raw[k:]
            target = "r.csv" if i % 4 == 1 else "r.json"
        (tmp_path / target).write_bytes(data)
        try:
            read_trajectory_files(tmp_path / "r.csv")
        except TrajectoryFileError as exc:
            _check_invalid(exc, TrajectoryFileError)
            _check_csv_names_where(exc)
        finally:
            (tmp_path / "r.json").write_text(json_text)
            (tmp_path / "r.csv").write_text(csv_text)
