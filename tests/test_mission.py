"""Mission parsing and validation (planner/mission.py), bad inputs through the real CLI."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from dynamics.errors import InvalidInputError, MissionError
from dynamics.params import VehicleParams
from slung import cli
from slung.io.mission_toml import (
    HOVER_CLEARANCE,
    Limits,
    Mission,
    Objective,
    Obstacle,
    Waypoint,
    load_mission,
    mission_from_dict,
    mission_from_toml_string,
    mission_to_dict,
    mission_to_toml_string,
)

# A valid mission exercising every key of the spec.  Each bad case below edits
# exactly one fragment of it (the test asserts the fragment is present, so a case
# can never silently test the valid file).
VALID = """\
[vehicle]
quad_mass = 0.5
load_mass = 0.1
cable_length = 1.0
inertia = [0.0023, 0.0023, 0.004]
gravity = 9.81

[limits]
thrust_min = 0.5
thrust_max = 12.0
tension_min = 0.0
control_reserve = 0.1
max_body_rate = 12.0
max_tilt_deg = 60.0
max_cable_angle_deg = 60.0
max_load_speed = 6.0

[objective]
mode = "min_time"

[[waypoints]]
position = [0.0, 0.0, 0.0]

[[waypoints]]
position = [1.0, 0.0, 0.5]
velocity = [1.0, 0.0, 0.0]
yaw = 0.3

[[waypoints]]
position = [2.0, 1.0, 0.5]

[[obstacles]]
center = [1.0, 1.5, 0.2]
radius = 0.3
"""


def edit(old: str, new: str, count: int = 1) -> str:
    assert VALID.count(old) >= 1, f"fragment {old!r} not in the valid mission"
    return VALID.replace(old, new, count)


WP1 = "position = [1.0, 0.0, 0.5]\nvelocity = [1.0, 0.0, 0.0]\nyaw = 0.3"
OBS = "center = [1.0, 1.5, 0.2]\nradius = 0.3"

# (id, mission text, distinctive fragments of the one-line message)
BAD_MISSIONS = [
    ("malformed-toml", edit("quad_mass = 0.5", "quad_mass = = 0.5"),
     ["invalid TOML", "line 2"]),
    ("unterminated-array", edit("inertia = [0.0023, 0.0023, 0.004]", "inertia = [0.0023,"),
     ["invalid TOML", "line"]),
    ("unknown-top-key", edit("[vehicle]", "[vehicel]"),
     ["unknown key vehicel", "did you mean 'vehicle'", "allowed keys"]),
    ("unknown-vehicle-key", edit("quad_mass = 0.5", "quad_mas = 0.5"),
     ["unknown key vehicle.quad_mas", "did you mean 'quad_mass'", "cable_length"]),
    ("unknown-limits-key", edit("thrust_max = 12.0", "thrust_maxx = 12.0"),
     ["unknown key limits.thrust_maxx", "did you mean 'thrust_max'"]),
    ("unknown-objective-key", edit('mode = "min_time"', 'mode = "min_time"\nduraton = 3.0'),
     ["unknown key objective.duraton", "did you mean 'duration'"]),
    ("unknown-waypoint-key", edit("yaw = 0.3", "yaw = 0.3\nspeed = 2.0"),
     ["unknown key waypoints[1].speed", "allowed keys", "velocity"]),
    ("unknown-obstacle-key", edit("radius = 0.3", "radious = 0.3"),
     ["unknown key obstacles[0].radious", "did you mean 'radius'"]),
    ("missing-vehicle-key", edit("load_mass = 0.1\n", ""),
     ["missing required key vehicle.load_mass"]),
    ("missing-thrust-max", edit("thrust_max = 12.0\n", ""),
     ["missing required key limits.thrust_max"]),
    ("missing-limits-table", VALID.split("[limits]")[0] + "[objective]" +
     VALID.split("[objective]")[1], ["missing required key limits"]),
    ("missing-waypoint-position", edit(WP1, "velocity = [1.0, 0.0, 0.0]"),
     ["missing required key waypoints[1].position"]),
    ("missing-obstacle-radius", edit(OBS, "center = [1.0, 1.5, 0.2]"),
     ["missing required key obstacles[0].radius"]),
    ("string-mass", edit("quad_mass = 0.5", 'quad_mass = "0.5"'),
     ["vehicle.quad_mass must be a number", "'0.5'"]),
    ("bool-thrust", edit("thrust_max = 12.0", "thrust_max = true"),
     ["limits.thrust_max must be a number", "True"]),
    ("nan-thrust", edit("thrust_min = 0.5", "thrust_min = nan"),
     ["limits.thrust_min must be finite", "nan"]),
    ("inf-cable", edit("cable_length = 1.0", "cable_length = inf"),
     ["vehicle.cable_length must be finite", "inf"]),
    ("zero-load-mass", edit("load_mass = 0.1", "load_mass = 0.0"),
     ["vehicle.load_mass must be > 0", "0.0"]),
    ("negative-quad-mass", edit("quad_mass = 0.5", "quad_mass = -0.5"),
     ["vehicle.quad_mass must be > 0", "-0.5"]),
    ("negative-cable", edit("cable_length = 1.0", "cable_length = -1"),
     ["vehicle.cable_length must be > 0"]),
    ("zero-gravity", edit("gravity = 9.81", "gravity = 0"), ["vehicle.gravity must be > 0"]),
    ("inertia-not-pd", edit("[0.0023, 0.0023, 0.004]", "[0.0023, -0.0023, 0.004]"),
     ["vehicle.inertia must be positive definite"]),
    ("inertia-asymmetric",
     edit("[0.0023, 0.0023, 0.004]", "[[0.0023, 0.001, 0], [0, 0.0023, 0], [0, 0, 0.004]]"),
     ["vehicle.inertia must be symmetric"]),
    ("inertia-shape", edit("[0.0023, 0.0023, 0.004]", "[0.0023, 0.0023]"),
     ["vehicle.inertia must be 3 numbers (diagonal) or a 3x3"]),
    ("inertia-strings", edit("[0.0023, 0.0023, 0.004]", '["a", "b", "c"]'),
     ["vehicle.inertia must be 3 numbers"]),
    ("thrust-min-above-max", edit("thrust_min = 0.5", "thrust_min = 13.0"),
     ["limits.thrust_max must be > thrust_min (13.0)", "12.0"]),
    ("thrust-min-negative", edit("thrust_min = 0.5", "thrust_min = -0.1"),
     ["limits.thrust_min must be >= 0", "-0.1"]),
    ("tension-min-negative", edit("tension_min = 0.0", "tension_min = -1.0"),
     ["limits.tension_min must be >= 0", "-1.0"]),
    ("reserve-half", edit("control_reserve = 0.1", "control_reserve = 0.5"),
     ["limits.control_reserve must be in [0, 0.5)", "0.5"]),
    ("reserve-negative", edit("control_reserve = 0.1", "control_reserve = -0.01"),
     ["limits.control_reserve must be in [0, 0.5)"]),
    ("body-rate-zero", edit("max_body_rate = 12.0", "max_body_rate = 0"),
     ["limits.max_body_rate must be > 0"]),
    ("tilt-180", edit("max_tilt_deg = 60.0", "max_tilt_deg = 180"),
     ["limits.max_tilt_deg must be in (0, 180) degrees", "180"]),
    ("cable-angle-negative", edit("max_cable_angle_deg = 60.0", "max_cable_angle_deg = -5.0"),
     ["limits.max_cable_angle_deg must be in (0, 180)"]),
    ("load-speed-negative", edit("max_load_speed = 6.0", "max_load_speed = -6.0"),
     ["limits.max_load_speed must be > 0"]),
    ("one-waypoint", VALID.split("[[waypoints]]")[0] + "[[waypoints]]\nposition = [0, 0, 0]\n",
     ["waypoints needs at least 2 entries", "got 1"]),
    ("waypoints-not-tables", "waypoints = [1, 2]\n" + VALID.split("[[waypoints]]")[0],
     ["waypoints[0] must be a table"]),
    ("duplicate-waypoints", edit("position = [1.0, 0.0, 0.5]", "position = [0.0, 0.0, 0.0]"),
     ["waypoints[1].position [0, 0, 0] duplicates waypoints[0]"]),
    ("position-two-numbers", edit("position = [1.0, 0.0, 0.5]", "position = [1.0, 0.0]"),
     ["waypoints[1].position must be 3 numbers"]),
    ("times-not-increasing",
     edit("position = [0.0, 0.0, 0.0]", "position = [0.0, 0.0, 0.0]\ntime = 0.0")
     .replace("yaw = 0.3", "yaw = 0.3\ntime = 2.0")
     .replace("position = [2.0, 1.0, 0.5]", "position = [2.0, 1.0, 0.5]\ntime = 1.5"),
     ["waypoints[2].time must be > waypoints[1].time (2.0)", "1.5"]),
    ("first-time-not-zero", edit("position = [0.0, 0.0, 0.0]",
                                 "position = [0.0, 0.0, 0.0]\ntime = 0.5"),
     ["waypoints[0].time must be 0", "0.5"]),
    ("negative-time", edit("yaw = 0.3", "yaw = 0.3\ntime = -1.0"),
     ["waypoints[1].time must be >= 0", "-1.0"]),
    ("velocity-two-numbers", edit("velocity = [1.0, 0.0, 0.0]", "velocity = [1.0, 0.0]"),
     ["waypoints[1].velocity must be 3 numbers", "[1.0, 0.0]"]),
    ("velocity-string", edit("velocity = [1.0, 0.0, 0.0]", 'velocity = "fast"'),
     ["waypoints[1].velocity must be 3 numbers", "'fast'"]),
    ("velocity-above-limit", edit("velocity = [1.0, 0.0, 0.0]", "velocity = [7.0, 0.0, 0.0]"),
     ["waypoints[1].velocity", "above limits.max_load_speed (6.0)"]),
    ("yaw-string", edit("yaw = 0.3", 'yaw = "north"'), ["waypoints[1].yaw must be a number"]),
    ("fixed-time-no-duration", edit('mode = "min_time"', 'mode = "fixed_time"'),
     ["objective.duration is required", "fixed_time"]),
    ("fixed-time-zero-duration", edit('mode = "min_time"', 'mode = "fixed_time"\nduration = 0.0'),
     ["objective.duration must be > 0", "0.0"]),
    ("fixed-time-goal-time", edit('mode = "min_time"', 'mode = "fixed_time"\nduration = 4.0')
     .replace("position = [2.0, 1.0, 0.5]", "position = [2.0, 1.0, 0.5]\ntime = 3.0"),
     ["waypoints[2].time (the goal) must equal objective.duration (4.0)"]),
    ("unknown-mode", edit('mode = "min_time"', 'mode = "mintime"'),
     ["objective.mode must be one of 'min_time', 'fixed_time'", "'mintime'",
      "did you mean 'min_time'"]),
    ("smoothness-order", edit('mode = "min_time"', 'mode = "min_time"\nsmoothness_order = 9'),
     ["objective.smoothness_order must be one of 2, 3, 4, 5, 6", "9"]),
    ("waypoint-inside-obstacle", edit(OBS, "center = [1.0, 0.1, 0.5]\nradius = 0.3"),
     ["waypoints[1].position [1, 0, 0.5] is inside obstacles[0]"]),
    ("waypoint-within-clearance", edit(OBS, "center = [1.0, 0.33, 0.5]\nradius = 0.3"),
     ["waypoints[1].position [1, 0, 0.5] is 0.03 m from the surface of obstacles[0]",
      "closer than the clearance 0.05 m"]),
    ("start-hover-volume", edit(OBS, "center = [0.2, 0.0, 0.6]\nradius = 0.2"),
     ["obstacles[0]", "overlaps the start hover volume of waypoints[0]"]),
    ("goal-hover-volume", edit(OBS, "center = [2.0, 1.0, 1.5]\nradius = 0.1"),
     ["obstacles[0]", "overlaps the goal hover volume of waypoints[2]"]),
    ("obstacle-radius-zero", edit("radius = 0.3", "radius = 0.0"),
     ["obstacles[0].radius must be > 0"]),
    ("obstacle-center-short", edit("center = [1.0, 1.5, 0.2]", "center = [1.0, 1.5]"),
     ["obstacles[0].center must be 3 numbers"]),
    ("planner-not-table", "planner = 3\n" + VALID, ["[planner] must be a table", "3"]),
    ("name-empty", 'name = ""\n' + VALID, ["name must be a non-empty string"]),
]


def run_cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(err: str, fragments) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("slung: error: "), err
    assert "Traceback" not in err
    for frag in fragments:
        assert frag in lines[0], f"{frag!r} not in {lines[0]!r}"


def test_table_has_enough_cases():
    assert len(BAD_MISSIONS) >= 30
    assert len({c[0] for c in BAD_MISSIONS}) == len(BAD_MISSIONS)
    mission_from_toml_string(VALID)  # the base mission itself is valid


@pytest.mark.parametrize("text,fragments", [c[1:] for c in BAD_MISSIONS],
                         ids=[c[0] for c in BAD_MISSIONS])
def test_bad_mission_through_cli(tmp_path, capsys, monkeypatch, text, fragments):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    rc, out, err = run_cli(["plan", path, "-o", tmp_path / "out.csv"], capsys)
    assert rc == cli.EXIT_INVALID == 3
    assert_one_line_error(err, [str(path)] + list(fragments))
    assert out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]  # nothing written


@pytest.mark.parametrize("text,fragments", [c[1:] for c in BAD_MISSIONS],
                         ids=[c[0] for c in BAD_MISSIONS])
def test_bad_mission_api(text, fragments):
    with pytest.raises(MissionError) as info:
        mission_from_toml_string(text, source="m.toml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("m.toml: ")
    for frag in fragments:
        assert frag in msg
    assert isinstance(info.value, InvalidInputError) and isinstance(info.value, ValueError)


def test_file_errors_through_cli(tmp_path, capsys):
    rc, out, err = run_cli(["plan", tmp_path / "nope.toml", "-o", tmp_path / "o.csv"], capsys)
    assert rc == 3
    assert_one_line_error(err, ["nope.toml: mission file not found"])
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(VALID.replace("[vehicle]", "# caf\xe9\n[vehicle]").encode("latin-1"))
    rc, out, err = run_cli(["plan", bad, "-o", tmp_path / "o.csv"], capsys)
    assert rc == 3
    assert_one_line_error(err, ["latin1.toml: mission file is not UTF-8 text"])
    rc, out, err = run_cli(["plan", tmp_path, "-o", tmp_path / "o.csv"], capsys)
    assert rc == 3
    assert_one_line_error(err, ["is a directory"])
    assert not (tmp_path / "o.csv").exists() and not (tmp_path / "o.json").exists()


def test_infeasible_hover_through_cli(tmp_path, capsys):
    # (m_Q + m_L) g = 5.886 N > thrust_upper = 6 - 0.1 (6 - 0.5) = 5.45 N
    path = tmp_path / "heavy.toml"
    path.write_text(edit("thrust_max = 12.0", "thrust_max = 6.0"), encoding="utf-8")
    rc, out, err = run_cli(["plan", path, "-o", tmp_path / "out.csv", "--quiet"], capsys)
    assert rc == cli.EXIT_INFEASIBLE == 4
    assert_one_line_error(err, ["infeasible", "hover thrust", "5.886 N", "5.45 N",
                                "worst violation: thrust_upper"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["heavy.toml"]


# ---------------------------------------------------------------------------
# the parsed mission
# ---------------------------------------------------------------------------

def test_valid_mission_fields(tmp_path):
    path = tmp_path / "hop.toml"
    path.write_text(VALID, encoding="utf-8")
    m = load_mission(path)
    assert m.name == "hop"
    assert m.vehicle == VehicleParams(0.5, 0.1, 1.0, [0.0023, 0.0023, 0.004], 9.81)
    np.testing.assert_array_equal(m.vehicle.inertia, np.diag([0.0023, 0.0023, 0.004]))
    assert m.limits == Limits(0.5, 12.0, 0.0, 0.1, 12.0, 60.0, 60.0, 6.0)
    assert m.objective == Objective("min_time", None, 4)
    assert len(m.waypoints) == 3 and isinstance(m.waypoints, tuple)
    np.testing.assert_array_equal(m.waypoints[1].velocity, [1.0, 0.0, 0.0])
    assert m.waypoints[1].yaw == 0.3 and m.waypoints[0].velocity is None
    assert m.obstacles == (Obstacle([1.0, 1.5, 0.2], 0.3),)
    assert m.start is m.waypoints[0] and m.goal is m.waypoints[-1]
    assert m.planner_options == {}
    # control reserve: 10 % of the 11.5 N span at each end
    assert math.isclose(m.limits.thrust_lower, 0.5 + 1.15)
    assert math.isclose(m.limits.thrust_upper, 12.0 - 1.15)


def test_defaults_and_minimal_mission():
    text = """
        [vehicle]
        quad_mass = 1
        load_mass = 1
        cable_length = 2
        inertia = [[0.01, 0.001, 0], [0.001, 0.01, 0], [0, 0, 0.02]]
        [limits]
        thrust_min = 0
        thrust_max = 40
        [[waypoints]]
        position = [0, 0, 0]
        [[waypoints]]
        position = [1, 0, 0]
    """
    m = mission_from_toml_string(text)
    assert m.vehicle.gravity == 9.81 and m.vehicle.quad_mass == 1.0
    assert isinstance(m.vehicle.quad_mass, float)
    assert m.limits.tension_min == 0.0 and m.limits.control_reserve == 0.1
    assert m.limits.max_tilt_deg is None and m.limits.max_load_speed is None
    assert m.objective.mode == "min_time" and m.objective.duration is None
    assert m.obstacles == () and m.name == "mission"


def test_round_trip_dict_and_toml():
    m = mission_from_toml_string('name = "hop"\n[planner]\nsample_dt = 0.005\n' + VALID)
    assert m.planner_options == {"sample_dt": 0.005}
    d = mission_to_dict(m)
    assert mission_from_dict(d) == m
    text = mission_to_toml_string(m)
    assert mission_from_toml_string(text) == m
    assert mission_to_toml_string(mission_from_toml_string(text)) == text
    # fixed-time with waypoint times, 3x3 inertia, every optional key
    ft = edit('mode = "min_time"', 'mode = "fixed_time"\nduration = 4.0\nsmoothness_order = 3')
    ft = ft.replace("position = [0.0, 0.0, 0.0]", "position = [0.0, 0.0, 0.0]\ntime = 0.0")
    ft = ft.replace("position = [2.0, 1.0, 0.5]", "position = [2.0, 1.0, 0.5]\ntime = 4.0")
    m2 = mission_from_toml_string(ft)
    assert m2.objective == Objective("fixed_time", 4.0, 3)
    assert mission_from_toml_string(mission_to_toml_string(m2)) == m2
    assert m2 != m


def test_diagonal_and_full_inertia_equal():
    a = mission_from_toml_string(VALID)
    b = mission_from_toml_string(edit("[0.0023, 0.0023, 0.004]",
                                      "[[0.0023, 0, 0], [0, 0.0023, 0], [0, 0, 0.004]]"))
    assert a == b


def test_dataclasses_validate_when_built_in_python():
    v = VehicleParams.reference()
    lim = Limits(0.0, 12.0)
    wps = [Waypoint([0, 0, 0]), Waypoint(np.array([1.0, 0, 0]))]
    m = Mission(v, lim, Objective(), wps)
    assert isinstance(m.waypoints, tuple)
    assert m.waypoints[0].position.dtype == float
    with pytest.raises(ValueError):
        m.waypoints[0].position[0] = 5.0  # read-only
    with pytest.raises(MissionError, match=r"limits\.thrust_max must be > thrust_min"):
        Limits(3.0, 2.0)
    with pytest.raises(MissionError, match=r"waypoint\.velocity must be 3 numbers"):
        Waypoint([0, 0, 0], velocity=[1, 2])
    with pytest.raises(MissionError, match=r"obstacle\.radius must be > 0"):
        Obstacle([0, 0, 0], -1.0)
    with pytest.raises(MissionError, match="at least 2"):
        Mission(v, lim, Objective(), wps[:1])
    with pytest.raises(MissionError, match="vehicle must be a VehicleParams"):
        Mission({"quad_mass": 1}, lim, Objective(), wps)
    with pytest.raises(MissionError, match="planner: keys must be strings"):
        Mission(v, lim, Objective(), wps, planner_options={1: 2})
    with pytest.raises(MissionError, match=r"objective\.mode must be one of"):
        Objective("fastest")


def test_mission_from_dict_errors_are_mission_errors():
    d = mission_to_dict(mission_from_toml_string(VALID))
    d["vehicle"]["quad_mass"] = np.float64(0.5)  # numpy numbers are numbers
    mission_from_dict(d)
    d["vehicle"]["quad_mass"] = np.bool_(True)
    with pytest.raises(MissionError, match="vehicle.quad_mass must be a number"):
        mission_from_dict(d)
    with pytest.raises(MissionError, match=r"\[mission\] must be a table"):
        mission_from_dict([1, 2])  # type: ignore[arg-type]


def test_hover_clearance_boundary():
    # Obstacle beside the vertical cable above the start: clear exactly when the
    # horizontal distance exceeds radius + HOVER_CLEARANCE.
    r = 0.2
    for offset, ok in ((r + HOVER_CLEARANCE + 1e-6, True), (r + HOVER_CLEARANCE - 1e-6, False)):
        text = edit(OBS, f"center = [{-offset!r}, 0.0, 0.5]\nradius = {r}")
        if ok:
            mission_from_toml_string(text)
        else:
            with pytest.raises(MissionError, match="start hover volume"):
                mission_from_toml_string(text)


def test_clearance_follows_planner_obstacle_margin():
    text = edit(OBS, "center = [1.0, 0.33, 0.5]\nradius = 0.3")
    with pytest.raises(MissionError, match="closer than the clearance 0.05 m"):
        mission_from_toml_string(text)
    m = mission_from_toml_string("[planner]\nobstacle_margin = 0.01\n" + text)
    assert m.clearance() == 0.01
    with pytest.raises(MissionError, match="closer than the clearance 0.2 m"):
        mission_from_toml_string("[planner]\nobstacle_margin = 0.2\n" + VALID.replace(
            OBS, "center = [1.0, 0.45, 0.5]\nradius = 0.3"))


def test_moving_start_skips_hover_volume_check():
    # a start with a velocity is not hovering: only the load point must be clear
    text = edit(OBS, "center = [0.0, 0.0, 0.6]\nradius = 0.2").replace(
        "position = [0.0, 0.0, 0.0]", "position = [0.0, 0.0, 0.0]\nvelocity = [0.5, 0.0, 0.0]")
    m = mission_from_toml_string(text)
    assert m.start.velocity is not None


def test_builtin_examples_parse():
    ex = importlib.import_module("slung.io.examples")
    if not hasattr(ex, "list_examples"):
        pytest.skip("planner/examples.py not written yet")
    names = ex.list_examples()
    names = list(names) if not isinstance(names, dict) else list(names)
    assert names
    for item in names:
        name = item[0] if isinstance(item, (tuple, list)) else item
        m = ex.load_example(name)
        assert isinstance(m, Mission)
        assert mission_from_toml_string(ex.example_text(name), name=m.name) == m
