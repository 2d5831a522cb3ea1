"""Every failsafe's wiring, triggered by fault injection in the fake autopilot or on the network,
on the full stack: a real apfd process, real MAVSDK, the fake ArduCopter over UDP loopback.

*When* each failsafe fires and what follows is decided in the pure core and unit-tested in
milliseconds: tests/test_observe.py (apfd.core.observe with the table), test_supervisor.py (the
table), test_liveness.py (the watchdog on a fake clock). Here: that the decisions reach the
vehicle. docs/safety.md lists each trigger, the action, and the tests that prove it. Waits are
bounded; wall-clock bounds only where the behaviour needs one (the watchdog), and generously.
"""

from __future__ import annotations

import math
import signal
import time

import pytest

from daemon_harness import report_metric, running_daemon, states_of, ticks

from apfd.core.supervisor import Event, State, next_state
from apfd.sim.model import Mode

FAST = {"mission": {"altitude_m": 5}}  # a short climb: the failsafes happen in the air


def cfg(*parts: dict) -> dict:
    from daemon_harness import deep_merge

    out: dict = {}
    for p in (FAST, *parts):
        out = deep_merge(out, p)
    return out


def flying(d, setpoints: int = 10) -> None:
    d.wait_state("avoiding", 45)
    d.wait_for(lambda: d.setpoints() > setpoints, 10, "setpoints flowing")


def span(records: list[dict], start: str, end: str | None = None, last: bool = False) -> list[dict]:
    """Ticks logged after the (first, or last) entry into state ``start`` and before the next
    entry into ``end``, in log order (a tick is written after the state change it saw)."""
    marks = [i for i, r in enumerate(records) if r.get("kind") == "state" and r["state"] == start]
    assert marks, f"never in state {start}"
    out = []
    for r in records[marks[-1 if last else 0] + 1:]:
        if r.get("kind") == "state" and r["state"] == end:
            break
        if r.get("kind") == "tick":
            out.append(r)
    return out


def sent_in(ticks_: list[dict]) -> list[dict]:
    return [t for t in ticks_ if t["sent"]]


def state_time(records: list[dict], state: str, last: bool = False) -> float:
    times = [r["t_s"] for r in records if r.get("kind") == "state" and r["state"] == state]
    return times[-1 if last else 0]


# --- the table's failsafe rows (pure) ---------------------------------------------------

def test_failsafe_rows_of_the_table():
    off = {"land_at_end": True, "resume_after_link_loss": False, "resume_after_pilot": False,
           "resume_after_gps": False}
    assert next_state(State.AVOIDING, Event.GPS_BAD, off) is State.GPS_HOLD
    assert next_state(State.LINK_LOST, Event.PILOT_OVERRIDE, off) is State.PILOT
    assert next_state(State.LINK_LOST, Event.LANDED, off) is State.LANDED
    assert next_state(State.READY, Event.AIRBORNE_PILOT, off) is State.PILOT
    assert next_state(State.READY, Event.LINK_LOST, off) is State.WAITING_GPS  # on the ground
    assert next_state(State.FAILSAFE, Event.PILOT_OVERRIDE, off) is State.PILOT
    assert next_state(State.TAKING_OFF, Event.LANDED, off) is None  # before the climb
    for s in (State.HOLDING, State.GPS_HOLD, State.FAILSAFE, State.LANDING, State.PILOT, State.LINK_LOST):
        assert next_state(s, Event.START, off) is None  # never a second takeoff


# --- link -------------------------------------------------------------------------------

@pytest.mark.slow
def test_link_loss_resumes_the_mission_when_configured(tmp_path):
    """The default (hold on return) is test_daemon.py::test_autopilot_silence_is_reported_and_commanding_stops."""
    with running_daemon(tmp_path, cfg({"safety": {"resume_after_link_loss": True}})) as d:
        flying(d)
        d.ap.ctl.link_silence(4.0)
        d.wait_state("link_lost", 6)
        d.wait_for(lambda: d.states()[-1] == "avoiding" and "link_lost" in d.states(), 15, "resumed")
        before = d.setpoints()
        d.wait_for(lambda: d.setpoints() > before + 10, 10, "setpoints again after the link returned")
        assert d.ap.ctl.status()["mode"] == Mode.GUIDED
        recs = d.records()
    assert not sent_in(span(recs, "link_lost", "avoiding"))  # nothing commanded while the link was gone
    assert sent_in(span(recs, "avoiding", last=True))
    assert "holding" not in states_of(recs)


# --- GPS --------------------------------------------------------------------------------

@pytest.mark.slow
def test_gps_loss_holds_and_stays_holding_when_the_fix_returns(tmp_path):
    with running_daemon(tmp_path, cfg()) as d:
        flying(d)
        d.ap.ctl.gps_loss(4.0)
        d.wait_state("holding_no_gps", 5)
        time.sleep(0.5)
        frozen = d.setpoints()
        # The fix returns after 4 s; good for 3 s more, the GPS hold becomes a plain hold.
        d.wait_state("holding", 15)
        d.wait_for(lambda: d.ap.ctl.status()["mode"] == Mode.BRAKE, 5, "BRAKE once the GPS is back")
        time.sleep(1.0)
        assert d.setpoints() == frozen, "setpoints after the GPS hold began"
        status = d.ap.ctl.status()
        recs = d.records()
    assert status["armed"] and not status["landed"]
    assert states_of(recs)[-2:] == ["holding_no_gps", "holding"]
    assert not sent_in(span(recs, "holding_no_gps"))


@pytest.mark.slow
def test_gps_degraded_holds_then_resumes_when_configured(tmp_path):
    with running_daemon(tmp_path, cfg({"safety": {"resume_after_gps": True}})) as d:
        flying(d)
        d.ap.ctl.gps_degrade(15.0)  # GPS_RAW_INT h_acc 15 m > max_gps_error_m (10 m)
        d.wait_state("holding_no_gps", 5)
        d.wait_for(lambda: d.ap.ctl.status()["mode"] == Mode.BRAKE, 5, "BRAKE (position still usable)")
        frozen = d.setpoints()
        time.sleep(1.0)
        assert d.setpoints() == frozen
        d.ap.ctl.gps_degrade(0.0)
        d.wait_for(lambda: d.states()[-1] == "avoiding" and "holding_no_gps" in d.states(), 10,
                   "resumed after the GPS recovered")
        d.wait_for(lambda: d.setpoints() > frozen + 10, 10, "setpoints again")
        recs = d.records()
    hold_at = state_time(recs, "holding_no_gps")
    resumed_at = state_time(recs, "avoiding", last=True)
    assert resumed_at - hold_at >= 3.0  # good for GPS_RECOVER_S before resuming
    assert not sent_in(span(recs, "holding_no_gps", "avoiding"))


# --- pilot ------------------------------------------------------------------------------

@pytest.mark.slow
def test_pilot_hands_back_guided_and_we_resume_when_configured(tmp_path):
    """The override itself: test_daemon.py::test_pilot_mode_change_stops_commanding_at_once_and_keeps_beaconing;
    staying yielded by default: test_observe.py::test_pilot_hands_back_guided_resumes_only_when_configured."""
    with running_daemon(tmp_path, cfg({"safety": {"resume_after_pilot": True}})) as d:
        flying(d)
        d.ap.ctl.set_mode(Mode.LOITER)
        d.wait_state("yielded_to_pilot", 5)
        time.sleep(1.0)
        d.ap.ctl.set_mode(Mode.GUIDED)  # the pilot hands back
        before = d.setpoints()
        d.wait_for(lambda: d.states()[-1] == "avoiding", 8, "taken back")
        d.wait_for(lambda: d.setpoints() > before + 10, 10, "setpoints again")
        recs = d.records()
    held = span(recs, "yielded_to_pilot", "avoiding")
    assert held and not sent_in(held)


# --- the loop stalls: the thread watchdog -------------------------------------------------

@pytest.mark.slow
def test_loop_stall_watchdog_stops_the_stream_and_the_vehicle_holds(tmp_path):
    with running_daemon(tmp_path, cfg(), env={"APFD_TEST_STALL_SIGNAL": "1"}) as d:
        flying(d, 20)
        samples: list[tuple[float, int]] = []
        d.signal(signal.SIGUSR1)  # the loop blocks for 3 s in its next tick
        end = time.monotonic() + 3.5
        while time.monotonic() < end:
            samples.append((time.time(), d.setpoints()))
            time.sleep(0.02)
        d.wait_state("failsafe", 5)
        d.wait_for(lambda: d.ap.ctl.status()["mode"] == Mode.BRAKE, 5, "BRAKE after the stall")
        frozen = d.setpoints()
        time.sleep(1.0)
        assert d.setpoints() == frozen
        recs = d.records()
    stall = next(r for r in recs if r.get("kind") == "test_stall")
    dog = next(r for r in recs if r.get("kind") == "watchdog")
    last_change = max(t for (t, n), (_, prev) in zip(samples[1:], samples) if n != prev)
    during = [n for t, n in samples if t >= stall["wall_time_s"]]
    stop_s = last_change - stall["wall_time_s"]
    report_metric("watchdog", {"stream_stopped_after_s": stop_s, "silence_at_fire_s": dog["silence_s"],
                               "setpoints_during_stall": during[-1] - during[0] if during else 0})
    # MAVSDK kept re-sending the last setpoint from its own thread while the loop was
    # stuck (the hazard), until the watchdog ended it: well before the 3 s stall ended.
    # The decision's exact bound (fires past 0.95 s, at most 1 s after the last feed) is
    # test_liveness.py's, on a fake clock; here only generous wall-clock bounds, since this
    # VM stalls threads too (up to ~0.2 s).
    assert during and during[-1] > during[0]
    assert 0.0 < stop_s <= 2.5, f"stream stopped {stop_s:.2f} s after the stall began"
    assert 0.9 < dog["silence_s"] <= 2.0


# --- a close neighbour goes silent -----------------------------------------------------

def _distance_to(t: dict, sender: int) -> float:
    n = next((n for n in t["neighbors"] if n["sender_id"] == sender), None)
    return math.inf if n is None else math.hypot(n["north_m"] - t["own"]["north_m"], n["east_m"] - t["own"]["east_m"])


@pytest.mark.slow
def test_close_neighbour_killed_makes_the_safe_preset_slow_down_beyond_the_table_timeout(tmp_path):
    from fakeap_fixtures import free_udp_port

    port = free_udp_port()
    # B hovers near A's route, 80 m ahead; A flies north toward it with the safe preset.
    hover = cfg({"mission": {"waypoints": [], "land_at_end": False}})
    flyer = cfg({"apf": {"preset": "safe"}, "mission": {"waypoints": [{"north": 150, "east": 0}]}})
    b_args = ["--start-north", "80", "--start-east", "10"]
    with running_daemon(tmp_path, hover, ap_args=b_args, vehicle_id=2, beacon_port=port) as b, \
            running_daemon(tmp_path, flyer, vehicle_id=1, beacon_port=port) as a:
        b.wait_state("avoiding", 45)
        a.wait_state("avoiding", 45)
        a.wait_for(lambda: [t for t in ticks(a.records()) if t["sent"] and _distance_to(t, 2) < 58], 20,
                   "A closing on B, B heard")
        killed = b.kill()  # its beacons stop; its vehicle holds where it is
        time.sleep(9.0)
        truth = a.ap.ctl.truth()
        recs = a.records()
    start = next(r for r in recs if r.get("kind") == "start")
    to_wall = start["wall_time_s"] - start["t_s"]
    after = [t for t in ticks(recs) if t["state"] == "avoiding" and killed + 1.5 < t["t_s"] + to_wall < killed + 9]
    assert len(after) > 50, "too few ticks after the kill"
    before = [math.hypot(*t["out"]["command"][:2]) for t in ticks(recs) if t["sent"] and t["t_s"] + to_wall < killed]
    assert max(before) > 6.0  # it was flying fast
    assert all(t["out"]["diag"]["caution"] for t in after)
    # The caution's speed cap, once the (rate-limited) slow-down is done.
    settled = [math.hypot(*t["out"]["command"][:2]) for t in after if t["t_s"] + to_wall > killed + 5.0]
    assert settled and max(settled) <= 2.0 + 1e-6, f"commanded {max(settled):.2f} m/s near a silent neighbour"
    # Past the table's 3 s timeout the silent neighbour is still in mind (else the caution would end).
    late = [t for t in after if t["t_s"] + to_wall > killed + 4.5]
    assert late and all(2 in t.get("silent", []) for t in late)
    assert math.hypot(truth["vn_m_s"], truth["ve_m_s"]) < 2.5
    assert any(r.get("kind") == "neighbor_silent" and r["id"] == 2 for r in recs)


# --- the autopilot reboots in flight -----------------------------------------------------

@pytest.mark.slow
def test_autopilot_reboot_in_flight_rerequests_streams_and_holds(tmp_path):
    with running_daemon(tmp_path, cfg()) as d:
        flying(d)
        rebooted = time.monotonic()
        d.ap.ctl.reboot()  # 2 s silent, then every stream off, BRAKE, still armed and flying
        d.wait_state("link_lost", 4)
        d.wait_state("holding", 15)
        d.wait_for(lambda: d.ap.ctl.status()["streams"], 5, "streams requested again")
        frozen = d.setpoints()
        time.sleep(1.0)
        status = d.ap.ctl.status()
        assert d.setpoints() == frozen
        recs = d.records()
    assert status["mode"] == Mode.BRAKE and status["armed"] and not status["landed"]
    assert "GLOBAL_POSITION_INT" in status["streams"]
    after = states_of(recs)[states_of(recs).index("avoiding"):]
    assert "yielded_to_pilot" not in after  # BRAKE after the reboot is not a pilot
    lost_at = state_time(recs, "link_lost")
    assert [r for r in recs if r.get("kind") == "streams" and r["t_s"] > lost_at - 1.0
            and r["reason"] in ("stale", "reconnect")]
    assert time.monotonic() - rebooted < 30
    assert not sent_in(span(recs, "link_lost"))
