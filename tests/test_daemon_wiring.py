"""The daemon's shell, in this process against a scripted vehicle (tests/inprocess.py).

Each test here proves one piece of wiring (issue 12 §4's defects among them) in a few
seconds, without MAVSDK or the fake autopilot.
"""

from __future__ import annotations

import asyncio
import os
import signal

import pytest
from inprocess import daemon_running, wait_until

from apfd.core import supervisor
from apfd.core.supervisor import Event, State
from apfd.shell import daemon as daemon_module
from apfd.shell.daemon import EXIT_FAILED, EXIT_OK

# The async tests run the daemon's real-time 10 Hz loop (one to three seconds each): slow.


def _states(records: list[dict]) -> list[str]:
    return [r["state"] for r in records if r.get("kind") == "state"]


@pytest.mark.slow
async def test_happy_start_takes_off_and_streams(tmp_path):
    async with daemon_running(tmp_path) as run:
        await run.wait_state("avoiding")
        await wait_until(lambda: run.vehicle.setpoints > 5, 5, "setpoints")
    assert run.vehicle.calls[:5] == ["connect", "request_streams", "arm", "takeoff", "start_offboard"]
    assert await run.exit_code() == EXIT_OK


@pytest.mark.slow
async def test_landed_while_avoiding_releases_the_stream_and_no_brake_at_shutdown(tmp_path):
    """Disarmed on the ground in GUIDED while we command it: stop streaming at once; the
    shutdown must not send BRAKE to a vehicle on the ground (it is not ours to hold)."""
    async with daemon_running(tmp_path, {"mission": {"exit_after_landing": False}}) as run:
        await run.wait_state("avoiding")
        await wait_until(lambda: run.vehicle.setpoints > 5, 5, "setpoints")
        tel = run.vehicle.telemetry
        tel.in_air, tel.armed = False, False  # mode stays OFFBOARD (GUIDED)
        await run.wait_state("landed")
        calls_at_landing = len(run.vehicle.calls)
        assert "release" in run.vehicle.calls, "the setpoint stream was left running"
        sent = run.vehicle.setpoints
        await asyncio.sleep(0.5)  # five more ticks
    assert run.vehicle.setpoints == sent
    assert "hold" not in run.vehicle.calls[calls_at_landing:], "BRAKE sent at shutdown to a landed vehicle"
    assert run.daemon.watchdog.armed is False


@pytest.mark.slow
async def test_a_signal_goes_through_the_table(tmp_path, monkeypatch):
    # Without a STOP row for AVOIDING, a signal there changes no state (the daemon still ends).
    monkeypatch.delitem(supervisor.TRANSITIONS, (State.AVOIDING, Event.STOP))
    async with daemon_running(tmp_path) as run:
        await run.wait_state("avoiding")
        run.daemon._on_signal(signal.SIGTERM)
        assert await run.exit_code() == EXIT_OK
    assert "stopped" not in _states(run.records())


@pytest.mark.slow
async def test_a_second_signal_is_not_a_second_transition(tmp_path):
    async with daemon_running(tmp_path) as run:
        await run.wait_state("avoiding")
        run.daemon._on_signal(signal.SIGTERM)
        run.daemon._on_signal(signal.SIGINT)
        await run.exit_code()
    states = _states(run.records())
    assert states.count("stopped") == 1
    stop = [r for r in run.records() if r.get("kind") == "state" and r["state"] == "stopped"][0]
    assert stop["previous"] == "avoiding" and stop["event"] == "stop"
    assert run.vehicle.calls[-2:] == ["hold", "close"]  # we were commanding: hold at shutdown


@pytest.mark.slow
async def test_tick_record_mode_and_geo_are_the_ticks_inputs(tmp_path):
    """The record's mode and position are those the tick computed with, not what arrived
    while the command was being sent."""
    async with daemon_running(tmp_path) as run:
        await run.wait_state("avoiding")
        tel = run.vehicle.telemetry

        def telemetry_moves_on() -> None:  # new telemetry arrives while the command is sent
            tel.lat_deg += 1e-5
            tel.flight_mode = "POSCTL"
            asyncio.get_running_loop().call_later(0.02, setattr, tel, "flight_mode", "OFFBOARD")

        await wait_until(lambda: run.vehicle.setpoints > 3, 5, "setpoints")
        run.vehicle.on_send_velocity = telemetry_moves_on
        await wait_until(lambda: run.vehicle.setpoints > 10, 5, "setpoints")
        run.vehicle.on_send_velocity = None
    origin = next(r for r in run.records() if r.get("kind") == "origin")
    from apfd.core.geo import GeoOrigin

    geo = GeoOrigin(origin["lat_deg"], origin["lon_deg"], origin["alt_m"])
    sent = [t for t in run.records() if t.get("kind") == "tick" and t["sent"]]
    assert len(sent) > 8
    for t in sent:
        assert t["mode"] == "OFFBOARD"
        n, e, _ = geo.to_ned(*t["geo"])
        assert abs(n - t["own"]["north_m"]) < 1e-6 and abs(e - t["own"]["east_m"]) < 1e-6, t["geo"]


@pytest.mark.slow
async def test_autopilot_reboot_on_the_ground_mid_mission_is_a_failure(tmp_path):
    """A reboot while we fly the mission, back disarmed on the ground: not "mission complete";
    the exit code is non-zero so that systemd's Restart=on-failure sees it."""
    async with daemon_running(tmp_path) as run:
        await run.wait_state("avoiding")
        v = run.vehicle
        v.link_up = False  # the reboot: silence
        v.telemetry.connected = False
        await run.wait_state("link_lost")
        tel = v.telemetry
        tel.armed, tel.in_air, tel.flight_mode = False, False, "STABILIZE"
        tel.connected = True
        v.link_up = True
        await run.wait_state("landed")
        code = await run.exit_code()
    assert code == EXIT_FAILED
    stop = [r for r in run.records() if r.get("kind") == "stop"][-1]
    assert stop["exit_code"] == EXIT_FAILED
    # systemd restarts it (Restart=on-failure): the restarted daemon finds the interrupted
    # mission on record and does not take off by itself after that unexplained landing.
    async with daemon_running(tmp_path) as again:
        await again.wait_state("ready")
        await asyncio.sleep(1.5)  # several start decisions' worth of ticks
        assert "arm" not in again.vehicle.calls and again.daemon.state is State.READY


@pytest.mark.slow
async def test_mission_flown_and_landed_exits_zero(tmp_path):
    async with daemon_running(tmp_path, {"mission": {"waypoints": []}}) as run:
        await run.wait_state("landing")
        tel = run.vehicle.telemetry
        tel.in_air, tel.armed = False, False
        code = await run.exit_code()
    assert code == EXIT_OK and "land" in run.vehicle.calls


@pytest.mark.slow
async def test_notify_failures_are_counted_in_the_stop_record(tmp_path, monkeypatch):
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "no-such-socket"))
    async with daemon_running(tmp_path) as run:
        await run.wait_state("avoiding")
    stop = [r for r in run.records() if r.get("kind") == "stop"][-1]
    assert stop["counters"]["notify_failed"] >= 4  # connecting, waiting, ready, ... each a STATUS=
    assert stop["counters"]["notify_sent"] == 0


@pytest.mark.slow
async def test_failed_flight_log_fsyncs_are_counted_in_the_stop_record(tmp_path, monkeypatch):
    real_fsync = os.fsync

    def failing_fsync(fd: int) -> None:
        raise OSError(5, "Input/output error")

    async with daemon_running(tmp_path, {"log": {"fsync_interval_s": 0.1}}) as run:
        await run.wait_state("avoiding")
        monkeypatch.setattr(os, "fsync", failing_fsync)
        await wait_until(lambda: run.daemon.flight_log.sync_failures > 2, 5, "failed fsyncs")
        monkeypatch.setattr(os, "fsync", real_fsync)
    stop = [r for r in run.records() if r.get("kind") == "stop"][-1]
    assert stop["counters"]["log_fsync_failed"] > 2


def test_progress_is_written_atomically_and_synced(tmp_path, monkeypatch):
    """The progress file goes through the same fsync'd atomic write as the epoch file: a power
    cut leaves the old file or the new one, never a torn one."""
    from inprocess import make_config

    from apfd.core.apf import Target
    from apfd.core.mission import Mission, Progress

    d = daemon_module.Daemon(make_config(tmp_path))
    d.progress_file = tmp_path / ".progress-1.json"
    d.plan = Mission((Target(10.0, 0.0, -10.0), Target(20.0, 0.0, -10.0)))
    synced: list[int] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    d.progress = Progress(1)
    d._save_progress()
    d._progress_writer.shutdown(wait=True)  # written off the loop, on the writer thread
    assert len(synced) >= 2  # the file, then its directory
    assert d._load_progress() == Progress(1)
    assert not list(tmp_path.glob("*.tmp"))
    d.progress_file.write_text('{"waypoints": [[10.0, 0.0, -10.0], [20.0')  # what a torn write left
    assert d._load_progress() == Progress()


@pytest.mark.parametrize("key", ["land_at_end", "resume_after_link_loss", "resume_after_pilot", "resume_after_gps"])
def test_the_daemon_has_every_switch_the_table_names(tmp_path, key):
    from inprocess import make_config

    d = daemon_module.Daemon(make_config(tmp_path))
    assert set(d.switches) == supervisor.SWITCHES and key in d.switches


async def test_the_gcs_task_ends_when_cancelled_as_a_send_completes():
    """Python 3.11's asyncio.wait_for loses a cancellation that arrives while the awaited call
    completes; the GCS sender task then never ended and the daemon hung at shutdown (seen here
    about once in twelve runs). Provoked deterministically: the send itself cancels the task."""
    from types import SimpleNamespace

    from apfd.config import GcsConfig
    from apfd.core import statustext
    from apfd.shell.gcs import GcsReporter

    class CancellingVehicle:
        telemetry = SimpleNamespace(connected=True)

        async def send_status_text(self, severity: int, text: str) -> None:
            task.cancel()  # the daemon's shutdown, at the moment the send finishes

    reporter = GcsReporter(CancellingVehicle(), GcsConfig())
    reporter.say(statustext.stopped(0))
    task = asyncio.get_running_loop().create_task(reporter.run())
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(task, 3.0)
