"""Scenario files: the issue's shape loads; every kind of bad input is a clear error naming
the file, the key path, the value and what was expected; --set overrides are validated."""

import math
from pathlib import Path

import pytest

from apfd.config import ConfigError
from apfd.sim import scenario

REPO = Path(__file__).resolve().parents[1]

ISSUE_EXAMPLE = """
name: head_on
origin: {lat: 39.4816, lon: -0.3462}
altitude_m: 10
apf: {time_to_react: 15}
faults: {gps_error_m: 0, beacon_loss: 0.0, beacon_delay_s: 0.0}
vehicles:
  - {id: 0, start: {north: 0, east: 0},   waypoints: [{north: 500, east: 0}]}
  - {id: 1, start: {north: 500, east: 0}, waypoints: [{north: 0, east: 0}], v_max: 10, avoid: true}
"""


def write(tmp_path, text, name="scen.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def problems(tmp_path, text, overrides=()):
    with pytest.raises(ConfigError) as exc:
        scenario.load(write(tmp_path, text), overrides)
    return exc.value.problems


def test_issue_example_loads(tmp_path):
    s = scenario.load(write(tmp_path, ISSUE_EXAMPLE))
    assert s.name == "head_on"
    assert s.origin[:2] == (39.4816, -0.3462)
    assert [v.id for v in s.vehicles] == [0, 1]
    assert s.vehicles[1].start == scenario.Point(500.0, 0.0)
    assert s.vehicles[0].waypoints == (scenario.Point(500.0, 0.0),)
    assert s.separation_m == 15.0
    p = s.params_for(s.vehicles[1])
    assert p.time_to_react == 15.0 and p.v_max == 10.0 and p.preset == "paper"


@pytest.mark.parametrize("path", sorted((REPO / "configs" / "scenarios").rglob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path):
    s = scenario.load(path)
    assert s.vehicles
    for v in s.vehicles:
        s.params_for(v)  # every vehicle's controller parameters are valid


def test_unknown_key_names_path_and_file(tmp_path):
    msgs = problems(tmp_path, ISSUE_EXAMPLE + "speed: 3\n")
    assert len(msgs) == 1
    assert "scen.yaml" in msgs[0] and "speed" in msgs[0] and "unknown key" in msgs[0]


def test_unknown_vehicle_key(tmp_path):
    text = ISSUE_EXAMPLE.replace("avoid: true}", "avoid: true, speeed: 3}")
    (msg,) = problems(tmp_path, text)
    assert "vehicles[1].speeed" in msg and "unknown key" in msg


def test_bad_values_are_all_reported_at_once(tmp_path):
    text = ISSUE_EXAMPLE.replace("beacon_loss: 0.0", "beacon_loss: 1.5").replace("altitude_m: 10", "altitude_m: -3")
    msgs = problems(tmp_path, text)
    assert any("faults.beacon_loss = 1.5" in m and "probability" in m for m in msgs)
    assert any("altitude_m = -3" in m for m in msgs)


def test_vehicle_errors(tmp_path):
    text = """
vehicles:
  - {id: x, start: {north: 0, east: 0}, waypoints: [{north: 5, east: 0}]}
  - {id: 1, start: {north: 0}, waypoints: [{north: 5, east: 0}]}
  - {id: 2, start: {north: 0, east: 0}, waypoints: []}
  - {id: 3, start: {north: 0, east: 0}, waypoints: [{north: 5, east: 0}], v_max: -1, avoid: maybe}
"""
    msgs = problems(tmp_path, text)
    joined = "\n".join(msgs)
    assert "vehicles[0].id = 'x'" in joined and "0..65535" in joined
    assert "vehicles[1].start.east: missing: expected a number" in joined  # names the missing key
    assert "vehicles[2].waypoints" in joined and "non-empty" in joined
    assert "vehicles[3].v_max = -1" in joined
    assert "vehicles[3].avoid = 'maybe'" in joined and "true or false" in joined


def test_duplicate_ids(tmp_path):
    text = """
vehicles:
  - {id: 4, start: {north: 0, east: 0}, waypoints: [{north: 5, east: 0}]}
  - {id: 4, start: {north: 9, east: 0}, waypoints: [{north: 5, east: 0}]}
"""
    (msg,) = problems(tmp_path, text)
    assert "unique vehicle ids" in msg and "4" in msg


def test_apf_errors(tmp_path):
    msgs = problems(tmp_path, ISSUE_EXAMPLE.replace("{time_to_react: 15}", "{time_to_reakt: 15, alpha: fast}"))
    joined = "\n".join(msgs)
    assert "apf.time_to_reakt" in joined and "unknown controller parameter" in joined
    assert "apf.alpha = 'fast'" in joined and "finite number" in joined
    (msg,) = problems(tmp_path, ISSUE_EXAMPLE.replace("{time_to_react: 15}", "{preset: reckless}"))
    assert "apf.preset = 'reckless'" in msg and "paper" in msg and "safe" in msg
    (msg,) = problems(tmp_path, ISSUE_EXAMPLE.replace("{time_to_react: 15}", "{ds: 80}"))
    assert "apf.ds = 80" in msg and "less than apf.d0" in msg


def test_not_yaml_and_missing_file(tmp_path):
    (msg,) = problems(tmp_path, "vehicles: [\n")
    assert "not valid YAML" in msg and "line" in msg
    with pytest.raises(ConfigError) as exc:
        scenario.load(tmp_path / "nope.yaml")
    assert "nope.yaml" in exc.value.problems[0] and "cannot read" in exc.value.problems[0]


def test_set_overrides_apply_and_validate(tmp_path):
    path = write(tmp_path, ISSUE_EXAMPLE)
    s = scenario.load(path, ("apf.time_to_react=5", "faults.beacon_loss=0.3", "vehicles.1.v_max=5"))
    assert s.params_for(s.vehicle(0)).time_to_react == 5.0
    assert s.faults.beacon_loss == 0.3
    assert s.vehicle(1).v_max == 5.0 and s.params_for(s.vehicle(1)).v_max == 5.0
    assert s.vehicle(0).v_max is None
    s2 = scenario.load(path, ("vehicles.0.waypoints.0.north=300",))
    assert s2.vehicle(0).waypoints[0].north == 300.0
    with pytest.raises(ConfigError) as exc:
        scenario.load(path, ("apf.time_to_react=soon",))
    assert "apf.time_to_react = 'soon'" in exc.value.problems[0]
    with pytest.raises(ConfigError) as exc:
        scenario.load(path, ("vehicles.7.v_max=5",))
    assert "vehicles.7" in exc.value.problems[0] and "no such item" in exc.value.problems[0]
    with pytest.raises(ConfigError) as exc:
        scenario.load(path, ("no_equals_sign",))
    assert "expected key.path=value" in exc.value.problems[0]


def test_vehicles_are_addressed_by_id_not_position(tmp_path):
    text = ISSUE_EXAMPLE.replace("{id: 0,", "{id: 7,")
    s = scenario.load(write(tmp_path, text), ("vehicles.7.v_max=3",))
    assert s.vehicle(7).v_max == 3.0


def test_circle_generates_opposite_points_with_spacing(tmp_path):
    s = scenario.load(write(tmp_path, "circle: {n: 8, radius_m: 100, min_spacing_m: 40}\n"))
    assert len(s.vehicles) == 8
    for v in s.vehicles:
        (wp,) = v.waypoints
        assert math.hypot(v.start.north, v.start.east) == pytest.approx(100.0)
        assert (wp.north, wp.east) == pytest.approx((-v.start.north, -v.start.east))
    big = scenario.load(write(tmp_path, "circle: {n: 256, radius_m: 100, min_spacing_m: 40}\n"))
    a, b = big.vehicles[0].start, big.vehicles[1].start
    assert math.hypot(a.north - b.north, a.east - b.east) == pytest.approx(40.0)
    (msg,) = problems(tmp_path, "circle: {n: 8}\n" + ISSUE_EXAMPLE.split("vehicles:")[0] + "vehicles: []\n")
    assert "either vehicles or circle" in msg


def test_hover_vehicle_rules(tmp_path):
    text = """
vehicles:
  - {id: 0, start: {north: 0, east: 0}, waypoints: [{north: 50, east: 0}]}
  - {id: 1, start: {north: 25, east: 0}, hover: true}
"""
    s = scenario.load(write(tmp_path, text))
    assert s.vehicle(1).hover and s.vehicle(1).waypoints == ()
    (msg,) = problems(tmp_path, text.replace("hover: true", "hover: true, waypoints: [{north: 1, east: 1}]"))
    assert "no waypoints for a hovering vehicle" in msg
    (msg,) = problems(tmp_path, "vehicles:\n  - {id: 1, start: {north: 25, east: 0}, hover: true}\n")
    assert "at least one vehicle must fly" in msg


def test_reference_turns_avoidance_off_and_keeps_the_rest(tmp_path):
    s = scenario.load(write(tmp_path, ISSUE_EXAMPLE), ("faults.gps_error_m=3",))
    ref = s.reference()
    assert all(not v.avoid for v in ref.vehicles)
    assert [v.start for v in ref.vehicles] == [v.start for v in s.vehicles]
    assert ref.faults == s.faults and ref.apf == s.apf
    assert all(v.avoid for v in s.vehicles)  # the original is untouched
