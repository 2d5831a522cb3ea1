"""The daemon end to end: real apfd process, real MAVSDK, fake ArduCopter over UDP loopback."""

import signal
import time

import pytest

from daemon_harness import beacon_listener, running_daemon, ticks

from apfd.core.beacon import Status
from apfd.sim.model import Mode



@pytest.mark.slow
def test_flies_the_mission_lands_and_exits_0(tmp_path):
    with running_daemon(tmp_path, {"mission": {"waypoints": [{"north": 40, "east": 0}]}}) as d:
        assert d.wait_exit(120) == 0, d.output()
        truth = d.ap.ctl.truth() if d.ap.proc.poll() is None else None
        states = d.states()
        recs = d.records()
    assert states[-3:] == ["avoiding", "landing", "landed"]
    sent = [t for t in ticks(recs) if t["sent"]]
    assert len(sent) > 50
    assert all(t["out"]["command"][0] >= 0 for t in sent)  # flew north, toward the waypoint
    assert truth is not None and truth["landed"] and abs(truth["north_m"] - 40) < 3


@pytest.mark.slow
def test_pilot_mode_change_stops_commanding_at_once_and_keeps_beaconing(tmp_path):
    with running_daemon(tmp_path) as d, beacon_listener(d.beacon_port) as collect:
        d.wait_state("avoiding", 40)
        d.wait_for(lambda: d.setpoints() > 20, 10, "setpoints flowing")
        d.ap.ctl.set_mode(Mode.LOITER)  # the pilot flips the mode switch
        d.wait_state("yielded_to_pilot", 5)
        time.sleep(1.0)  # MAVSDK notices within ~0.5 s and ends its stream
        before = d.setpoints()
        time.sleep(2.0)
        assert d.setpoints() == before, "setpoints still arriving after the pilot took over"
        beacons = collect(1.5)
        assert len(beacons) >= 4
        assert all(b.flags & Status.PILOT for b in beacons[-3:])
        assert d.ap.ctl.status()["mode"] == Mode.LOITER
        d.signal(signal.SIGTERM)
        assert d.wait_exit(20) == 0
        assert d.ap.ctl.status()["mode"] == Mode.LOITER  # the pilot's mode is never touched


@pytest.mark.slow
def test_sigterm_leaves_the_vehicle_holding_and_exits_0(tmp_path):
    with running_daemon(tmp_path) as d:
        d.wait_state("avoiding", 40)
        d.wait_for(lambda: d.setpoints() > 20, 10, "setpoints flowing")
        d.signal(signal.SIGTERM)
        assert d.wait_exit(20) == 0, d.output()
        status = d.ap.ctl.status()
        assert status["mode"] == Mode.BRAKE and status["armed"]
        before = d.setpoints()
        time.sleep(1.0)
        assert d.setpoints() == before  # nothing streams once we are gone
        recs = d.records()
    assert recs[-1]["kind"] == "stop" and recs[-1]["exit_code"] == 0


@pytest.mark.slow
def test_autopilot_silence_is_reported_and_commanding_stops(tmp_path):
    with running_daemon(tmp_path) as d:
        d.wait_state("avoiding", 40)
        d.wait_for(lambda: d.setpoints() > 20, 10, "setpoints flowing")
        before = d.setpoints()
        d.ap.ctl.link_silence(6.0)
        d.wait_state("link_lost", 6)
        d.wait_state("holding", 15)  # the link returns: hold, do not resume (default)
        d.wait_for(lambda: d.ap.ctl.status()["mode"] == Mode.BRAKE, 5, "BRAKE after the link returned")
        # No setpoint reached the vehicle after the silence: the stream was ended, not resumed.
        assert d.setpoints() - before <= 3  # at most the ones in flight when the silence began
        time.sleep(1.0)
        assert d.setpoints() - before <= 3
        recs = d.records()
    lost = [r for r in recs if r.get("kind") == "tick" and r["state"] in ("link_lost", "holding")]
    assert not any(t["sent"] for t in lost)


# --- modes for the field -------------------------------------------------------------------

@pytest.mark.slow
def test_shadow_computes_and_logs_every_command_and_sends_none(tmp_path):
    from daemon_harness import Pilot

    with running_daemon(tmp_path, {"mission": {"altitude_m": 5}}, extra_args=["--shadow"]) as d:
        d.wait_state("ready", 30)
        pilot = Pilot(d.ap)  # the pilot flies: apfd only watches
        try:
            pilot.takeoff(5.0)
        finally:
            pilot.close()
        d.wait_state("avoiding", 30)
        d.wait_for(lambda: len([t for t in ticks(d.records()) if t["state"] == "avoiding"]) > 30, 10,
                   "shadow ticks")
        status = d.ap.ctl.status()
        d.signal(signal.SIGTERM)
        assert d.wait_exit(20) == 0
        recs = d.records()
    assert status["counters"]["setpoints"] == 0
    shadow = [t for t in ticks(recs) if t["state"] == "avoiding"]
    assert not any(t["sent"] for t in shadow)
    # The commands it would have sent: toward the waypoint 150 m north.
    assert all(t["out"]["command"][0] > 1.0 for t in shadow[5:])
    assert recs[0]["mode"] == "shadow" and recs[-1]["counters"]["commands_sent"] == 0


@pytest.mark.slow
def test_passive_only_beacons_never_arms_or_commands(tmp_path):
    with running_daemon(tmp_path, {}, extra_args=["--passive"]) as d, beacon_listener(d.beacon_port) as collect:
        d.wait_state("passive", 30)
        beacons = collect(3.0)
        status = d.ap.ctl.status()
        d.signal(signal.SIGTERM)
        assert d.wait_exit(20) == 0
        recs = d.records()
    assert len(beacons) >= 10 and {b.sender_id for b in beacons} == {1}  # 5 Hz
    assert not status["armed"] and status["mode_name"] == "STABILIZE"
    assert status["counters"]["setpoints"] == 0
    assert not ticks(recs) and [r["state"] for r in recs if r.get("kind") == "state"] == ["passive", "stopped"]
