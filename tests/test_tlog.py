"""apfd-replay over ArduPilot .tlog files written here with pymavlink: tracks, separations
against the known geometry, and what apfd would have commanded."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from typing import Callable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from apfd.replay import cli, tlog
from apfd.core.geo import GeoOrigin
from apfd.core.presets import make_params

ORIGIN = GeoOrigin(39.4816, -0.3462, 100.0)
T0 = 1_700_000_000.0
SPEED = 5.0
OFFSET_E = 10.0  # the two legs are 10 m apart east-west
CLIMB = 5.0  # vehicle 2 flies 5 m higher

# NED position and velocity of each vehicle at time t (s since T0): a head-on at 5 m/s each.
Motion = Callable[[float], tuple[float, float, float, float, float, float]]


def v1(t: float):
    return (SPEED * t, 0.0, -20.0, SPEED, 0.0, 0.0)


def v2(t: float):
    return (300.0 - SPEED * t, OFFSET_E, -20.0 - CLIMB, -SPEED, 0.0, 0.0)


def write_tlog(path: Path, vehicles: dict[int, Motion], duration_s: float = 60.0, rate_hz: float = 5.0,
               mavlink1: frozenset[int] = frozenset(), ground_s: float = 0.0) -> Path:
    """A tlog as a ground station writes it: 8-byte big-endian microseconds, then the packet.

    ``ground_s``: each vehicle sits on the ground (altitude above home 0) this long first.
    HEARTBEATs, ATTITUDEs and a GCS heartbeat are mixed in, as in any real tlog."""
    macs = {sid: mavlink2.MAVLink(None, srcSystem=sid, srcComponent=1) for sid in vehicles}
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    with open(path, "wb") as f:
        def put(t: float, buf: bytes) -> None:
            f.write(struct.pack(">Q", int(round((T0 + t) * 1e6))) + buf)

        for i in range(int(duration_s * rate_hz) + 1):
            t = i / rate_hz
            put(t, mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs))
            for sid, motion in vehicles.items():
                n, e, d, vn, ve, vd = motion(t)
                on_ground = t < ground_s
                lat, lon, alt = ORIGIN.to_geodetic(n, e, 0.0 if on_ground else d)
                rel = 0.0 if on_ground else -d
                msg = mavlink2.MAVLink_global_position_int_message(
                    int(t * 1000), round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(rel * 1000),
                    round(vn * 100), round(ve * 100), round(vd * 100), 0)
                ts = t + 0.002 * sid  # the ground station receives them one after another
                put(ts, msg.pack(macs[sid], force_mavlink1=sid in mavlink1))
                put(ts, mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(macs[sid]))
                put(ts, mavlink2.MAVLink_attitude_message(int(t * 1000), 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
                    .pack(macs[sid]))
    return path


@pytest.fixture
def head_on(tmp_path) -> Path:
    return write_tlog(tmp_path / "flight.tlog", {1: v1, 2: v2}, mavlink1=frozenset({2}))


def test_tracks_from_one_tlog_with_two_sysids(head_on):
    fixes = tlog.read([head_on])
    assert sorted(fixes) == [1, 2]  # the GCS (255) is no vehicle
    assert len(fixes[2]) == 301 and fixes[2].duplicates == 0  # written as MAVLink 1: read too
    _, tracks = tlog.build(fixes)
    tr = tracks[2]
    assert tr.t_s[0] == pytest.approx(T0 + 0.004, abs=1e-6)  # the tlog timestamp, not time_boot_ms
    n, e, d = tr.north_m[150], tr.east_m[150], tr.down_m[150]  # t = 30 s
    assert n == pytest.approx(150.0, abs=0.02) and e == pytest.approx(OFFSET_E, abs=0.02)
    assert d == pytest.approx(-CLIMB, abs=0.01)  # AMSL altitudes, origin at vehicle 1's first fix
    assert (tr.vn_m_s[0], tr.ve_m_s[0], tr.vd_m_s[0]) == pytest.approx((-SPEED, 0.0, 0.0))


def test_separation_matches_the_geometry(head_on):
    doc, *_ = tlog.analyse([head_on], make_params("paper"))
    (pair,) = doc["pairs"]
    assert (pair["a"], pair["b"]) == (1, 2)
    # Closest approach when they are abreast at t = 30 s: 10 m east, 5 m up.
    assert pair["min_horizontal_m"] == pytest.approx(OFFSET_E, abs=0.05)
    assert pair["min_distance_m"] == pytest.approx(math.hypot(OFFSET_E, CLIMB), abs=0.05)
    assert pair["t_min_s"] == pytest.approx(30.0, abs=0.05)
    assert doc["min_separation_m"] == pytest.approx(math.hypot(OFFSET_E, CLIMB), abs=0.05)


def test_apfd_would_have_been_repelled_when_close(head_on):
    doc, tracks, g, reps = tlog.analyse([head_on], make_params("paper"))
    r1, r2 = reps[1], reps[2]
    # Paper gating: d / r < 15 s with r = 5 m/s, i.e. within 75 m horizontally.
    t_gate = (300.0 - math.sqrt(75.0 ** 2 - OFFSET_E ** 2)) / (2 * SPEED)
    first = next(t for t, a in zip(r1.t_rel_s, r1.avoiding) if a)
    assert first == pytest.approx(t_gate, abs=0.35)  # 10 Hz ticks on 5 Hz samples
    # Far apart: no target (hover), nobody gated in: the command is exactly zero.
    early = r1.t_rel_s.index(next(t for t in r1.t_rel_s if t > 5.0))
    assert r1.command[early] == (0.0, 0.0, 0.0) and not r1.avoiding[early]
    # Abreast: pushed apart sideways, each away from the other.
    k1 = min(range(r1.ticks), key=lambda k: abs(r1.t_rel_s[k] - 30.0))
    k2 = min(range(r2.ticks), key=lambda k: abs(r2.t_rel_s[k] - 30.0))
    assert r1.avoiding[k1] and r2.avoiding[k2]
    assert r1.command[k1][1] < -1.0 and r2.command[k2][1] > 1.0
    v = doc["vehicles"][0]["apfd"]
    assert v["avoiding_s"] == pytest.approx(r1.avoiding_ticks * 0.1)
    assert v["avoiding_intervals"][0]["neighbors"] == [2]
    assert v["avoiding_intervals"][0]["closest_m"] == pytest.approx(OFFSET_E, abs=0.2)


def test_safe_preset_reacts_earlier_than_paper(head_on):
    paper, *_ = tlog.analyse([head_on], make_params("paper"))
    safe, *_ = tlog.analyse([head_on], make_params("safe"))
    # The safe gate uses the closing speed (10 m/s), so it reacts at twice the distance.
    assert safe["vehicles"][0]["apfd"]["first_avoiding_t_s"] < paper["vehicles"][0]["apfd"]["first_avoiding_t_s"] - 5


def test_one_tlog_per_vehicle_gives_the_same(tmp_path, head_on):
    a = write_tlog(tmp_path / "uav1.tlog", {1: v1})
    b = write_tlog(tmp_path / "uav2.tlog", {2: v2}, mavlink1=frozenset({2}))
    both, *_ = tlog.analyse([head_on], make_params("paper"))
    split, *_ = tlog.analyse([a, b], make_params("paper"))
    assert split["pairs"] == both["pairs"] and split["vehicles"] == both["vehicles"]
    # The same vehicle in two tlogs (two ground stations): each packet counted once.
    dup, *_ = tlog.analyse([head_on, b], make_params("paper"))
    assert dup["pairs"] == both["pairs"] and dup["vehicles"][1]["duplicates_dropped"] == 301


def test_on_the_ground_is_no_conflict(tmp_path):
    p = write_tlog(tmp_path / "g.tlog", {1: v1, 2: v2}, ground_s=10.0)
    doc, tracks, g, reps = tlog.analyse([p], make_params("paper"))
    assert doc["vehicles"][0]["airborne_from_s"] == pytest.approx(10.0, abs=0.01)
    assert min(reps[1].t_rel_s) >= 10.0 - 1e-9  # no apfd ticks before take-off


def test_target_last_flies_towards_the_final_position(head_on):
    doc, tracks, g, reps = tlog.analyse([head_on], make_params("paper"), target="last")
    r1 = reps[1]
    k = next(i for i, t in enumerate(r1.t_rel_s) if t >= 2.0)
    assert r1.command[k][0] == pytest.approx(10.0, abs=1e-6)  # v_max north, towards n = 300
    assert doc["target"] == "last"


def test_torn_tlog_end_is_the_end(tmp_path, head_on):
    data = head_on.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[:-20])
    tracks = tlog.read([cut])
    assert 299 <= len(tracks[1]) <= 301 and 299 <= len(tracks[2]) <= 301


def test_cli_table_json_plots(tmp_path, head_on, capsys):
    out = tmp_path / "t.json"
    plots = tmp_path / "plots"
    csv_path = tmp_path / "t.csv"
    rc = cli.main([str(head_on), "--set", "apf.preset=paper", "--json", str(out), "--plot", str(plots),
                      "--csv", str(csv_path), "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["source"] == "tlog" and doc["params"]["preset"] == "paper" and doc["set"] == ["apf.preset=paper"]
    assert [v["sysid"] for v in doc["vehicles"]] == [1, 2]
    assert "min separation 11.18 m" in text
    assert sorted(p.name for p in plots.glob("*.png")) == ["tlog-distance.png", "tlog-speed.png",
                                                           "tlog-trajectory.png"]
    rows = csv_path.read_text().splitlines()
    assert rows[0].startswith("sysid,t_rel_s,cmd_n") and len(rows) - 1 == sum(
        v["apfd"]["ticks"] for v in doc["vehicles"])


def test_cli_errors(tmp_path, capsys):
    single = write_tlog(tmp_path / "one.tlog", {1: v1}, duration_s=2.0)
    assert cli.main([str(single), "--no-progress"]) == cli.EXIT_INPUT
    assert "only one vehicle" in capsys.readouterr().err
    assert cli.main([str(tmp_path / "missing.tlog")]) == cli.EXIT_INPUT
    assert "no such file" in capsys.readouterr().err
    assert cli.main([str(single), "--set", "apf.alpha=-1"]) == cli.EXIT_INPUT
    assert "apf.alpha = -1: expected a number > 0" in capsys.readouterr().err
    (tmp_path / "x.jsonl").write_text("")
    assert cli.main([str(single), str(tmp_path / "x.jsonl")]) == cli.EXIT_INPUT
    assert "not both" in capsys.readouterr().err
