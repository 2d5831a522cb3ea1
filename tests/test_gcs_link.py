"""What the pilot's ground station receives from apfd through the autopilot: a real daemon, real
MAVSDK, the fake ArduCopter routing the companion's messages to a GCS link as ArduPilot does,
and a GCS (pymavlink) listening there. One flight: take off, a beacon neighbour flies at us
(avoidance manoeuvre), it goes silent (manoeuvre over), the loop stalls (failsafe), SIGTERM."""

from __future__ import annotations

import math
import signal
import threading
import time

import pytest
from daemon_harness import HOME, running_daemon, ticks
from gcs_listener import Gcs

from apfd.core import adsb
from apfd.core import beacon as bc
from apfd.core.beacon import Status
from apfd.core.geo import GeoOrigin

ORIGIN = GeoOrigin(*map(float, HOME.split(",")[:3]))
NEIGHBOR = 7


class Intruder:
    """Beacons of vehicle 7, flying south at 4 m/s from 70 m north of home at 10 m, head-on."""

    def __init__(self, d) -> None:
        self.d = d
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.positions: list[tuple[float, float]] = []

    def _run(self) -> None:
        t0 = time.monotonic()
        seq = 0
        while not self._stop.is_set():
            t = time.monotonic() - t0
            seq += 1
            north = 70.0 - 4.0 * t
            lat, lon, alt = ORIGIN.to_geodetic(north, 0.0, -10.0)
            b = bc.Beacon(NEIGHBOR, 1, seq, int(time.time() * 1e6), lat, lon, alt, (-4.0, 0.0, 0.0),
                          Status.ARMED | Status.IN_AIR | Status.GPS_OK, 1.0)
            self.positions.append((lat, lon))
            self.d.inject([bc.encode(b, None)])
            self._stop.wait(0.2)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)


@pytest.mark.slow
def test_the_ground_station_sees_states_manoeuvres_failsafe_traffic_and_stop(tmp_path):
    overrides = {"mission": {"waypoints": [{"north": 300, "east": 0}]}}
    with running_daemon(tmp_path, overrides, ap_args=["--gcs-port", "0", "--echo-adsb"],
                        env={"APFD_TEST_STALL_SIGNAL": "1"}) as d:
        gcs = Gcs(d.ap.ready["gcs_port"])
        intruder = Intruder(d)
        try:
            d.wait_state("avoiding", 60)
            gcs.wait_text("apfd: avoiding (airborne)", 10)
            intruder.start()
            start = gcs.wait_text(f"apfd: avoiding {NEIGHBOR} at ", 30)
            t_start = time.monotonic()
            time.sleep(3.0)  # traffic flows meanwhile
            intruder.stop()  # silent: expires from the table, the manoeuvre ends
            end = gcs.wait_text(f"apfd: clear of {NEIGHBOR}, closest ", 15)
            d.signal(signal.SIGUSR1)  # the test hook blocks the loop for 3 s: the watchdog fires
            failsafe = gcs.wait_text("apfd: FAILSAFE, holding: loop stall", 15)
            d.signal(signal.SIGTERM)
            d.wait_exit(30)
            stopped = gcs.wait_text("apfd: stopped (exit ", 5)
            routing = d.ap.ctl.status()["counters"] if d.ap.proc.poll() is None else None
        finally:
            intruder.stop()
            gcs.close()
        records = d.records()

    texts = gcs.apfd_texts()
    assert all(len(t) <= 50 for _, t in texts), texts
    assert texts[:3] == [(6, "apfd: waiting_for_gps (connected)"), (6, "apfd: ready (gps_ok)"),
                         (6, "apfd: taking_off (start)")], texts
    assert start[0] == 4 and end[0] == 6 and failsafe[0] == 2 and stopped[0] in (5, 3)  # MAV_SEVERITY
    closing = float(start[1].split("closing ")[1].rstrip("m/s"))
    assert closing > 3.0  # we fly north, it flies south at 4 m/s
    # The ground station saw the neighbour as traffic: apfd's ICAO block, callsign, position.
    # (From apfd's MAVSDK, 255/190; the fake's own re-sent copies come from the autopilot, 1/1.)
    ads = [(t, m) for t, m in gcs.msgs if m.get_type() == "ADSB_VEHICLE" and m.get_srcSystem() == 255]
    assert ads and {m.ICAO_address for _, m in ads} == {adsb.icao_of(NEIGHBOR)}
    assert {m.callsign for _, m in ads} == {f"APFD{NEIGHBOR}"}
    for _, m in ads:  # where the intruder was (its beacons are 5 Hz apart: 0.8 m)
        n, e, _ = ORIGIN.to_ned(m.lat * 1e-7, m.lon * 1e-7, m.altitude * 1e-3)
        assert min(math.hypot(n - pn, e - pe) for pn, pe in
                   (ORIGIN.to_ned(a, b, 40.0)[:2] for a, b in intruder.positions)) < 0.5
        assert m.altitude == 40000
    assert all(m.heading == 18000 and m.hor_velocity == 400 and m.flags & adsb.FLAG_HEADING for _, m in ads)
    # bounded rate: one neighbour at 1 Hz (the first one may come at once)
    span = ads[-1][0] - ads[0][0]
    assert len(ads) <= span * 1.0 + 2, (len(ads), span)
    # apfd never took its own traffic, routed back by the autopilot (--echo-adsb), for an intruder
    assert not any(n["sender_id"] >= adsb.ADSB_ID_BASE for t in ticks(records) for n in t["neighbors"])
    stop = [r for r in records if r.get("kind") == "stop"][-1]
    assert stop["counters"]["adsb_own_dropped"] > 0  # it did come back, and was dropped
    assert stop["counters"]["statustext_sent"] >= len(texts) - 1


@pytest.mark.slow
def test_fake_routes_like_ardupilot(tmp_path):
    """As measured on ArduCopter SITL (notes/ardupilot-routing.md): the companion's untargeted
    messages reach the GCS link unchanged, with the companion's ids, once the GCS has spoken;
    the companion does not get its own ADSB_VEHICLE back."""
    from fakeap_fixtures import running_fakeap
    from pymavlink import mavutil

    from apfd.sim.stack import free_udp_port

    companion_port = free_udp_port()
    with running_fakeap(["--gcs-port", "0"], gcs_port=companion_port) as ap:
        host, port = ap.ready["mavlink"]
        comp = mavutil.mavlink_connection(f"udpin:127.0.0.1:{companion_port}", source_system=1,
                                          source_component=191, dialect="ardupilotmega")
        comp_out = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=1, source_component=191,
                                              dialect="ardupilotmega")
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.ready['gcs_port']}", source_system=250,
                                         source_component=190, dialect="ardupilotmega")
        try:
            def drain(conn, seconds):
                got, end = [], time.monotonic() + seconds
                while time.monotonic() < end:
                    m = conn.recv_match(blocking=True, timeout=0.1)
                    if m is not None:
                        got.append(m)
                return got

            comp_out.mav.statustext_send(6, b"apfd: before the GCS spoke")
            time.sleep(0.3)
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            time.sleep(0.3)
            comp_out.mav.statustext_send(6, b"apfd: after")
            fields = adsb.beacon_adsb_fields(bc.Beacon(2, 1, 1, 0, 39.0, -0.3, 40.0, (1.0, 0.0, 0.0)), 0.0)
            comp_out.mav.adsb_vehicle_send(*[fields[k].encode() if k == "callsign" else fields[k] for k in (
                "ICAO_address", "lat", "lon", "altitude_type", "altitude", "heading", "hor_velocity",
                "ver_velocity", "callsign", "emitter_type", "tslc", "flags", "squawk")])
            at_gcs = drain(gcs, 1.0)
            at_comp = drain(comp, 0.5)
        finally:
            for c in (comp, comp_out, gcs):
                c.close()
    texts = [(m.get_srcSystem(), m.get_srcComponent(), m.text) for m in at_gcs if m.get_type() == "STATUSTEXT"]
    assert (1, 191, "apfd: after") in texts and all(t[2] != "apfd: before the GCS spoke" for t in texts)
    routed = [m for m in at_gcs if m.get_type() == "ADSB_VEHICLE"]
    assert len(routed) == 1 and routed[0].ICAO_address == adsb.icao_of(2) and routed[0].get_srcComponent() == 191
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 for m in at_gcs)  # its own telemetry too
    assert not any(m.get_type() == "ADSB_VEHICLE" for m in at_comp)
