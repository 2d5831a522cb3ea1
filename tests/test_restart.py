"""Restart safety and the flight log's durability: SIGKILL mid-flight, then start again as
systemd would; the log of the killed run reads back to its last complete line; rotation
and fsync as configured; an unwritable log dir refuses the start."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from daemon_harness import run_cli, running_daemon, states_of, ticks

from apfd.shell import flightlog
BRAKE, LAND = 17, 9
FAST = {"mission": {"altitude_m": 5}}


def run_files(d) -> set[Path]:
    return set(flightlog.log_files(d.log_dir))


def read_run(files: set[Path]) -> list[dict]:
    return [r for f in sorted(files) for r in flightlog.read(f)]


def kill_mid_flight(d, north_m: float, progress: int = 0) -> tuple[float, set[Path]]:
    d.wait_state("avoiding", 45)
    d.wait_for(lambda: [t for t in ticks(d.records()) if t["sent"] and t["own"]["north_m"] > north_m
                        and t["out"]["progress"] >= progress], 20, f"north of {north_m} m")
    killed = d.kill()
    return killed, run_files(d)


def check_killed_log(files: set[Path], killed_wall_s: float) -> None:
    """Every complete line reads back; the last one is from the last second before the kill."""
    recs = read_run(files)
    assert recs[0]["kind"] == "start" and not any(r["kind"] == "stop" for r in recs)
    to_wall = recs[0]["wall_time_s"] - recs[0]["t_s"]
    last_tick = [t for t in recs if t["kind"] == "tick"][-1]
    assert killed_wall_s - 1.0 < last_tick["t_s"] + to_wall <= killed_wall_s
    # A torn last line (a power cut mid-write) is skipped, never an error.
    newest = max(files, key=lambda f: f.stat().st_mtime)
    with open(newest, "ab") as f:
        f.write(b'{"kind":"tick","t_s":12')
    assert read_run(files) == recs


@pytest.mark.slow
def test_sigkill_mid_flight_then_restart_holds_never_rearms_nor_lands(tmp_path):
    with running_daemon(tmp_path, FAST) as d:
        killed, first = kill_mid_flight(d, 10.0)
        check_killed_log(first, killed)
        d.start_again()
        d.wait_for(lambda: "holding" in states_of(read_run(run_files(d) - first)), 30, "holding after restart")
        d.wait_for(lambda: d.ap.ctl.status()["mode"] == BRAKE, 5, "BRAKE")
        frozen = d.setpoints()
        modes = []
        for _ in range(10):
            modes.append(d.ap.ctl.status()["mode"])
            time.sleep(0.2)
        truth = d.ap.ctl.truth()
        assert d.setpoints() == frozen
        second = read_run(run_files(d) - first)
    assert states_of(second) == ["waiting_for_gps", "ready", "holding"]  # no taking_off, no landing
    assert LAND not in modes and truth["armed"] and not truth["landed"]
    assert abs(truth["down_m"] + 5.0) < 1.5  # still at mission altitude
    assert not [t for t in ticks(second) if t["sent"]]


@pytest.mark.slow
def test_sigkill_mid_flight_then_restart_resumes_the_mission_when_configured(tmp_path):
    mission = {"mission": {"altitude_m": 5, "waypoints": [{"north": 12, "east": 0}, {"north": 150, "east": 0}]},
               "safety": {"on_restart": "resume"}}
    with running_daemon(tmp_path, mission) as d:
        killed, first = kill_mid_flight(d, 15.0, progress=1)
        check_killed_log(first, killed)
        north_at_kill = d.ap.ctl.truth()["north_m"]
        d.start_again()
        d.wait_for(lambda: "avoiding" in states_of(read_run(run_files(d) - first)), 30, "avoiding after restart")
        before = d.setpoints()
        d.wait_for(lambda: d.setpoints() > before + 20, 10, "setpoints again")
        time.sleep(1.0)
        truth = d.ap.ctl.truth()
        second = read_run(run_files(d) - first)
    assert states_of(second) == ["waiting_for_gps", "ready", "avoiding"]
    sent = [t for t in ticks(second) if t["sent"]]
    # It picked up at the second waypoint (saved progress), not back to the first.
    assert sent and all(t["progress"] == 1 for t in sent[:5])
    assert all(t["out"]["command"][0] > 0 for t in sent[5:])
    assert truth["north_m"] > north_at_kill and truth["armed"] and not truth["landed"]


@pytest.mark.slow
def test_restart_finding_the_pilot_in_charge_yields_and_never_touches_the_mode(tmp_path):
    LOITER = 5
    with running_daemon(tmp_path, FAST) as d:
        _, first = kill_mid_flight(d, 8.0)
        d.ap.ctl.set_mode(LOITER)  # while apfd was down, the pilot took the vehicle
        frozen = d.setpoints()
        d.start_again()
        d.wait_for(lambda: "yielded_to_pilot" in states_of(read_run(run_files(d) - first)), 30, "yielded")
        time.sleep(2.0)
        status = d.ap.ctl.status()
        second = read_run(run_files(d) - first)
    assert states_of(second) == ["waiting_for_gps", "ready", "yielded_to_pilot"]
    assert status["mode"] == LOITER and status["armed"] and not status["landed"]
    assert status["counters"]["setpoints"] == frozen


@pytest.mark.slow
def test_log_rotation_and_file_cap_follow_the_config(tmp_path):
    cfg = {"mission": {"takeoff": False}, "log": {"max_bytes": 20000, "keep_files": 3}}
    with running_daemon(tmp_path, cfg) as d:
        d.wait_state("ready", 30)
        d.wait_for(lambda: any(".3." in f.name or ".4." in f.name for f in run_files(d)), 30, "rotations")
        time.sleep(1.0)
    files = run_files(d)
    assert len(files) <= 3
    assert all(f.stat().st_size <= 20000 for f in files)
    assert not any(f.name.endswith("-0.jsonl") or f.name.count(".") == 1 for f in files)  # the first part pruned
    newest = max(files, key=lambda f: f.stat().st_mtime)
    assert list(flightlog.read(newest))[-1]["kind"] == "stop"


@pytest.mark.slow
def test_fsync_runs_off_the_writer_thread_within_the_interval_and_not_when_idle(tmp_path, monkeypatch):
    calls: list[tuple[float, int]] = []
    real = os.fsync

    def counting(fd: int) -> None:
        calls.append((time.monotonic(), threading.get_ident()))
        real(fd)

    monkeypatch.setattr(flightlog.os, "fsync", counting)
    log = flightlog.FlightLog(tmp_path, "run", fsync_interval_s=0.2)
    try:
        time.sleep(0.5)
        assert calls == []  # nothing written, nothing to sync
        written = time.monotonic()
        log.write("tick", {"i": 1})  # one record, then silence: it must still reach the card
        deadline = written + 1.0
        while not calls and time.monotonic() < deadline:
            time.sleep(0.01)
        assert calls, "no fsync within 1 s of a write"
        assert calls[0][0] - written <= 0.2 + 0.15
        assert calls[0][1] != threading.get_ident()  # never on the writer's (the event loop's) thread
        n = len(calls)
        time.sleep(0.5)
        assert len(calls) == n  # idle again: no further syncs
    finally:
        log.close()


def test_unwritable_log_dir_refuses_the_start_with_exit_2(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    cfg = tmp_path / "apfd.yaml"
    cfg.write_text(f"beacon: {{require_key: false}}\nlog: {{dir: '{blocker / 'logs'}'}}\n")
    t0 = time.monotonic()
    res = run_cli(["--config", str(cfg)])
    assert res.returncode == 2, res.stdout + res.stderr
    assert "refused to start" in res.stdout and "log.dir" in res.stdout and "not writable" in res.stdout
    assert time.monotonic() - t0 < 20  # refused before any connection attempt
