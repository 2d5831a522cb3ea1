"""The pure parts of what apfd tells the ground station: STATUSTEXT texts, severities, rate
limit and repeat collapsing (apfd.core.statustext); ADSB_VEHICLE fields, ICAO block and rate
(apfd.core.adsb)."""

from __future__ import annotations

import pytest

from apfd.core import adsb, statustext as st
from apfd.core.apf import Diagnostics, NeighborTerm
from apfd.core.beacon import Beacon
from apfd.core.state import NeighborState, OwnState
from apfd.core.supervisor import State

S = st.Severity


def test_every_state_has_a_severity_and_a_text_that_fits():
    for state in State:
        for event in ("pilot_override", "airborne_resume", "link_back"):
            m = st.state_change(state.value, event)
            assert m.text.startswith("apfd: ") and len(m.text) <= st.MAX_CHARS
            assert state.value in st.STATE_SEVERITY
    assert st.state_change("failsafe", "fault").severity is S.CRITICAL
    assert st.state_change("holding_no_gps", "gps_bad").text == "apfd: holding_no_gps (gps_bad)"
    assert st.state_change("holding_no_gps", "gps_bad").severity is S.WARNING
    assert st.state_change("yielded_to_pilot", "pilot_override").severity is S.NOTICE
    assert st.state_change("avoiding", "airborne").severity is S.INFO


def test_texts_are_cut_to_50_and_kept_ascii():
    m = st.failsafe("the loop stalled for 3.2 s while sending setpoints to the autopilot")
    assert len(m.text) == 50 and m.text.endswith("~") and m.severity is S.CRITICAL
    assert st.failsafe("é").text == "apfd: FAILSAFE, holding: ?"
    with pytest.raises(ValueError):
        st.Message(S.INFO, "no prefix")
    assert st.avoidance_start(65535, 123.4, -12.345).text == "apfd: avoiding 65535 at 123m closing -12.3m/s"
    # ADS-B traffic by its ICAO address; the longest text still fits
    m = st.avoidance_start(adsb.ADSB_ID_BASE + 0x4CA123, 999.4, -99.94)
    assert m.text == "apfd: avoiding ADSB4CA123 at 999m closing -99.9m/s" and len(m.text) == 50
    assert st.id_conflict(7).severity is S.ERROR
    assert st.mode_start("shadow").text == "apfd: shadow mode: computes, sends no commands"
    assert st.stopped(0).severity is S.NOTICE and st.stopped(1).severity is S.ERROR


def _nb(i, n, e, vn=0.0):
    return NeighborState(i, n, e, -10.0, vn, 0.0)


def test_manoeuvre_start_names_the_closest_gated_neighbour_and_the_end_waits():
    tr = st.ManoeuvreTracker(end_after_s=1.0)
    own = OwnState(0.0, 0.0, -10.0, 5.0, 0.0)
    far, near = _nb(4, 60.0, 0.0), _nb(9, 30.0, 40.0, -5.0)
    assert tr.update(0.0, own, [far, near], set()) == []
    (m,) = tr.update(0.1, own, [far, near], {4, 9})
    # 9 is 50 m away, 4 is 60 m: 9 is named; closing 10 m/s x cos(angle) = 10 * 30/50 = 6
    assert m.text == "apfd: avoiding 9 at 50m closing 6.0m/s" and m.severity is S.WARNING
    assert tr.update(0.2, own, [_nb(9, 20.0, 10.0)], {9}) == []  # same manoeuvre
    assert tr.update(0.3, own, [_nb(9, 25.0, 10.0)], set()) == []  # gate off for a tick: not over yet
    assert tr.update(0.5, own, [_nb(9, 25.0, 10.0)], {9}) == []
    assert tr.update(1.4, own, [_nb(9, 40.0, 10.0)], set()) == []
    (end,) = tr.update(1.5, own, [_nb(9, 40.0, 10.0)], set())
    assert end.text == "apfd: clear of 9, closest 22.4m" and end.severity is S.INFO


def test_outbox_rate_limit_priority_and_collapsed_repeats():
    box = st.Outbox(rate_per_s=2.0, burst=3, repeat_window_s=10.0, max_queue=4)
    info = [st.state_change(s, "x") for s in ("ready", "taking_off", "avoiding", "landing", "landed")]
    for m in info:
        box.offer(m, 0.0)
    box.offer(st.failsafe("watchdog"), 0.0)  # a full queue drops the least severe, not this
    assert box.dropped == 2
    sent = box.due(0.0)
    assert [m.severity for m in sent] == [S.CRITICAL, S.INFO, S.INFO]  # burst of 3, most severe first
    assert box.due(0.2) == [] and box.pending() == 1  # 0.4 tokens
    assert len(box.due(0.5)) == 1  # 2 per second
    # the same text again within the window: counted, not sent; then one "(+N)" line
    for k in range(5):
        box.offer(st.avoidance_start(3, 20.0, 2.0), 1.0 + k)
    assert [m.text for m in box.due(6.0)] == ["apfd: avoiding 3 at 20m closing 2.0m/s"]
    assert box.due(9.0) == [] and box.collapsed == 4
    (summary,) = box.due(11.0)
    assert summary.text == "apfd: avoiding 3 at 20m closing 2.0m/s (+4)" and summary.severity is S.WARNING
    box.offer(st.avoidance_start(3, 20.0, 2.0), 12.0)  # after the window: a new one
    assert len(box.due(12.0)) == 1
    # the same event with other numbers is a repeat too: the latest one is in the (+N) line
    box.offer(st.avoidance_start(3, 18.0, 2.5), 13.0)
    box.offer(st.avoidance_end(3, 9.0), 13.5)
    assert [m.text for m in box.due(14.0)] == ["apfd: clear of 3, closest 9.0m"]
    (again,) = box.due(22.5)
    assert again.text == "apfd: avoiding 3 at 18m closing 2.5m/s (+1)"


def test_outbox_never_exceeds_its_rate_under_a_flood():
    box = st.Outbox(rate_per_s=2.0, burst=4)
    sent = 0
    for k in range(6000):  # 60 s at 100 Hz, a new text every time
        t = k * 0.01
        box.offer(st.avoidance_start(k % 65536, float(k % 200), 1.0), t)
        sent += len(box.due(t))
    assert sent <= 4 + 2 * 60 and box.pending() <= box.max_queue


def test_adsb_fields_for_a_beacon():
    b = Beacon(42, 1, 7, 0, 39.4816, -0.3462, 40.25, (0.0, -3.0, 1.5), gps_error_m=1.0)
    f = adsb.beacon_adsb_fields(b, 0.4)
    assert f["ICAO_address"] == 0xF10000 + 42 and adsb.sender_of(f["ICAO_address"]) == 42
    assert f["callsign"] == "APFD42" and f["lat"] == 394816000 and f["lon"] == -3462000
    assert f["altitude"] == 40250 and f["altitude_type"] == adsb.ALTITUDE_GEOMETRIC
    assert f["heading"] == 27000 and f["hor_velocity"] == 300 and f["ver_velocity"] == -150  # west, sinking
    assert f["flags"] & adsb.FLAG_HEADING and f["emitter_type"] == adsb.EMITTER_UAV and f["tslc"] == 0
    slow = adsb.beacon_adsb_fields(Beacon(1, 1, 1, 0, 0.0, 0.0, 0.0, (0.1, 0.0, 0.0)), 300.0)
    assert not slow["flags"] & adsb.FLAG_HEADING and slow["tslc"] == 255
    assert len(adsb.callsign_of(65535)) == 9


def test_private_icao_block_is_recognised_and_nothing_else():
    assert adsb.is_apfd_icao(adsb.icao_of(0)) and adsb.is_apfd_icao(adsb.icao_of(65535))
    assert not adsb.is_apfd_icao(0xF0FFFF) and not adsb.is_apfd_icao(0xF20000)
    assert not adsb.is_apfd_icao(0x4CA123)  # a real (Irish) airliner
    with pytest.raises(ValueError):
        adsb.icao_of(65536)


def test_adsb_schedule_bounds_each_vehicle_and_the_total():
    sch = adsb.AdsbSchedule(per_vehicle_hz=1.0, total_hz=10.0)
    ids = list(range(1, 31))  # 30 neighbours
    per_id: dict[int, int] = {}
    total = 0
    for k in range(200):  # 20 s at 10 Hz
        for i in sch.due(k * 0.1, ids):
            per_id[i] = per_id.get(i, 0) + 1
            total += 1
    assert total <= 10 + 10 * 20  # the total rate (plus the first second's burst)
    assert max(per_id.values()) <= 21 and min(per_id.values()) >= 5  # everyone gets a turn
    few = adsb.AdsbSchedule(per_vehicle_hz=1.0, total_hz=10.0)
    sent = [len(few.due(k * 0.1, [1, 2])) for k in range(30)]
    assert sum(sent) == 6  # two neighbours, once a second each, over 3 s


# --- the shell's sender (apfd.shell.gcs), with a stand-in vehicle ---------------------------

class _Vehicle:
    def __init__(self, fail_texts: bool = False) -> None:
        self.telemetry = type("T", (), {"connected": True})()
        self.texts: list[tuple[int, str]] = []
        self.mavlink: list[tuple[str, dict]] = []
        self.fail_texts = fail_texts

    async def send_status_text(self, severity: int, text: str) -> None:
        if self.fail_texts:
            raise RuntimeError("link down")
        self.texts.append((severity, text))

    async def send_mavlink(self, message: str, fields: dict) -> None:
        self.mavlink.append((message, fields))


def _reporter(vehicle, **cfg):
    from apfd.config import GcsConfig
    from apfd.shell.gcs import GcsReporter

    clock = [0.0]
    return GcsReporter(vehicle, GcsConfig(**cfg), clock=lambda: clock[0]), clock


async def test_reporter_sends_texts_and_traffic_and_its_last_words():
    v = _Vehicle()
    rep, clock = _reporter(v)
    rep.state_change("taking_off", "start")
    rep.failsafe_reason = "hold failed"
    rep.state_change("failsafe", "fault")
    rep.state_change("stopped", "stop")  # said by close(), with the exit code
    own = OwnState(0.0, 0.0, -10.0, 3.0, 0.0)
    nb = NeighborState(5, 30.0, 0.0, -10.0, -3.0, 0.0)
    diag = Diagnostics(0.0, (0.0, 0.0), (0.0, 0.0), (NeighborTerm(5, 30.0, True, (0.0, 0.0), "gate"),))
    b = Beacon(5, 1, 1, 0, 39.4816, -0.3462, 40.0, (-3.0, 0.0, 0.0))
    rep.tick(0.0, own, [nb], diag, [(b, 0.2)])
    await rep.pump()
    assert v.texts == [(2, "apfd: FAILSAFE, holding: hold failed"), (4, "apfd: avoiding 5 at 30m closing 6.0m/s"),
                       (6, "apfd: taking_off (start)")]
    assert [(m, f["ICAO_address"], f["callsign"]) for m, f in v.mavlink] == [("ADSB_VEHICLE", 0xF10005, "APFD5")]
    clock[0] = 0.5
    await rep.pump()
    assert len(v.mavlink) == 1  # 1 Hz per neighbour
    v.telemetry.connected = False
    rep.state_change("link_lost", "link_lost")
    clock[0] = 1.2
    await rep.pump()
    assert len(v.texts) == 3 and len(v.mavlink) == 1  # nothing goes out without a link
    v.telemetry.connected = True
    await rep.close(0)
    assert v.texts[-2:] == [(4, "apfd: link_lost (link_lost)"), (5, "apfd: stopped (exit 0)")]
    assert rep.counters["statustext_sent"] == 5 and rep.counters["adsb_sent"] == 1


async def test_reporter_counts_failures_and_obeys_the_switches():
    v = _Vehicle(fail_texts=True)
    rep, _ = _reporter(v, adsb_out=False)
    rep.state_change("ready", "gps_ok")
    rep.tick(0.0, OwnState(0.0, 0.0, 0.0), [], Diagnostics(0.0, (0.0, 0.0), (0.0, 0.0)),
             [(Beacon(5, 1, 1, 0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)), 0.0)])
    await rep.pump()
    assert rep.counters["statustext_errors"] == 1 and v.mavlink == []
    shadow, _ = _reporter(_Vehicle())
    shadow.connected("shadow")
    shadow.connected("normal")
    await shadow.pump()
    assert shadow.vehicle.texts == [(5, "apfd: shadow mode: computes, sends no commands")]
    quiet, _ = _reporter(_Vehicle(), statustext=False)
    quiet.state_change("ready", "gps_ok")
    await quiet.pump()
    assert quiet.vehicle.texts == [] and quiet.outbox.pending() == 0
    bare, _ = _reporter(object())  # a vehicle without these methods (a test stand-in): no crash
    bare.state_change("ready", "gps_ok")
    await bare.pump()
