"""apfd-monitor: the picture (pure), the receive path and the recording, the command's bad input,
passivity, and the monitor against two real daemons (real MAVSDK, fake autopilots, real
authenticated beacons over loopback)."""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from daemon_harness import HOME, running_daemon

from apfd.core import beacon as bc
from apfd.core.beacon import Status
from apfd.core.geo import GeoOrigin
from apfd.shell import flightlog
from apfd.monitor.picture import picture
from apfd.monitor.swarm import Recorder, SwarmMonitor
from apfd.replay import tlog
from apfd.sim import children
from apfd.sim.stack import free_udp_port

REPO = Path(__file__).resolve().parent.parent
ORIGIN = GeoOrigin(39.4816, -0.3462, 30.0)
KEY = bc.Key(1, b"k" * 32)
FLYING = Status.ARMED | Status.IN_AIR | Status.GPS_OK


def beacon(sid: int, seq: int, north_m: float, east_m: float, vel=(0.0, 0.0, 0.0), flags=FLYING,
           up_m: float = 10.0, t_us: int | None = None) -> bc.Beacon:
    lat, lon, alt = ORIGIN.to_geodetic(north_m, east_m, -up_m)
    return bc.Beacon(sid, 1, seq, t_us if t_us is not None else seq * 200_000, lat, lon, alt, vel, flags, 1.0)


# --- the picture ------------------------------------------------------------------------

def test_picture_separations_closest_pair_alarm_and_stale_vehicles():
    snap = ((beacon(1, 1, 0, 0, (5, 0, 0)), 0.1), (beacon(2, 1, 12, 0, (-5, 0, 0)), 0.2),
            (beacon(3, 1, 0, 40), 0.1), (beacon(4, 1, 1, 1), 9.0))
    pic = picture(snap, ORIGIN, 100.0, separation_m=15.0, stale_s=3.0)
    assert [v.id for v in pic.vehicles] == [1, 2, 3, 4]
    assert [v.stale for v in pic.vehicles] == [False, False, False, True]
    # the stale vehicle 4 sits 1.4 m from vehicle 1 but says nothing about now: no pair, no alarm
    assert {(p.a, p.b) for p in pic.pairs} == {(1, 2), (1, 3), (2, 3)}
    c = pic.closest
    assert (c.a, c.b) == (1, 2) and c.horizontal_m == pytest.approx(12.0, abs=0.01)
    assert c.closing_m_s == pytest.approx(10.0, abs=0.01)  # head-on at 5 m/s each
    assert c.alarm and pic.alarm
    assert not any(p.alarm for p in pic.pairs[1:])
    assert pic.vehicles[0].flags == ("ARMED", "IN_AIR", "GPS_OK")
    far = picture(snap, ORIGIN, 100.0, separation_m=10.0, stale_s=3.0)
    assert not far.alarm
    json.dumps(pic.to_json(), allow_nan=False)  # what the page gets is plain JSON


def test_monitor_verifies_beacons_with_the_swarm_key_and_counts_the_rest():
    mon = SwarmMonitor(KEY, separation_m=15.0)
    assert mon.datagram(bc.encode(beacon(1, 1, 0, 0), KEY), 1.0, 1e9) == "accepted"
    assert mon.datagram(bc.encode(beacon(2, 1, 20, 0), bc.Key(1, b"x" * 32)), 1.0, 1e9) == "bad_tag"
    assert mon.datagram(bc.encode(beacon(3, 1, 20, 0), None), 1.0, 1e9) == "bad_unauthenticated"
    assert mon.datagram(b"garbage", 1.0, 1e9) == "bad_length"
    assert mon.datagram(bc.encode(beacon(1, 1, 0, 0), KEY), 1.1, 1e9) == "stale_seq"  # a replay
    pic = mon.refresh(1.2)
    assert [v.id for v in pic.vehicles] == [1]
    counters = mon.counters()
    assert counters["datagrams"] == 5 and counters["table_accepted"] == 1 and counters["bad_tag"] == 1


def test_recording_is_a_tlog_that_replay_reads_with_the_same_separations(tmp_path):
    path = tmp_path / "seen.tlog"
    mon = SwarmMonitor(None, separation_m=15.0, recorder=Recorder(str(path)))
    seen = []
    for k in range(60):  # two vehicles head-on at 5 m/s each, beacons at 5 Hz
        t = k * 0.2
        for sid, n, v in ((1, -30 + 5 * t, 5.0), (2, 30 - 5 * t, -5.0)):
            mon.datagram(bc.encode(beacon(sid, k + 1, n, 3.0 * (sid - 1), (v, 0, 0)), None), t, 1.7e9 + t)
        seen.append(mon.refresh(t).closest.horizontal_m)
    mon.recorder.close()
    _, tracks = tlog.build(tlog.read([path]))
    assert sorted(tracks) == [1, 2] and all(len(tr.t_s) == 60 for tr in tracks.values())
    g = tlog.grid(tracks, 5.0)
    (pair,) = tlog.pairs(g, float(g.t_s[0]))
    assert min(seen) == pytest.approx(3.0, abs=0.05)  # they pass 3 m apart at t = 6 s
    assert pair.min_horizontal_m == pytest.approx(min(seen), abs=0.05)


# --- the command --------------------------------------------------------------------------

def _monitor_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "apfd.monitor", *args]


@pytest.mark.parametrize("args, says", [
    ([], "no swarm key"),
    (["--no-key", "--web", "nonsense"], "--web 'nonsense'"),
    (["--no-key", "--port", "70000"], "--port 70000"),
    (["--no-key", "--separation-m", "-3"], "--separation-m"),
    (["--key-file", "/nonexistent/key"], "cannot read"),
    (["--no-key", "--record", "/nonexistent/dir/x.tlog"], "does not exist"),
    (["--no-key", "--bogus"], "unrecognized arguments"),
])
def test_bad_input_exits_2_with_one_line(args, says):
    res = subprocess.run(_monitor_cmd(*args, "--duration-s", "1"), capture_output=True, text=True, timeout=30,
                         cwd=REPO)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], res.stderr


@contextmanager
def running_monitor(*args: str):
    """The monitor as a subprocess (web on a free port); yields (process, base url)."""
    proc = children.popen(_monitor_cmd("--web", "127.0.0.1:0", "--plain", *args), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, start_new_session=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        url = None
        deadline = time.monotonic() + 20
        while url is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            assert line, f"monitor exited ({proc.poll()}) before serving"
            m = re.search(r"web page on (http://\S+)", line)
            url = m.group(1) if m else None
        assert url, "no web page line"
        yield proc, url
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        proc.stderr.close()


def state(url: str) -> dict:
    with urllib.request.urlopen(url + "state.json", timeout=5) as r:
        return json.loads(r.read())


@pytest.mark.slow
def test_monitor_is_passive_and_serves_on_loopback_only(tmp_path):
    port = free_udp_port()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("", port))
    s.settimeout(0.2)
    try:
        with running_monitor("--no-key", "--port", str(port)) as (proc, url):
            assert url.startswith("http://127.0.0.1:")
            heard = []
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                try:
                    heard.append(s.recv(2048))
                except socket.timeout:
                    pass
            assert heard == []  # the monitor never sends on the swarm's port
            doc = state(url)
            assert doc["vehicles"] == [] and doc["counters"]["datagrams"] == 0
            with urllib.request.urlopen(url, timeout=5) as r:
                page = r.read().decode()
            assert "<script" in page and "http://" not in page.replace(url, "")  # nothing from the network
    finally:
        s.close()


# --- against real daemons ---------------------------------------------------------------

EAST_M = 30.0  # vehicle 2's home is this far east of vehicle 1's


@dataclass
class TwoDaemons:
    doc: dict  # the monitor's state.json while both flew
    summary: str  # its stop line(s)
    true_m: float  # the fakes' true horizontal separation at that moment
    record: Path  # the monitor's recording
    flight_logs: dict[int, list[Path]]  # the daemons' own flight logs


@pytest.fixture(scope="module")
def two_daemons(tmp_path_factory) -> TwoDaemons:
    """Two real keyed daemons flying north side by side, 30 m apart, and the monitor."""
    tmp_path = tmp_path_factory.mktemp("two-daemons")
    key_file = tmp_path / "swarm.key"
    key_file.write_text(secrets.token_hex(32) + "\n")
    key_file.chmod(0o600)
    port = free_udp_port()
    record = tmp_path / "monitor.tlog"
    lat2, lon2, _ = ORIGIN.to_geodetic(0.0, EAST_M, 0.0)
    home2 = f"{lat2:.9f},{lon2:.9f},30,0"
    assert HOME.startswith("39.4816,-0.3462,30")

    def beacon_cfg(vid: int) -> dict:
        return {"beacon": {"key_file": str(key_file), "require_key": True, "epoch_file": str(tmp_path / f"ep{vid}")},
                "mission": {"waypoints": [{"north": 200, "east": 0}]}}

    with running_monitor("--key-file", str(key_file), "--port", str(port), "--separation-m", "40",
                         "--record", str(record)) as (mon, url), \
            running_daemon(tmp_path, beacon_cfg(1), vehicle_id=1, beacon_port=port) as d1, \
            running_daemon(tmp_path, beacon_cfg(2), ap_args=["--home", home2], vehicle_id=2,
                           beacon_port=port) as d2:
        d1.wait_state("avoiding", 60)
        d2.wait_state("avoiding", 60)

        def both_flying() -> dict | None:
            doc = state(url)
            fresh = [v for v in doc["vehicles"] if "IN_AIR" in v["flags"] and v["speed_m_s"] > 1.0 and not v["stale"]]
            return doc if len(fresh) == 2 else None

        d1.wait_for(both_flying, 30, "the monitor to see both vehicles flying")
        time.sleep(3.0)
        doc = state(url)
        t1, t2 = d1.ap.ctl.truth(), d2.ap.ctl.truth()
        n1, e1, _ = ORIGIN.to_ned(t1["lat"], t1["lon"], t1["alt_m"])
        n2, e2, _ = ORIGIN.to_ned(t2["lat"], t2["lon"], t2["alt_m"])
        os.killpg(mon.pid, signal.SIGTERM)
        assert mon.wait(15) == 0
        summary = mon.stderr.read()
    return TwoDaemons(doc, summary, math.hypot(n2 - n1, e2 - e1), record,
                      {1: flightlog.log_files(d1.log_dir), 2: flightlog.log_files(d2.log_dir)})


@pytest.mark.slow
def test_monitor_against_two_real_daemons(two_daemons, tmp_path):
    doc, summary = two_daemons.doc, two_daemons.summary
    assert [v["id"] for v in doc["vehicles"]] == [1, 2]
    for v in doc["vehicles"]:
        assert {"ARMED", "IN_AIR", "GPS_OK"} <= set(v["flags"]) and v["age_s"] < 1.5
    assert doc["closest"] == [1, 2]
    pair = doc["pairs"][0]
    # beacons are up to one period (0.2 s) old and the fakes' GPS is noisy: a few metres
    assert pair["horizontal_m"] == pytest.approx(two_daemons.true_m, abs=4.0)
    assert doc["alarm"] is (pair["horizontal_m"] < 40.0)
    assert doc["counters"]["table_accepted"] > 20
    assert doc["counters"].get("bad_tag", 0) == 0 and doc["counters"].get("bad_unauthenticated", 0) == 0
    # the recording replays: apfd-replay reads it and finds the pair at the monitor's minimum
    out = tmp_path / "replay.json"
    res = subprocess.run([sys.executable, "-m", "apfd.replay.cli", str(two_daemons.record), "--json", str(out)],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    rep = json.loads(out.read_text())
    assert [v["sysid"] for v in rep["vehicles"]] == [1, 2]
    seen = float(re.search(r"closest seen ([\d.]+) m", summary).group(1))
    (rpair,) = rep["pairs"]
    assert rpair["min_horizontal_m"] == pytest.approx(seen, abs=1.0), summary


@pytest.mark.slow
def test_real_flight_log_exports_to_a_tlog_with_the_same_separations(two_daemons, tmp_path):
    """apfd-replay LOG --export tlog on a real daemon's log (the flight above): read back, the
    vehicle and the neighbour it reported give the separations its ticks recorded."""
    from apfd.replay import export, flights

    logs = two_daemons.flight_logs[1]
    (run,) = flights.group_logs(logs)
    (res,) = export.export([run], "tlog", str(tmp_path / "v1.tlog"))
    ticks = [r for p in logs for r in flightlog.read(p) if r.get("kind") == "tick"]
    airborne = [t for t in ticks if -t["own"]["down_m"] > tlog.AIRBORNE_REL_ALT_M]
    seen = [math.hypot(n["north_m"] - t["own"]["north_m"], n["east_m"] - t["own"]["east_m"])
            for t in airborne for n in t["neighbors"] if n["sender_id"] == 2]
    assert len(seen) > 50
    origin, tracks = tlog.build(tlog.read([res.path]))
    traffic = tlog.read_traffic([res.path], origin)
    assert sorted(traffic) == [(1, 2)]
    (pair,) = tlog.traffic_pairs(tracks, traffic, 10.0, tracks[1].t_s[0])
    assert pair.min_horizontal_m == pytest.approx(min(seen), abs=0.1)


def test_terminal_views_show_the_closest_pair_and_the_alarm():
    import io

    from rich.console import Console

    from apfd.monitor.terminal import plain_line, renderable

    snap = ((beacon(1, 1, 0, 0), 0.1), (beacon(2, 1, 9, 0), 0.2), (beacon(3, 1, 0, 50), 4.0))
    pic = picture(snap, ORIGIN, 10.0, separation_m=15.0, stale_s=3.0)
    line = plain_line(pic, 8.5)
    assert line.startswith("vehicles 3  closest 1-2 9.0 m  ALARM  min seen 8.5 m") and "3:4.0s(stale)" in line
    out = io.StringIO()
    Console(file=out, width=120, color_system=None).print(renderable(pic, 8.5, "key 1 on 127.255.255.255:47800"))
    text = out.getvalue()
    assert "ALARM 1-2 9.0 m < 15 m" in text and "ARMED IN_AIR GPS_OK" in text
    assert "1 - 2" in text and "1 - 3" not in text  # the stale vehicle is in no pair
