"""Config: every kind of bad input is a clear error naming the file, the key and the expectation."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from apfd import config
from apfd.config import ConfigError

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path, text):
    p = tmp_path / "apfd.yaml"
    p.write_text(text)
    return p


def problems(tmp_path, text, overrides=()):
    with pytest.raises(ConfigError) as exc:
        config.load(write(tmp_path, text), overrides)
    return exc.value.problems


def test_issue_example_shape_loads(tmp_path):
    cfg = config.load(write(tmp_path, """
vehicle: {id: 1, connection: "udpin://0.0.0.0:14550"}
mission:
  altitude_m: 10
  takeoff: true
  land_at_end: true
  waypoints: [{lat: 39.4816, lon: -0.3462}]
apf: {preset: paper, v_max: 10.0, d0: 58.0, ds: 15.0, alpha: 0.04, time_to_react: 15.0, rate_hz: 10}
beacon: {rate_hz: 5, port: 47800, key_file: null, neighbor_timeout_s: 3.0}
log: {dir: "./flightlogs", format: auto}
"""))
    assert cfg.vehicle.id == 1
    assert cfg.mission.waypoints[0].lat == pytest.approx(39.4816)
    assert cfg.apf.params().time_to_react == 15.0
    assert cfg.apf.params().preset == "paper"


def test_unknown_key_is_an_error_naming_its_path(tmp_path):
    (msg,) = problems(tmp_path, "apf: {v_maxx: 3}\n")
    assert "apfd.yaml" in msg and "apf.v_maxx" in msg and "unknown key" in msg


def test_unknown_section(tmp_path):
    (msg,) = problems(tmp_path, "beacons: {}\n")
    assert "beacons" in msg and "unknown key" in msg


def test_wrong_type_names_key_value_and_expectation(tmp_path):
    (msg,) = problems(tmp_path, "beacon: {port: fast}\n")
    assert "beacon.port" in msg and "'fast'" in msg and "integer" in msg


def test_out_of_range_names_the_range(tmp_path):
    (msg,) = problems(tmp_path, "beacon: {port: 70000}\n")
    assert "beacon.port = 70000" in msg and "1..65535" in msg


def test_bool_must_be_bool(tmp_path):
    (msg,) = problems(tmp_path, "mission: {takeoff: 1}\n")
    assert "mission.takeoff" in msg and "true or false" in msg


def test_bad_waypoint(tmp_path):
    (msg,) = problems(tmp_path, "mission: {waypoints: [{lat: 39.0}]}\n")
    assert "mission.waypoints[0]" in msg


def test_bad_preset_lists_choices(tmp_path):
    (msg,) = problems(tmp_path, "apf: {preset: fastest}\n")
    assert "apf.preset" in msg and "paper" in msg and "safe" in msg


def test_unknown_controller_override(tmp_path):
    (msg,) = problems(tmp_path, "apf: {overrides: {tie_brake: true}}\n")
    assert "tie_brake" in msg


def test_ds_must_be_below_d0(tmp_path):
    (msg,) = problems(tmp_path, "apf: {ds: 60, d0: 58}\n")
    assert "apf.ds" in msg and "d0" in msg


def test_all_problems_reported_at_once(tmp_path):
    assert len(problems(tmp_path, "apf: {v_max: -1}\nbeacon: {port: 0}\nlog: {format: xml}\n")) == 3


def test_not_yaml(tmp_path):
    (msg,) = problems(tmp_path, "apf: {v_max: [\n")
    assert "not valid YAML" in msg and "line" in msg


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        config.load(tmp_path / "nope.yaml")


def test_set_override_is_validated_the_same_way(tmp_path):
    p = write(tmp_path, "apf: {preset: paper}\n")
    assert config.load(p, ("apf.time_to_react=5",)).apf.params().time_to_react == 5.0
    with pytest.raises(ConfigError, match="apf.time_to_react"):
        config.load(p, ("apf.time_to_react=soon",))
    with pytest.raises(ConfigError, match="expected key.path=value"):
        config.load(p, ("apf.time_to_react",))


def test_shipped_configs_are_valid():
    daemon_configs = [*sorted((REPO / "configs").glob("*.yaml")), *sorted((REPO / "configs" / "sitl").glob("*.yaml"))]
    for path in daemon_configs:
        config.load(path)
    # The demo's shared daemon settings are a partial config: valid once the run adds its parts.
    config.from_dict(yaml.safe_load((REPO / "configs" / "demo" / "apfd.yaml").read_text()))
    from apfd.sim import scenario

    for path in [REPO / "configs" / "demo" / "head_on.yaml", *sorted((REPO / "configs" / "scenarios").rglob("*.yaml"))]:
        scenario.load(path)
    assert len(daemon_configs) >= 3


def test_cli_check_exit_codes(tmp_path):
    good = write(tmp_path, f"apf: {{preset: paper}}\nbeacon: {{require_key: false}}\nlog: {{dir: {tmp_path}}}\n")
    ok = subprocess.run([sys.executable, "-m", "apfd", "--config", str(good), "--check"],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("apf: {v_max: fast}\n")
    res = subprocess.run([sys.executable, "-m", "apfd", "--config", str(bad), "--check"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "apf.v_max" in res.stderr and "bad.yaml" in res.stderr


def test_cli_check_also_refuses_what_the_daemon_would_refuse(tmp_path):
    key = tmp_path / "swarm.key"
    key.write_text("ab" * 32)
    key.chmod(0o644)  # readable by others
    cfg = write(tmp_path, f"beacon: {{key_file: {key}}}\nlog: {{dir: {tmp_path / 'logs'}}}\n")
    res = subprocess.run([sys.executable, "-m", "apfd", "--config", str(cfg), "--check"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "readable by others" in res.stderr
    key.chmod(0o600)
    ok = subprocess.run([sys.executable, "-m", "apfd", "--config", str(cfg), "--check"],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert not (tmp_path / "logs").exists()  # a check changes nothing
    bad_dir = write(tmp_path, f"beacon: {{key_file: {key}}}\nlog: {{dir: /proc/apfd-logs}}\n")
    res = subprocess.run([sys.executable, "-m", "apfd", "--config", str(bad_dir), "--check"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "log.dir" in res.stderr
