"""apfd-replay over flight logs: bit-exact on a real stack run, counterfactuals, divergences,
torn and rotated logs, several vehicles, --set validation, plots and JSON.

One real stack run (two fake autopilots, two real daemons, real MAVSDK and beacons; a
head-on of two 120 m legs, paper preset) is flown once per module, in real time (about
100 s); the other tests use its logs or a synthetic log written with the real FlightLog
writer and the real tick step (fast).
"""

from __future__ import annotations

import dataclasses
import io
from datetime import datetime, timezone
import json
import math
from pathlib import Path

import pytest

from apfd.shell import flightlog
from apfd.replay import cli, flights, report
from apfd.replay.progress import ProgressBar
from apfd.core import tick
from apfd.core.apf import ControllerMemory, Target
from apfd.core.mission import Mission, Progress
from apfd.core.presets import make_params
from apfd.core.state import NeighborState, OwnState

# --------------------------------------------------------------------------------------
# The real stack run


@pytest.fixture(scope="module")
def stack_logs(tmp_path_factory) -> list[Path]:
    from apfd.sim import scenario, stack

    sc = scenario.from_dict({
        "name": "replay_head_on", "origin": {"lat": 39.4816, "lon": -0.3462}, "altitude_m": 10,
        "apf": {"preset": "paper"}, "max_time_s": 60,
        "vehicles": [{"id": 0, "start": {"north": 0, "east": 0}, "waypoints": [{"north": 120, "east": 0}]},
                     {"id": 1, "start": {"north": 120, "east": 1}, "waypoints": [{"north": 0, "east": 1}]}]})
    out = tmp_path_factory.mktemp("stack")
    res = stack.run_scenario(sc, 0, out_dir=out, with_reference=False, start_delay_s=25)
    assert res.info["failed_daemons"] == {}, res.info
    logs = [p for d in sorted(out.glob("avoid/flightlogs-*")) for p in flightlog.log_files(d)]
    assert len(logs) == 2 and all(p.suffix == ".msgpack" for p in logs), logs  # the daemon's default
    return logs


@pytest.fixture(scope="module")
def stack_jsonl(stack_logs, tmp_path_factory) -> list[Path]:
    """The same flights as JSON lines (``apfd-replay --export jsonl``, the encoding of logs
    from before msgpack became the default), for the tests that edit a log line by line."""
    from apfd.replay import export

    out = tmp_path_factory.mktemp("jsonl")
    paths = []
    for log in stack_logs:
        (run,) = flights.group_logs([log])
        (res,) = export.export([run], "jsonl", str(out / log.with_suffix(".jsonl").name))
        paths.append(res.path)
    return paths


def _run(argv: list[str], capsys) -> tuple[int, str, str]:
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.slow
def test_real_stack_log_replays_bit_exact(stack_logs, tmp_path, capsys):
    out = tmp_path / "r.json"
    rc, text, _ = _run([*map(str, stack_logs), "--json", str(out), "--no-progress"], capsys)
    doc = json.loads(out.read_text())
    assert rc == 0 and doc["bit_exact"] is True
    assert [r["vehicle_id"] for r in doc["runs"]] == [0, 1]  # two vehicles: one report each
    for r in doc["runs"]:
        assert r["bit_exact"] is True and r["divergent_ticks"] == 0 and r["chain_breaks"] == 0
        assert r["first_divergence"] is None
        assert r["ticks"] > 300  # ~10 Hz over takeoff, the encounter and the landing
        # A real encounter was recorded: the other vehicle came within the gating range.
        (nb,) = r["neighbors"]
        assert nb["id"] == 1 - r["vehicle_id"]
        assert 5.0 < nb["min_distance_m"] < 60.0
        assert r["avoiding_s"] > 1.0
    assert "bit-exact: yes" in text


@pytest.mark.slow
def test_every_replayed_command_equals_the_recorded_one(stack_logs):
    for run in flights.group_logs(stack_logs):
        rep = flights.replay_run(run)
        assert rep.ticks == len(rep.series.recorded) > 300
        assert all(a == b for a, b in zip(rep.series.recorded, rep.series.replayed))
        # and what was sent is among them: ticks in the avoiding state carry real commands
        assert any(s == "avoiding" for s in rep.series.state)


@pytest.mark.slow
def test_counterfactual_replay_changes_the_commands(stack_logs, tmp_path, capsys):
    out = tmp_path / "cf.json"
    rc, text, _ = _run([str(stack_logs[0]), "--set", "apf.time_to_react=1", "--json", str(out),
                        "--no-progress"], capsys)
    assert rc == 0
    (r,) = json.loads(out.read_text())["runs"]
    cf = r["counterfactual"]
    assert r["bit_exact"] is True  # the check against the recorded parameters still runs
    assert cf["changed_params"] == {"time_to_react": [15.0, 1.0]}
    assert cf["changed_ticks"] > 10 and cf["max_command_diff_m_s"] > 1.0
    # Gating at 1 s instead of 15 s: apfd would have reacted far less, and later.
    assert cf["avoiding_s"] < r["avoiding_s"]
    first = cf["first_change"]
    assert first["recorded"] != first["replayed"]
    assert first["t_rel_s"] >= r["avoiding_intervals_s"][0][0] - 1e-3  # (rounded to ms)
    assert "counterfactual (apf.time_to_react=1)" in text


@pytest.mark.slow
def test_counterfactual_alpha_and_preset(stack_logs):
    (run,) = flights.group_logs(stack_logs[:1])
    rec = flights.recorded_params(run.start)
    a = flights.replay_run(run, flights.counterfactual_params(rec, ["apf.alpha=0.06"]))
    assert a.cf_changed_ticks > 0 and a.cf_max_diff_m_s > 0.1
    # same neighbours gated in (alpha only scales the repulsion), different commands
    assert a.cf_avoiding_ticks == a.rec_avoiding_ticks
    safe = flights.replay_run(run, flights.counterfactual_params(rec, ["apf.preset=safe"]))
    assert safe.counterfactual.params.tie_break and safe.cf_changed_ticks > 0


def _ticks_of(path: Path) -> list[int]:
    """Line indexes (0-based) of the tick records in a log file."""
    return [i for i, line in enumerate(path.read_text().splitlines()) if '"kind":"tick"' in line]


@pytest.mark.slow
def test_altered_recorded_command_is_reported_at_its_tick(stack_jsonl, tmp_path, capsys):
    src = stack_jsonl[0]
    lines = src.read_text().splitlines(keepends=True)
    tick_lines = _ticks_of(src)
    k = len(tick_lines) // 2  # a tick in the middle of the flight
    rec = json.loads(lines[tick_lines[k]])
    original = list(rec["out"]["command"])
    rec["out"]["command"][1] = math.nextafter(original[1], math.inf)  # one ulp: still a divergence
    lines[tick_lines[k]] = json.dumps(rec, separators=(",", ":")) + "\n"
    bad = tmp_path / src.name
    bad.write_text("".join(lines))
    out = tmp_path / "d.json"
    rc, text, _ = _run([str(bad), "--json", str(out), "--no-progress"], capsys)
    assert rc == cli.EXIT_DIVERGED
    (r,) = json.loads(out.read_text())["runs"]
    d = r["first_divergence"]
    assert r["bit_exact"] is False and r["divergent_ticks"] == 1
    assert d["tick"] == k and d["line"] == tick_lines[k] + 1
    assert d["t_s"] == rec["t_s"]
    assert d["differs"] == ["command"]
    assert d["recorded"] == rec["out"]["command"] and d["replayed"] == original
    start = json.loads(lines[0])
    wall = datetime.fromtimestamp(start["wall_time_s"] + rec["t_s"] - start["t_s"], tz=timezone.utc)
    assert d["utc"][:19] == wall.strftime("%Y-%m-%dT%H:%M:%S")
    assert f"first divergence: tick {k}" in text


@pytest.mark.slow
def test_altered_recorded_memory_breaks_the_chain(stack_jsonl, tmp_path):
    # The paper preset never reads last_command, so the output stays the same; the chain
    # check still sees a memory that the previous tick did not produce.
    src = stack_jsonl[0]
    lines = src.read_text().splitlines(keepends=True)
    tick_lines = _ticks_of(src)
    k = next(i for i in range(1, len(tick_lines)) if json.loads(lines[tick_lines[i]])["state"] == "avoiding"
             and json.loads(lines[tick_lines[i]])["memory"]["last_t_s"] is not None)
    rec = json.loads(lines[tick_lines[k]])
    rec["memory"]["last_command"][0] += 0.5
    lines[tick_lines[k]] = json.dumps(rec, separators=(",", ":")) + "\n"
    bad = tmp_path / src.name
    bad.write_text("".join(lines))
    (run,) = flights.group_logs([bad])
    rep = flights.replay_run(run)
    assert not rep.bit_exact and rep.divergent_ticks == 0 and rep.chain_breaks >= 1
    assert rep.first_divergence.tick == k and rep.first_divergence.differs == ["input.memory"]


@pytest.mark.slow
def test_torn_last_line_replays(stack_jsonl, tmp_path):
    src = stack_jsonl[1]
    data = src.read_bytes()
    body = data[: data.rstrip(b"\n").rfind(b"\n") + 1]  # drop the stop record
    last_tick = body[: body.rstrip(b"\n").rfind(b"\n") + 1]  # and the last tick ...
    torn = last_tick + body[len(last_tick): len(last_tick) + 200]  # ... half written (SIGKILL)
    p = tmp_path / src.name
    p.write_bytes(torn)
    (full,) = flights.group_logs([src])
    (cut,) = flights.group_logs([p])
    a, b = flights.replay_run(full), flights.replay_run(cut)
    assert b.counts.torn_lines == 1 and a.counts.torn_lines == 0
    assert b.ticks == a.ticks - 1 and b.bit_exact and b.stop is None


@pytest.mark.slow
def test_rotated_parts_are_one_run(stack_jsonl, tmp_path, capsys):
    src = stack_jsonl[0]
    lines = src.read_text().splitlines(keepends=True)
    stem = src.name[: -len(".jsonl")]
    cut1, cut2 = len(lines) // 3, 2 * len(lines) // 3
    parts = [tmp_path / f"{stem}.jsonl", tmp_path / f"{stem}.1.jsonl", tmp_path / f"{stem}.2.jsonl"]
    for p, chunk in zip(parts, (lines[:cut1], lines[cut1:cut2], lines[cut2:])):
        p.write_text("".join(chunk))
    runs = flights.group_logs([parts[2], parts[0], parts[1]])  # any order on the command line
    assert len(runs) == 1 and [f.path for f in runs[0].files] == parts
    whole = flights.replay_run(flights.group_logs([src])[0])
    joined = flights.replay_run(runs[0])
    assert joined.bit_exact and joined.ticks == whole.ticks
    assert joined.series.recorded == whole.series.recorded
    # A later part without the first file: nothing to take the parameters from.
    rc, _, err = _run([str(parts[1]), "--no-progress"], capsys)
    assert rc == cli.EXIT_INPUT and f"{stem}.jsonl" in err and "start record" in err


@pytest.mark.slow
def test_plots_and_csv(stack_logs, tmp_path, capsys):
    plots = tmp_path / "plots"
    csv_path = tmp_path / "ticks.csv"
    rc, _, _ = _run([*map(str, stack_logs), "--set", "apf.alpha=0.06", "--plot", str(plots),
                     "--csv", str(csv_path), "--no-progress"], capsys)
    assert rc == 0
    names = sorted(p.name for p in plots.glob("*.png"))
    assert names == sorted(f"uav{v}-{k}.png" for v in (0, 1) for k in ("trajectory", "speed", "distance"))
    for p in plots.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    rows = csv_path.read_text().splitlines()
    assert rows[0].split(",") == report.CSV_COLUMNS
    ticks = sum(flights.replay_run(r, keep_series=False).ticks for r in flights.group_logs(stack_logs))
    assert len(rows) - 1 == ticks


# --------------------------------------------------------------------------------------
# A synthetic log: the real writer, the real tick step, the daemon's rules (fast)

PLAN = Mission((Target(150.0, 0.0, -10.0),), 1.0)


def write_synthetic_log(directory: Path, preset: str = "safe", vehicle_id: int = 3, n_ticks: int = 260,
                        takeoff_ticks: int = 20, stem: str | None = None, **overrides) -> Path:
    """A head-on flight as the daemon logs it: own vehicle follows its commands, the other
    flies straight at it. During the first ``takeoff_ticks`` (state taking_off) the daemon
    does not keep memory or progress, as in apfd.shell.daemon."""
    params = make_params(preset, overrides)
    log = flightlog.FlightLog(directory, stem or f"apfd-{vehicle_id}-20250101-000000-4242")
    log.write("start", {"schema": flightlog.SCHEMA, "vehicle_id": vehicle_id, "epoch": 1,
                        "params": dataclasses.asdict(params), "mode": "normal",
                        "mission": {"arrival_radius_m": PLAN.arrival_radius_m, "altitude_m": 10.0},
                        "wall_time_s": 1.7e9, "t_s": 100.0})
    log.write("origin", {"lat_deg": 39.4816, "lon_deg": -0.3462, "alt_m": 0.0,
                         "waypoints": [[w.north_m, w.east_m, w.down_m] for w in PLAN.waypoints]})
    n, e, vn, ve = 0.0, 0.0, 0.0, 0.0
    memory, progress = ControllerMemory(), Progress()
    for i in range(n_ticks):
        t = 100.0 + i * 0.1
        state = "taking_off" if i < takeoff_ticks else "avoiding"
        other = NeighborState(7, 150.0 - 8.0 * i * 0.1, 0.5, -10.0, -8.0, 0.0, 0.0, 0.05 * (i % 3))
        inp = tick.TickInput(t, OwnState(n, e, -10.0, vn, ve, 0.0), (other,), progress, memory)
        out = tick.step(inp, PLAN, params, vehicle_id)
        if state == "avoiding":
            memory, progress = out.memory, out.progress
            vn, ve = out.command.vn_m_s, out.command.ve_m_s
            n, e = n + vn * 0.1, e + ve * 0.1
        log.write("tick", {**tick.input_record(inp), "out": tick.output_record(out), "state": state,
                           "sent": state == "avoiding", "lateness_s": 0.001, "mode": "GUIDED",
                           "geo": [39.4816, -0.3462, 10.0]})
    log.write("stop", {"t_s": 100.0 + n_ticks * 0.1, "state": "landed", "exit_code": 0})
    log.close()
    return log.path


def test_synthetic_safe_log_is_bit_exact_and_uses_memory(tmp_path):
    p = write_synthetic_log(tmp_path)
    (run,) = flights.group_logs([p])
    rep = flights.replay_run(run)
    assert rep.bit_exact and rep.ticks == 260
    assert rep.rec_avoiding_ticks > 20  # the encounter happened
    recs = [r for r in flightlog.read(p) if r["kind"] == "tick"]
    assert any(r["out"]["diag"]["rate_limited"] for r in recs)  # memory mattered
    assert any(r["memory"]["sides"] for r in recs)


def test_counterfactual_carries_its_own_memory_forward(tmp_path):
    """The what-if's memory is its own (fed forward where the daemon fed its own forward),
    while own and neighbour states stay as recorded."""
    p = write_synthetic_log(tmp_path)
    (run,) = flights.group_logs([p])
    cf = flights.counterfactual_params(flights.recorded_params(run.start), ["apf.overrides.accel_limit_m_s2=0.5"])
    rep = flights.replay_run(run, cf)
    recs = [r for r in flightlog.read(p) if r["kind"] == "tick"]
    memory, progress = ControllerMemory(), Progress()
    expected = []
    for r in recs:
        inp = tick.input_from_record(r)
        out = tick.step(tick.TickInput(inp.t_s, inp.own, inp.neighbors, progress, memory), PLAN, cf.params, 3)
        if r["state"] == "avoiding":  # the daemon kept its memory only while commanding
            memory, progress = out.memory, out.progress
        expected.append((out.command.vn_m_s, out.command.ve_m_s, out.command.vd_m_s))
    assert rep.series.counterfactual == expected
    assert rep.cf_changed_ticks > 0
    # With the recorded memory instead, the rate limit would start from other commands.
    stateless = [tick.step(tick.input_from_record(r), PLAN, cf.params, 3).command for r in recs]
    assert any((c.vn_m_s, c.ve_m_s, c.vd_m_s) != x for c, x in zip(stateless, expected))


def test_several_vehicles_and_restarts_are_separate_runs(tmp_path, capsys):
    a = write_synthetic_log(tmp_path / "a", vehicle_id=1, n_ticks=40)
    b = write_synthetic_log(tmp_path / "b", vehicle_id=2, n_ticks=40)
    c = write_synthetic_log(tmp_path / "c", vehicle_id=1, n_ticks=30, stem="apfd-1-20250101-001000-999")
    runs = flights.group_logs([c, b, a])
    assert [(r.vehicle_id, r.name) for r in runs] == [
        (1, "apfd-1-20250101-000000-4242"), (1, "apfd-1-20250101-001000-999"), (2, "apfd-2-20250101-000000-4242")]
    rc, text, _ = _run([str(a), str(b), str(c), "--no-progress"], capsys)
    assert rc == 0 and text.count("bit-exact: yes") == 3


@pytest.mark.parametrize("setting, message", [
    ("apf.v_max=-3", "apf.v_max = -3: expected a number 0.1..30"),
    ("apf.preset=fancy", "apf.preset = 'fancy': expected one of"),
    ("apf.overrides.nope=1", "apf.overrides.nope: unknown controller parameter"),
    ("apf.overrides.tie_break=3", "apf.overrides.tie_break = 3: expected true or false"),
    ("apf.tim_to_react=3", "apf.tim_to_react: unknown key"),
    ("apf.rate_hz=20", "tick rate cannot change"),
    ("mission.altitude_m=20", "only apf.* keys"),
    ("apf.time_to_react", "expected apf.KEY=VALUE"),
    ("apf.ds=80", "apf.ds = 80.0: expected less than apf.d0"),
])
def test_bad_set_gives_a_clear_error(tmp_path, capsys, setting, message):
    p = write_synthetic_log(tmp_path, n_ticks=5)
    rc, _, err = _run([str(p), "--set", setting, "--no-progress"], capsys)
    assert rc == cli.EXIT_INPUT and message in err, err


def test_preset_switch_keeps_the_flights_explicit_values(tmp_path):
    p = write_synthetic_log(tmp_path, preset="paper", n_ticks=5, time_to_react=20.0, gps_margin_m=2.0)
    (run,) = flights.group_logs([p])
    rec = flights.recorded_params(run.start)
    cf = flights.counterfactual_params(rec, ["apf.preset=safe"])
    assert cf.params.tie_break and cf.params.time_to_react == 20.0 and cf.params.gps_margin_m == 2.0
    again = flights.counterfactual_params(rec, ["apf.time_to_react=25"])
    assert again.params == dataclasses.replace(rec, time_to_react=25.0)
    assert flights.counterfactual_params(rec, []).params == rec  # the rebuild is exact


def test_json_shape(tmp_path, capsys):
    p = write_synthetic_log(tmp_path, n_ticks=50)
    out = tmp_path / "s.json"
    rc, _, _ = _run([str(p), "--set", "apf.alpha=0.06", "--json", str(out), "--no-progress"], capsys)
    doc = json.loads(out.read_text())
    assert rc == 0 and set(doc) >= {"tool", "source", "set", "bit_exact", "runs"}
    r = doc["runs"][0]
    assert set(r) >= {"run", "vehicle_id", "files", "params", "mission", "ticks", "duration_s", "torn_lines",
                      "bit_exact", "divergent_ticks", "first_divergence", "avoiding_s", "neighbors",
                      "counterfactual", "replay_ticks_per_s"}
    assert set(r["counterfactual"]) >= {"set", "changed_params", "changed_ticks", "first_change",
                                        "max_command_diff_m_s", "avoiding_s"}
    assert r["neighbors"][0]["id"] == 7 and r["mission"]["waypoints"] == [[150.0, 0.0, -10.0]]


def test_diff_paths_names_what_differs():
    a = {"command": [1.0, 2.0, 3.0], "diag": {"neighbors": [{"distance_m": math.nan, "gated_in": False}]}}
    b = {"command": [1.0, 2.0, 3.0], "diag": {"neighbors": [{"distance_m": math.nan, "gated_in": True}]}}
    assert flights.diff_paths(a, a) == []  # NaN equals NaN here
    assert flights.diff_paths(a, b) == ["diag.neighbors[0].gated_in"]
    assert flights.diff_paths({"x": [1, 2]}, {"x": [1, 2, 3]}) == ["x"]


def test_progress_bar_on_a_non_tty_prints_deciles():
    s = io.StringIO()
    bar = ProgressBar(s, enabled=True)
    for i in range(101):
        bar.update(i, 100, "replaying x")
    bar.close()
    lines = s.getvalue().splitlines()
    assert lines[0] == "replaying x: 0%" and lines[-1] == "replaying x: 100%" and len(lines) == 11


def test_progress_shown_when_forced(tmp_path, capsys):
    p = write_synthetic_log(tmp_path, n_ticks=600)
    rc, _, err = _run([str(p), "--progress"], capsys)
    assert rc == 0 and "100%" in err
    rc, _, err = _run([str(p)], capsys)  # a small log on a non-TTY stderr: no bar
    assert rc == 0 and "%" not in err


def test_json_to_stdout_sends_the_table_to_stderr(tmp_path, capsys):
    p = write_synthetic_log(tmp_path, n_ticks=30)
    rc, out, err = _run([str(p), "--json", "-", "--no-progress"], capsys)
    assert rc == 0 and json.loads(out)["runs"][0]["ticks"] == 30 and "bit-exact: yes" in err
