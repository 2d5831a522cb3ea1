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


# --- issue 12 §1: one model with ranges; hostile files ------------------------------------

import dataclasses
import math
import tracemalloc

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apfd.core import apf
from apfd.core.apf import ApfParams
from apfd.core.presets import PRESETS, make_params
from apfd.core.state import NeighborState, OwnState


def test_every_controller_parameter_has_a_range_in_the_model():
    """A new ApfParams field without a range in config.APF_PARAMS fails here (and cannot be set)."""
    hints = {f.name: f.type for f in dataclasses.fields(ApfParams) if f.name != "preset"}
    assert set(config.APF_PARAMS) == set(hints), "give every ApfParams field a range in apfd.config.APF_PARAMS"
    for name, rng in config.APF_PARAMS.items():
        is_bool = isinstance(getattr(ApfParams(), name), bool)
        assert (rng is None) == is_bool, name
        if rng is not None:
            assert rng.lo is not None and rng.hi is not None and rng.unit, name  # bounded, with its unit


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_is_inside_the_model(preset):
    params = make_params(preset)
    for name, rng in config.APF_PARAMS.items():
        if rng is not None:
            assert rng(getattr(params, name)), (preset, name, getattr(params, name))
    assert config.check_params(params, "<preset>") == []


HOSTILE_VALUES = {
    # the issue's findings
    "stale_speed_negative": ("apf: {overrides: {stale_speed_m_s: -2}}", "apf.overrides.stale_speed_m_s = -2: expected a number > 0"),
    "altitude_gain_negative": ("apf: {overrides: {altitude_gain_1_s: -1}}", "apf.overrides.altitude_gain_1_s = -1: expected a number > 0"),
    "climb_limit_zero": ("apf: {overrides: {climb_max_m_s: 0}}", "apf.overrides.climb_max_m_s = 0: expected a number > 0"),
    "descent_limit_negative": ("apf: {overrides: {descent_max_m_s: -1}}", "apf.overrides.descent_max_m_s = -1"),
    "freshness_huge": ("beacon: {freshness_s: 1e305}", "beacon.freshness_s = 1e+305: expected a number 0..60"),
    "limited_broadcast": ("beacon: {address: 255.255.255.255}", "beacon.address = '255.255.255.255': expected an IPv4 loopback"),
    "public_address": ("beacon: {address: 8.8.8.8}", "beacon.address = '8.8.8.8'"),
    "not_an_ip": ("beacon: {address: not-an-ip}", "beacon.address = 'not-an-ip'"),
    "interface_garbage": ("beacon: {interface: garbage}", "beacon.interface = 'garbage': expected an IPv4 address"),
    "connection_port": ("vehicle: {connection: 'udpin://0.0.0.0:99999'}", "vehicle.connection = 'udpin://0.0.0.0:99999'"),
    "v_max_5000": ("apf: {v_max: 5000}", "apf.v_max = 5000: expected a number 0.1..30 (m/s)"),
    # hypothesis found it: squared norms of a subnormal v_max underflow, the command exceeded it
    "v_max_subnormal": ("apf: {overrides: {v_max: 5.0e-324}}", "apf.overrides.v_max = 5e-324: expected a number 0.1..30 (m/s)"),
    "altitude_1e6": ("mission: {altitude_m: 1e6}", "mission.altitude_m = 1000000.0: expected a number > 0 and <= 500"),
    "waypoint_1e308": ("mission: {waypoints: [{north: 1e308, east: 0}]}", "mission.waypoints[0].north = 1e+308"),
    # ranges for every controller parameter, and the rules between them
    "alpha_1e308": ("apf: {alpha: 1e308}", "apf.alpha = 1e+308: expected a number > 0 and <= 10 (1/m)"),
    "tie_break_angle": ("apf: {overrides: {tie_break_angle_deg: 90}}", "apf.overrides.tie_break_angle_deg = 90"),
    "accel_negative": ("apf: {overrides: {accel_limit_m_s2: -1}}", "apf.overrides.accel_limit_m_s2 = -1"),
    "bool_param": ("apf: {overrides: {predict: 1}}", "apf.overrides.predict = 1: expected true or false"),
    "alpha_above_1_over_ds": ("apf: {alpha: 0.1}", "apf.alpha = 0.1: expected at most 1/ds = 0.06667"),
    "fade_reaches_ds": ("apf: {overrides: {min_radius_m: 30}}", "apf.overrides.min_radius_m = 30.0: expected at least ds + gate_fade_m = 35"),
    "vertical_margin_below_ds": ("apf: {overrides: {vertical_margin_m: 5}}", "apf.overrides.vertical_margin_m = 5.0: expected 0 (off)"),
    "nul_in_path": ("log: {dir: \"a\\0b\"}", "log.dir = 'a\\x00b': expected a string"),
    # the file itself
    "duplicate_section": ("vehicle: {id: 1}\nvehicle: {id: 2}", "not valid YAML at line 2, column 1: duplicate key 'vehicle' (first at line 1)"),
    "duplicate_key": ("apf: {v_max: 5, v_max: 6}", "duplicate key 'v_max'"),
    "alias": ("a: &x {id: 1}\nvehicle: *x", "aliases (*name) are not accepted"),
    "deep_nesting": ("apf: " + "[" * 100_000, "nested deeper than 32 levels"),
}


@pytest.mark.parametrize("text,expected", list(HOSTILE_VALUES.values()), ids=list(HOSTILE_VALUES))
def test_hostile_values_are_refused_naming_key_value_and_range(tmp_path, text, expected):
    found = problems(tmp_path, text + "\n")
    assert any(expected in m for m in found), found
    assert all("apfd.yaml" in m for m in found)


def test_the_same_ranges_hold_in_scenario_files(tmp_path):
    from apfd.sim import scenario

    base = "vehicles:\n  - {id: 0, start: {north: 0, east: 0}, waypoints: [{north: 50, east: 0}]}\n"
    for extra, expected in [("apf: {stale_speed_m_s: -2}\n", "apf.stale_speed_m_s = -2: expected a number > 0"),
                            ("apf: {alpha: 1e308}\n", "apf.alpha = 1e+308"),
                            ("apf: {preset: safe, min_radius_m: 10}\n", "expected at least ds + gate_fade_m"),
                            ("altitude_m: 1e6\n", "altitude_m = 1000000.0")]:
        p = tmp_path / "s.yaml"
        p.write_text(base + extra)
        with pytest.raises(ConfigError) as exc:
            scenario.load(p)
        assert any(expected in m for m in exc.value.problems), exc.value.problems
    p.write_text(base + "vehicles: []\n")
    with pytest.raises(ConfigError, match="duplicate key 'vehicles'"):
        scenario.load(p)


def test_not_utf8_is_a_clear_error(tmp_path):
    p = tmp_path / "apfd.yaml"
    p.write_bytes(b"vehicle: {id: 1}\n# caf\xe9\n")
    with pytest.raises(ConfigError) as exc:
        config.load(p)
    (msg,) = exc.value.problems
    assert "apfd.yaml: not UTF-8 text (byte 0xe9 at line 2" in msg


def test_alias_bomb_is_refused_at_once_in_bounded_memory(tmp_path):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    p = tmp_path / "apfd.yaml"
    p.write_text("\n".join(lines) + "\n")
    assert p.stat().st_size < 1100  # 9**9 = 387 million strings once expanded
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError, match=r"line 2, column \d+: aliases \(\*name\) are not accepted"):
            config.load(p)
        assert tracemalloc.get_traced_memory()[1] < 5_000_000
    finally:
        tracemalloc.stop()


def test_error_messages_quote_only_a_short_prefix_of_a_value(tmp_path):
    found = problems(tmp_path, "apf: {v_max: '" + "x" * 100_000 + "'}\nvehicle: {id: [" + "1, " * 10_000 + "1]}\n")
    assert len(found) == 2 and all(len(m) < 300 for m in found), [len(m) for m in found]
    assert any("apf.v_max = 'xxxx" in m and "expected a finite number" in m for m in found)


def test_too_large_a_file_is_refused(tmp_path):
    p = tmp_path / "apfd.yaml"
    p.write_text("# " + "x" * config.MAX_FILE_BYTES + "\n")
    with pytest.raises(ConfigError, match="larger than"):
        config.load(p)


def test_set_values_are_read_by_the_same_strict_reader(tmp_path):
    p = write(tmp_path, "apf: {preset: paper}\n")
    with pytest.raises(ConfigError, match="aliases"):
        config.load(p, ("apf.v_max=*a",))
    with pytest.raises(ConfigError, match="apf.overrides.stale_speed_m_s = -2"):
        config.load(p, ("apf.overrides.stale_speed_m_s=-2",))


def _check(tmp_path, text):
    cfg = write(tmp_path, text)
    return subprocess.run([sys.executable, "-m", "apfd", "--config", str(cfg), "--check"],
                          capture_output=True, text=True, timeout=60)


def test_check_refuses_an_unwritable_epoch_file(tmp_path):
    base = f"beacon: {{require_key: false, epoch_file: EPOCH}}\nlog: {{dir: {tmp_path / 'logs'}}}\n"
    for epoch, expected in [("/proc/apfd-epoch", "beacon.epoch_file '/proc/apfd-epoch' is not writable"),
                            (str(tmp_path / "no" / "such" / "epoch"), "does not exist"),
                            (str(tmp_path), "is a directory")]:
        res = _check(tmp_path, base.replace("EPOCH", epoch))
        assert res.returncode == 2 and expected in res.stderr, res.stderr
        assert "Traceback" not in res.stderr
    ok = _check(tmp_path, base.replace("EPOCH", str(tmp_path / "epoch")))
    assert ok.returncode == 0, ok.stderr
    assert not (tmp_path / "epoch").exists()  # a check changes nothing


def test_check_refuses_an_interface_address_this_machine_does_not_have(tmp_path):
    res = _check(tmp_path, f"beacon: {{require_key: false, interface: 10.255.255.254}}\nlog: {{dir: {tmp_path}}}\n")
    assert res.returncode == 2 and "beacon.interface '10.255.255.254' is not an address of this machine" in res.stderr
    ok = _check(tmp_path, f"beacon: {{require_key: false, interface: 127.0.0.1}}\nlog: {{dir: {tmp_path}}}\n")
    assert ok.returncode == 0, ok.stderr


# --- property: whatever the model accepts gives a finite, bounded command that never
# --- closes on a neighbour inside ds that it reacts to (beyond the tie-break's slide)

def _in(rng: config.Range) -> st.SearchStrategy[float]:
    """A value in the range: hypothesis' floats (edges, tiny values) or spread evenly over it."""
    spread = st.integers(1, 1000).map(lambda i: rng.lo + (rng.hi - rng.lo) * i / 1000)
    return st.one_of(st.floats(rng.lo, rng.hi, exclude_min=rng.lo_open, allow_nan=False), spread)


@st.composite
def accepted_params(draw) -> dict:
    """Every controller parameter drawn from its range in the model; the dependent ones
    (ds < d0, alpha <= 1/ds, min_radius >= ds + fade, vertical margin) drawn where the
    model's rules allow them."""
    values = {name: draw(st.booleans() if rng is None else _in(rng)) for name, rng in config.APF_PARAMS.items()}
    d0 = values["d0"] = max(values["d0"], 1e-3)
    values["ds"] = ds = draw(st.floats(1e-4, d0, exclude_max=True))
    values["alpha"] = draw(st.floats(1e-6, min(10.0, 1.0 / ds)))
    fade = values["gate_fade_m"] = draw(st.floats(0.0, min(200.0, 1000.0 - ds)))
    if fade > 0:
        values["min_radius_m"] = draw(st.floats(ds + fade, 1000.0))
    values["vertical_margin_m"] = draw(st.one_of(st.just(0.0), st.floats(ds, 1000.0)))
    return values


FINITE_M = st.floats(-1e5, 1e5)
FINITE_M_S = st.floats(-100.0, 100.0)


@st.composite
def situation(draw, params: ApfParams):
    """Own state, one neighbour (half the time believed inside ds, often beside the route)
    and a target (none, anywhere, or beyond the neighbour so the attraction pulls at it)."""
    own = OwnState(draw(FINITE_M), draw(FINITE_M), draw(st.floats(-500.0, 0.0)), draw(FINITE_M_S), draw(FINITE_M_S))
    vel = (draw(FINITE_M_S), draw(FINITE_M_S))
    age = draw(st.floats(0.0, 10.0))
    if draw(st.booleans()):  # believed (after prediction) inside ds
        ds = params.ds
        r, bearing = ds * draw(st.floats(0.0, 1.0, exclude_max=True)), draw(st.floats(0.0, 2 * math.pi))
        dz = draw(st.floats(0.0, 1.0)) * math.sqrt(max(0.0, ds * ds - r * r))
        lead = min(age, params.max_predict_s) if params.predict else 0.0
        pos = (own.north_m + r * math.cos(bearing) - vel[0] * lead, own.east_m + r * math.sin(bearing) - vel[1] * lead,
               own.down_m + dz * draw(st.sampled_from([-0.999, 0.999])))
    else:
        pos = (draw(FINITE_M), draw(FINITE_M), draw(st.floats(-500.0, 0.0)))
    nb = NeighborState(7, *pos, *vel, 0.0, age, draw(st.sampled_from(["beacon", "noncoop", "adsb"])))
    aim = draw(st.sampled_from(["none", "anywhere", "beyond_the_neighbour"]))
    if aim == "none":
        target = None
    elif aim == "anywhere":
        target = apf.Target(draw(FINITE_M), draw(FINITE_M), draw(st.floats(-500.0, 0.0)))
    else:
        lead = min(age, params.max_predict_s) if params.predict else 0.0
        believed = (nb.north_m + vel[0] * lead, nb.east_m + vel[1] * lead)
        k = draw(st.floats(1.0, 1000.0))
        target = apf.Target(own.north_m + k * (believed[0] - own.north_m), own.east_m + k * (believed[1] - own.east_m),
                            draw(st.floats(-500.0, 0.0)))
    return own, nb, target


def assert_safe_command(params: ApfParams, own: OwnState, nb: NeighborState, target) -> None:
    out = apf.compute(own, [nb], target, params, now_s=0.0)
    c = out.command
    assert all(math.isfinite(x) for x in (c.vn_m_s, c.ve_m_s, c.vd_m_s)), c
    assert math.hypot(c.vn_m_s, c.ve_m_s) <= params.v_max * (1 + 1e-9)
    assert -params.climb_max_m_s - 1e-9 <= c.vd_m_s <= params.descent_max_m_s + 1e-9
    if target is not None:  # towards the target altitude, never away from it
        assert c.vd_m_s * (target.down_m - own.down_m) >= 0, (c, target, own)
    lead = min(nb.age_s, params.max_predict_s) if params.predict else 0.0  # where the controller believes it is
    rel = (nb.north_m + nb.vn_m_s * lead - own.north_m, nb.east_m + nb.ve_m_s * lead - own.east_m)
    horizontal = math.hypot(*rel)
    if math.hypot(horizontal, nb.down_m - own.down_m) >= params.ds or horizontal < 1e-3:
        return
    (term,) = out.diagnostics.neighbors
    if params.min_radius_m >= params.ds:
        assert term.gated_in, term  # inside ds and inside the always-react radius
    if term.gated_in:
        towards = (c.vn_m_s * rel[0] + c.ve_m_s * rel[1]) / horizontal
        # A tie-break turns the repulsion sideways by its angle: the command may then close
        # on the neighbour by v_max (1 - cos angle) while it passes, never faster than at 45 deg.
        angle = min(params.tie_break_angle_deg, 45.0)
        slide = 1 - math.cos(math.radians(angle)) if params.tie_break else 0.0
        if params.evade_noncoop and nb.kind != "beacon":
            slide = 0.0  # feature 7's guard: no closing at all on a vehicle that does not avoid
        gap = max(horizontal - params.gps_margin_m, apf.COINCIDENT_M)
        room = apf.coop_closing_max_m_s(gap, params.coop_guard_m, params.coop_brake_m_s2, params.v_max)
        if nb.kind == "beacon" and room is not None:  # feature 1's guard: no closing close in, braking room beyond
            slide = min(slide, room / params.v_max)
        assert towards <= params.v_max * slide + 1e-6 * params.v_max, (towards, term)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(values=accepted_params(), preset=st.sampled_from(sorted(PRESETS)), data=st.data())
def test_property_every_accepted_config_commands_safely(values, preset, data):
    cfg = config.from_dict({"apf": {"preset": preset, "overrides": values}})  # the model accepts it
    params = cfg.apf.params()
    own, nb, target = data.draw(situation(params))
    assert_safe_command(params, own, nb, target)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(keys=st.lists(st.sampled_from(sorted(config.APF_PARAMS)), unique=True, max_size=6),
       preset=st.sampled_from(sorted(PRESETS)), data=st.data())
def test_property_arbitrary_overrides_are_refused_or_command_safely(keys, preset, data):
    any_number = st.one_of(st.floats(-1e3, 1e3), st.floats(-2.0, 2.0), st.floats(1e300, 1e308))
    over = {k: data.draw(st.booleans() if config.APF_PARAMS[k] is None else
                         st.one_of(_in(config.APF_PARAMS[k]), any_number), label=k) for k in keys}
    try:
        cfg = config.from_dict({"apf": {"preset": preset, "overrides": over}})
    except ConfigError:
        return  # refused: never flown
    params = cfg.apf.params()
    own, nb, target = data.draw(situation(params))
    assert_safe_command(params, own, nb, target)


# Each range or rule above exists because the controller misbehaves without it: the
# parameters flown unchecked give an unsafe command, and the model refuses them.
# Feature 1's close-in guard (coop_guard_m) would rescue three of them: shown with it off.
UNSAFE_CORNERS = {  # overrides of safe; the neighbour (north, down), its age; the target; the key refused
    "stale_speed_negative": ({"stale_speed_m_s": -5.0}, (14.0, 0.0), 1.5, None, "stale_speed_m_s"),  # reversed
    "alpha_above_1_over_ds": ({"alpha": 1.0, "coop_guard_m": 0.0}, (14.0, 0.0), 0.0, 1000.0,
                              "apf.overrides.alpha"),  # eq. 3 too weak
    "fade_inside_ds": ({"gps_margin_m": 0.0, "min_radius_m": 16.0, "coop_guard_m": 0.0}, (14.0, 0.0), 0.0, 1000.0,
                       "min_radius_m"),
    "vertical_margin_below_ds": ({"vertical_margin_m": 5.0}, (10.0, -6.0), 0.0, 1000.0, "vertical_margin_m"),
    "tie_break_90_deg": ({"tie_break_angle_deg": 90.0, "coop_guard_m": 0.0}, (14.0, 0.0), 0.0, 1000.0,
                         "tie_break_angle_deg"),
}


@pytest.mark.parametrize("over,where,age_s,target_north,key", list(UNSAFE_CORNERS.values()), ids=list(UNSAFE_CORNERS))
def test_unsafe_corners_really_are_unsafe_and_are_refused(over, where, age_s, target_north, key):
    params = dataclasses.replace(make_params("safe"), **over)
    own, nb = OwnState(0.0, 0.0, 0.0), NeighborState(7, where[0], 0.0, where[1], 0.0, 0.0, 0.0, age_s)
    target = None if target_north is None else apf.Target(target_north, 0.0, 0.0)  # beyond the neighbour
    with pytest.raises(AssertionError):
        assert_safe_command(params, own, nb, target)
    with pytest.raises(ConfigError, match=key):
        config.from_dict({"apf": {"preset": "safe", "overrides": over}})
