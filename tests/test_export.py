"""apfd-replay LOG --export tlog|csv: the flight log in Mission Planner / MAVExplorer / QGC and
in spreadsheets; the exported .tlog read back by apfd.replay.tlog gives the same separations."""

from __future__ import annotations

import csv
import json
import math
import os

import pytest
from test_replay import write_synthetic_log

from apfd.core import adsb
from apfd.replay import cli, export, flights, tlog
from apfd.shell import flightlog


def _log_with_states(tmp_path):
    """The replay tests' synthetic head-on (real tick step, real FlightLog), plus two state
    records as the daemon writes them."""
    path = write_synthetic_log(tmp_path)
    lines = path.read_text().splitlines(keepends=True)
    first_tick = next(i for i, line in enumerate(lines) if '"kind":"tick"' in line)
    states = [json.dumps({"kind": "state", "t_s": 100.0, "state": "taking_off", "previous": "ready",
                          "event": "start", "wall_time_s": 1.7e9}) + "\n",
              json.dumps({"kind": "state", "t_s": 102.0, "state": "avoiding", "previous": "taking_off",
                          "event": "airborne", "wall_time_s": 1.7e9 + 2}) + "\n"]
    lines[first_tick:first_tick] = states[:1]
    k = next(i for i, line in enumerate(lines) if '"state":"avoiding"' in line and '"kind":"tick"' in line)
    lines[k:k] = states[1:]
    path.write_text("".join(lines))
    return path


def _messages(path):
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while (m := conn.recv_match(blocking=False)) is not None:
        out.append(m)
    conn.close()
    return out


def test_tlog_round_trip_gives_the_same_separations(tmp_path):
    log = _log_with_states(tmp_path)
    (run,) = flights.group_logs([log])
    (res,) = export.export([run], "tlog", str(tmp_path / "out.tlog"))
    ticks = [r for r in flightlog.read(log) if r["kind"] == "tick"]
    assert res.ticks == len(ticks) == 260
    # the separations the daemon saw, tick by tick, and as the replay reports them
    seen = [math.hypot(n["north_m"] - t["own"]["north_m"], n["east_m"] - t["own"]["east_m"])
            for t in ticks for n in t["neighbors"]]
    rep = flights.replay_run(run)
    assert rep.neighbors[7].min_distance_m == pytest.approx(min(seen), abs=1e-9)
    # read back by our own tlog import: own track from GLOBAL_POSITION_INT, the neighbour
    # from ADSB_VEHICLE (apfd's ICAO block), paired with the vehicle that reported it
    fixes = tlog.read([res.path])
    assert sorted(fixes) == [3] and len(fixes[3]) == 260
    origin, tracks = tlog.build(fixes)
    traffic = tlog.read_traffic([res.path], origin)
    assert sorted(traffic) == [(3, 7)]
    (pair,) = tlog.traffic_pairs(tracks, traffic, 10.0, tracks[3].t_s[0])
    assert (pair.a, pair.b, pair.seen_by) == (3, 7, 3)
    # the same closest approach (the tlog interpolates between samples: never farther; the
    # wire rounds positions to 1e-7 deg, 1 cm)
    assert pair.min_horizontal_m == pytest.approx(min(seen), abs=0.03)
    assert pair.min_horizontal_m <= min(seen) + 0.02


def test_tlog_holds_position_traffic_command_distance_and_texts(tmp_path):
    log = _log_with_states(tmp_path)
    (run,) = flights.group_logs([log])
    (res,) = export.export([run], "tlog", str(tmp_path / "out.tlog"))
    msgs = _messages(res.path)
    assert all(m.get_srcSystem() == 3 and m.get_srcComponent() == 191 for m in msgs)
    kinds = [m.get_type() for m in msgs]
    assert kinds.count("GLOBAL_POSITION_INT") == 260 and kinds.count("ADSB_VEHICLE") == 260
    assert 25 <= kinds.count("HEARTBEAT") <= 28  # one a second over 26 s
    ads = [m for m in msgs if m.get_type() == "ADSB_VEHICLE"]
    assert {m.ICAO_address for m in ads} == {adsb.icao_of(7)} and ads[0].callsign == "APFD7"
    assert all(m.flags & adsb.FLAG_HEADING for m in ads)  # it flies at 8 m/s
    assert ads[0].heading == 18000 and ads[0].hor_velocity == 800  # south (head-on)
    nvf = {}
    for m in msgs:
        if m.get_type() == "NAMED_VALUE_FLOAT":
            nvf.setdefault(m.name, []).append(m.value)
    assert set(nvf) == {"APFD_VN", "APFD_VE", "APFD_VD", "APFD_DMIN"}
    ticks = [r for r in flightlog.read(log) if r["kind"] == "tick"]
    assert nvf["APFD_VN"] == pytest.approx([t["out"]["command"][0] for t in ticks], abs=1e-5)  # float32
    texts = [(m.severity, m.text) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts[:2] == [(6, "apfd: taking_off (start)"), (6, "apfd: avoiding (airborne)")]
    starts = [t for s, t in texts if t.startswith("apfd: avoiding 7 at ")]
    assert len(starts) >= 1 and all(len(t) <= 50 for _, t in texts)
    assert any(s == 4 for s, t in texts if t in starts)  # WARNING


def test_csv_is_one_row_per_tick(tmp_path):
    log = _log_with_states(tmp_path)
    out = tmp_path / "flight.csv"
    assert cli.main([str(log), "--export", "csv", "--output", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    ticks = [r for r in flightlog.read(log) if r["kind"] == "tick"]
    assert len(rows) == len(ticks) == 260 and list(rows[0]) == export.CSV_COLUMNS
    for row, t in zip(rows, ticks):
        n = t["neighbors"][0]
        assert float(row["closest_m"]) == math.hypot(n["north_m"] - t["own"]["north_m"],
                                                     n["east_m"] - t["own"]["east_m"])
        assert [float(row[c]) for c in ("cmd_vn_m_s", "cmd_ve_m_s", "cmd_vd_m_s")] == t["out"]["command"]
        assert row["state"] == t["state"] and row["closest_id"] == "7"
    assert rows[0]["utc"].startswith("2023-11-14T22:13:20")  # wall_time_s 1.7e9


def test_export_bad_input_is_one_line_exit_2(tmp_path, capsys):
    log = _log_with_states(tmp_path)
    assert cli.main([str(log), "--export", "tlog", "--output", str(tmp_path / "no" / "x.tlog")]) == 2
    assert "does not exist" in capsys.readouterr().err
    t = tmp_path / "x.tlog"
    t.write_bytes(b"")
    assert cli.main([str(t), "--export", "csv"]) == 2
    assert "converts apfd flight logs" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.main([str(log), "--export", "kml"])
    assert exc.value.code == 2


def test_export_default_path_is_the_run_name_in_the_cwd(tmp_path, monkeypatch, capsys):
    log = _log_with_states(tmp_path / "logs") if (tmp_path / "logs").mkdir() is None else None
    monkeypatch.chdir(tmp_path)
    assert cli.main([str(log), "--export", "tlog"]) == 0
    (run,) = flights.group_logs([log])
    assert (tmp_path / f"{run.name}.tlog").is_file()
    assert f"wrote {tmp_path / run.name}.tlog (260 ticks" in capsys.readouterr().out
