"""tools/sitl_fidelity without SITL: its arguments, the configs it writes, the comparison
arithmetic and the table. (The flights themselves need a real ArduCopter build: not in CI.)"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from apfd import config as config_mod
from apfd.shell import cli
from apfd.sim import scenario as scenario_mod
from apfd.sim.metrics import Report, VehicleMetrics

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "sitl_fidelity"


def _load_tool():
    loader = importlib.machinery.SourceFileLoader("sitl_fidelity", str(TOOL))
    spec = importlib.util.spec_from_loader("sitl_fidelity", loader)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["sitl_fidelity"] = mod  # dataclasses look their module up there
    loader.exec_module(mod)
    return mod


sf = _load_tool()


def side(min_sep, excess, ok=True):
    return {"min_separation_m": min_sep, "loss_of_separation": min_sep is not None and min_sep < 15.0,
            "excess_time_s": excess, "vehicles": [], "ok": ok}


# --- comparison arithmetic ---------------------------------------------------------------

def test_delta_is_sitl_minus_fast_and_close_numbers_agree() -> None:
    delta, agree = sf.compare(side(45.5, 3.4), side(46.24, 2.9), 15.0)
    assert delta == {"min_separation_m": -0.74, "excess_time_s": 0.5}
    assert agree == {"verdict": True, "distance": True, "excess": True, "all": True}


def test_both_losing_separation_is_a_matching_verdict() -> None:
    # The overtake before the fix: 0.27 m on SITL, 0.00 m on the fast engine.
    delta, agree = sf.compare(side(0.27, 8.0), side(0.0, 8.7), 15.0)
    assert delta["min_separation_m"] == 0.27 and agree["verdict"] and agree["all"]


def test_different_verdicts_disagree_even_when_close() -> None:
    _, agree = sf.compare(side(14.0, 1.0), side(16.0, 1.0), 15.0)
    assert agree["distance"] and not agree["verdict"] and not agree["all"]


def test_distance_tolerance_is_absolute_or_relative_whichever_is_larger() -> None:
    # 3 m absolute below 30 m, 10 % above it.
    assert sf.compare(side(20.0, 0.0), side(23.0, 0.0), 15.0)[1]["distance"]
    assert not sf.compare(side(20.0, 0.0), side(23.5, 0.0), 15.0)[1]["distance"]
    assert sf.compare(side(90.0, 0.0), side(99.0, 0.0), 15.0)[1]["distance"]
    assert not sf.compare(side(88.0, 0.0), side(99.0, 0.0), 15.0)[1]["distance"]


def test_excess_tolerance_and_missing_excess() -> None:
    assert not sf.compare(side(50.0, 10.0), side(50.0, 5.0), 15.0)[1]["excess"]  # 5 s > max(3, 1.25)
    assert sf.compare(side(50.0, 22.0), side(50.0, 20.0), 15.0)[1]["excess"]
    delta, agree = sf.compare(side(50.0, None), side(50.0, 5.0), 15.0)
    assert delta["excess_time_s"] is None and agree["excess"] is None and agree["all"]


def test_an_incomplete_sitl_flight_never_agrees() -> None:
    assert not sf.compare(side(50.0, 1.0, ok=False), side(50.0, 1.0), 15.0)[1]["all"]


def test_side_summary_takes_the_worst_excess_of_avoiding_vehicles() -> None:
    vs = [VehicleMetrics(0, 90.0, 80.0, 10.0, 0.3, True, 1, 30.0, False, avoid=True),
          VehicleMetrics(1, 70.0, 50.0, 20.0, 0.3, True, 0, 30.0, False, avoid=False)]
    rep = Report("s", "sitl", 0, {}, vs, 0.3, True)
    s = sf.side_summary(rep)
    assert s["excess_time_s"] == 10.0 and s["min_separation_m"] == 0.3 and s["loss_of_separation"]
    assert s["ok"] and [v["id"] for v in s["vehicles"]] == [0, 1]
    vs[1].completed = False
    assert not sf.side_summary(rep)["ok"]


# --- the table ---------------------------------------------------------------------------

def _rows():
    fast = {**side(46.2, 2.9), "min_separation_spread_m": [45.9, 46.5], "spread_seeds": 10}
    return [sf.encounter_row("head_on", "configs/scenarios/sitl/head_on.yaml", 2, "safe", 0, 15.0, side(45.5, 3.4),
                             fast, [], "2026-12-15T14:00:00Z", "abc"),
            sf.encounter_row("overtake", "x.yaml", 2, "safe", 0, 15.0, side(30.0, 3.0),
                             side(0.0, 8.0), ["gps_error_m 5 not flown"], "2026-12-15T14:05:00Z", "abc")]


def test_document_and_markdown_carry_version_date_and_every_row() -> None:
    import datetime as dt
    now = dt.datetime(2026, 12, 15, 14, 10, tzinfo=dt.timezone.utc)
    doc = sf.document(_rows(), {"version": "ArduCopter V4.6.0-dev (fbb78585)", "git_describe": "fbb7858"}, "abc", now)
    assert doc["schema"] == "apfd.sitl-fidelity/1" and doc["date"] == "2026-12-15"
    assert doc["summary"] == {"encounters": 2, "agree": 1, "disagree": ["overtake/safe"]}
    json.dumps(doc)  # plain JSON
    md = sf.render_markdown(doc)
    assert "ArduCopter V4.6.0-dev (fbb78585)" in md and "2026-12-15" in md and "GENERATED" in md
    head_on = next(line for line in md.splitlines() if line.startswith("| head_on | 2 | safe"))
    assert "45.50" in head_on and "46.20" in head_on and "-0.70" in head_on and "| yes |" in head_on
    assert "| 45.90–46.50 (10) |" in head_on
    overtake = next(line for line in md.splitlines() if line.startswith("| overtake | 2 | safe"))
    assert "0.00 LoS" in overtake and "**no** (verdict, distance, excess)" in overtake
    assert "gps_error_m 5 not flown" in md


def test_merge_replaces_only_the_rows_flown_again() -> None:
    old = _rows()
    new = [sf.encounter_row("overtake", "x.yaml", 2, "safe", 0, 15.0, side(25.0, 4.0), side(24.0, 4.5), [],
                            "2026-12-15T15:30:00Z", "def")]
    merged = sf.merge_rows(old, new)
    assert [(r["name"], r["apfd_commit"]) for r in merged] == [("head_on", "abc"), ("overtake", "def")]


def test_version_from_the_boot_statustext() -> None:
    assert sf.version_from_statustext(["Frame: QUAD/PLUS", "ArduCopter V4.6.0-dev (fbb78585)"]) == \
        "ArduCopter V4.6.0-dev (fbb78585)"
    assert sf.version_from_statustext(["PreArm: Need Position Estimate"]) is None


# --- scenario -> SITL and daemon configs -------------------------------------------------

HEAD_ON = REPO / "configs" / "scenarios" / "sitl" / "head_on.yaml"


def test_sitl_homes_are_the_configs_sitl_homes_facing_the_route() -> None:
    scen = scenario_mod.load(HEAD_ON)
    lat0, lon0, alt0, hdg0 = sf.sitl_home(scen, scen.vehicle(0))
    lat1, lon1, alt1, hdg1 = sf.sitl_home(scen, scen.vehicle(1))
    assert (round(lat0, 6), round(lon0, 6), alt0, hdg0) == (-35.363261, 149.16523, 584.0, 90.0)
    # docs/sitl.md: instance 1's home is 149.170732 (500 m east), heading 270
    assert abs(lat1 - lat0) < 1e-6 and abs(lon1 - 149.170732) < 2e-6 and round(hdg1) == 270
    cmd = sf.sitl_command(Path("/x/arducopter"), Path("/x/copter.parm"), 2, (lat1, lon1, alt1, hdg1), 40000)
    assert cmd[cmd.index("-I") + 1] == "2" and cmd[cmd.index("--sysid") + 1] == "3"
    assert cmd[cmd.index("--serial0") + 1] == "udpclient:127.0.0.1:14570"
    assert cmd[cmd.index("--serial1") + 1] == "udpclient:127.0.0.1:40000"


@pytest.mark.parametrize("preset", ["safe", "off"])
def test_daemon_configs_validate_under_sitl_and_keep_the_scenario(preset: str, tmp_path: Path) -> None:
    scen = sf.scenario_for(scenario_mod.load(REPO / "configs" / "scenarios" / "sitl" / "overtake_noncoop.yaml"), preset)
    for inst, v in enumerate(scen.vehicles):
        raw = sf.daemon_config(scen, v, 2e9, 47999, None, tmp_path / "logs")
        cfg = config_mod.from_dict(raw, "<t>", (*cli.sitl_overrides(inst), f"vehicle.id={v.id}"))
        assert cfg.vehicle.id == v.id and cfg.vehicle.connection.endswith(str(14550 + 10 * inst))
        assert cfg.beacon.address == "127.255.255.255" and cfg.beacon.port == 47999
        assert cfg.apf.avoid == (preset != "off" and v.avoid)
        assert cfg.apf.params().v_max == v.v_max and cfg.mission.start_time_unix_s == 2e9
        assert len(cfg.mission.waypoints) == 1 and cfg.mission.land_at_end


def test_per_vehicle_altitude_and_start_delay_go_into_the_daemon_config(tmp_path: Path) -> None:
    scen = scenario_mod.load(HEAD_ON, ("vehicles.1.altitude_m=25", "vehicles.1.start_delay_s=4"))
    raw = sf.daemon_config(scen, scen.vehicle(1), 2e9, 47999, None, tmp_path)
    assert raw["mission"]["altitude_m"] == 25 and raw["mission"]["start_time_unix_s"] == 2e9 + 4
    raw0 = sf.daemon_config(scen, scen.vehicle(0), 2e9, 47999, None, tmp_path)
    assert raw0["mission"]["altitude_m"] == 10 and raw0["mission"]["start_time_unix_s"] == 2e9
    with pytest.raises(sf.NotFlyable, match="vehicle 1: start_altitude_m 30"):
        sf.sitl_ready(scenario_mod.load(HEAD_ON, ("vehicles.1.start_altitude_m=30",)))


def test_scenario_for_off_is_the_reference_under_the_same_name() -> None:
    scen = scenario_mod.load(HEAD_ON)
    off = sf.scenario_for(scen, "off")
    assert off.name == scen.name and not any(v.avoid for v in off.vehicles)
    assert off.preset == "paper"  # as apfd-mc flies off: the attraction alone
    assert sf.scenario_for(scen, "safe").preset == "safe"


def test_faults_sitl_cannot_fly_are_dropped_on_both_sides_and_noted() -> None:
    scen = scenario_mod.load(HEAD_ON, ("faults.gps_error_m=5",))
    flown, notes = sf.sitl_ready(scen)
    assert flown.faults.gps_error_m == 0.0 and notes and "gps_error_m 5" in notes[0]


# --- bad input: exit 2, one line ---------------------------------------------------------

def _main(args: list[str], monkeypatch, capsys, env: dict[str, str] | None = None):
    monkeypatch.delenv("ARDUCOPTER", raising=False)
    monkeypatch.setenv("PATH", str(Path(sys.executable).parent) + ":/usr/bin:/bin")  # no arducopter on it
    for k, v in (env or {}).items():
        monkeypatch.setenv(k, v)
    code = sf.main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("args, env, message", [
    ([str(HEAD_ON)], None, "no arducopter binary: give --arducopter PATH"),
    (["--arducopter", "/nonexistent/arducopter", str(HEAD_ON)], None, "not an executable arducopter binary"),
    ([str(HEAD_ON)], {"ARDUCOPTER": "/nonexistent"}, "$ARDUCOPTER /nonexistent: not an executable"),
    ([], None, "no scenario files given"),
    (["missing.yaml"], None, "missing.yaml: no such scenario file"),
    (["--presets", "off,bogus", str(HEAD_ON)], None, "unknown preset 'bogus'"),
    (["--seed", "x", str(HEAD_ON)], None, "--seed: invalid int value"),
    (["--first-instance", "9999", str(HEAD_ON)], None, "--first-instance 9999: expected 0.."),
])
def test_bad_input_exits_2_with_one_line(args, env, message, monkeypatch, capsys) -> None:
    code, out, err = _main(args, monkeypatch, capsys, env)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and out == ""


@pytest.mark.slow
def test_the_command_itself_exits_2_with_one_line_without_a_binary() -> None:
    env = {k: v for k, v in os.environ.items() if k != "ARDUCOPTER"}
    env["PATH"] = str(Path(sys.executable).parent) + ":/usr/bin:/bin"
    proc = subprocess.run([sys.executable, str(TOOL), str(HEAD_ON)], capture_output=True, text=True, env=env,
                          timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "sitl_fidelity: no arducopter binary: give --arducopter PATH (build it as "
        "notes/ardupilot-sitl-build.md says; it is not part of CI)"]


def test_from_json_re_renders_the_markdown(tmp_path: Path, monkeypatch, capsys) -> None:
    import datetime as dt
    doc = sf.document(_rows(), {"version": "ArduCopter V4.6.0-dev (x)", "git_describe": None}, "abc",
                      dt.datetime(2026, 12, 15, tzinfo=dt.timezone.utc))
    src = tmp_path / "f.json"
    src.write_text(json.dumps(doc))
    md = tmp_path / "f.md"
    assert _main(["--from-json", str(src), "--md", str(md)], monkeypatch, capsys)[0] == 0
    assert md.read_text() == sf.render_markdown(doc)
    src.write_text("{}")
    code, _, err = _main(["--from-json", str(src), "--md", str(md)], monkeypatch, capsys)
    assert code == 2 and "not a apfd.sitl-fidelity/1 file" in err


def test_a_worst_encounter_keeps_the_seed_its_index_gives_it(tmp_path: Path) -> None:
    (tmp_path / "index.json").write_text(json.dumps({"encounters": [{"file": "01-e7.yaml", "seed": 728044965}]}))
    assert sf.seed_for(tmp_path / "01-e7.yaml", 0) == 728044965
    assert sf.seed_for(tmp_path / "02-e9.yaml", 3) == 3  # not listed
    assert sf.seed_for(REPO / "configs" / "sitl" / "head_on.yaml", 5) == 5  # no index
    (tmp_path / "index.json").write_text("not json")
    assert sf.seed_for(tmp_path / "01-e7.yaml", 0) == 0


def test_a_flight_is_read_back_from_its_files(tmp_path: Path) -> None:
    # What `fly` leaves: truth samples heard from SITL (unix times), flight.json. Vehicle 0
    # flies 50 m north in 10 s and lands at 12 s; vehicle 1 holds 20 m east of its start.
    scen = scenario_mod.from_dict({"name": "t", "vehicles": [
        {"id": 0, "start": {"north": 0, "east": 0}, "waypoints": [{"north": 50, "east": 0}]},
        {"id": 1, "start": {"north": 0, "east": 20}, "waypoints": [{"north": 0, "east": 20.5}]}]})
    t0 = 1_800_000_000.0
    for vid in (0, 1):
        rows = []
        for k in range(-20, 141):
            t = k / 10
            north = 0.0 if vid == 1 else min(max(t, 0.0), 10.0) * 5.0
            landed = vid == 0 and t >= 12.0
            rows.append({"t_s": t0 + t, "north_m": north, "east_m": 20.0 * vid, "down_m": -10.0 * (not landed),
                         "vn": 0.0, "ve": 0.0, "vd": 0.0, "armed": not landed, "landed": landed})
        (tmp_path / f"truth-{vid}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "flight.json").write_text(json.dumps({
        "scenario": "t", "start_time_unix_s": t0, "instances": [0, 1], "exit_codes": {"0": 0, "1": None},
        "notes": ["n"], "arducopter": "ArduCopter V4.6.0-dev (x)", "apfd_commit": "abc", "flown_utc": "z"}))
    flight = sf.load_flight(tmp_path, scen)
    assert flight.exit_codes == {0: 0, 1: None} and flight.notes == ["n"] and flight.meta["apfd_commit"] == "abc"
    tr = flight.result.tracks[0]
    assert tr.t_s[0] == 0.0 and tr.total_time_s == pytest.approx(12.0)
    assert not tr.completed  # no flight log: its mission sequencer never said it arrived
    from apfd.sim import metrics
    rep = metrics.evaluate(flight.result, None, 15.0)
    assert rep.min_separation_m == pytest.approx(20.0) and not rep.loss_of_separation


def test_a_starved_sitl_clock_is_measured() -> None:
    kept = [{"t_s": 100.0 + k, "boot_s": 5.0 + k} for k in range(30)]
    starved = [{"t_s": 100.0 + k, "boot_s": 5.0 + 0.9 * k} for k in range(30)]
    assert sf.sim_clock_ratio(kept) == pytest.approx(1.0)
    assert sf.sim_clock_ratio(starved) == pytest.approx(0.9)
    assert sf.sim_clock_ratio(kept[:5]) is None and sf.sim_clock_ratio([{"t_s": 1.0}] * 40) is None
