"""`apfd --sitl --instance N` against the fake autopilot's SITL personality, end to end.

Both sides use only their SITL defaults for the link: the fake (`apfd-fakeap --sitl
--instance N`) sends MAVLink to 127.0.0.1:14550+10N as system N+1, streams nothing until
asked, has no GPS fix for 4 s and no position estimate (so no home and no arming) for the
full 35 s SITL needs; `apfd --config configs/sitl.yaml --sitl --instance N` listens on
udpin://0.0.0.0:14550+10N. Only the beacon port and the log dir are moved, so that the
test shares nothing with other runs. One flight, about 75 s: the real 35 s EKF wait is kept
on purpose, because patience with SITL's EKF is what this mode is for.
"""

from __future__ import annotations

import json
import os
import random
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import yaml
from daemon_harness import beacon_listener
from fakeap_fixtures import REPO, free_udp_port

from apfd.shell import cli
from apfd.shell import flightlog
from apfd import config as config_mod
from apfd.core.geo import GeoOrigin
from apfd.sim import children
from apfd.sim.control import FakeApControl

SITL_BASE_PORT = 14550
SITL_EKF_DELAY_S = 35.0  # the fake's SITL default, as measured on ArduCopter SITL
# Instances people use by hand with real SITL are 0, 1, 2...; the fake accepts 0..99.
INSTANCES = range(20, 100)
CONFIG = REPO / "configs" / "sitl.yaml"


def sitl_port(instance: int) -> int:
    return SITL_BASE_PORT + 10 * instance


def _udp_port_free(port: int) -> bool:
    # The daemon binds 0.0.0.0:port (udpin://0.0.0.0); that fails if anyone holds the port.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def free_sitl_instance() -> int:
    """An instance N whose SITL port 14550+10N is free right now (random, to spread runs)."""
    for n in random.sample(INSTANCES, len(INSTANCES)):
        if _udp_port_free(sitl_port(n)):
            return n
    raise RuntimeError(f"no free SITL port for instances {INSTANCES.start}..{INSTANCES.stop - 1}")


@contextmanager
def sitl_fake(instance: int, ready_timeout_s: float = 10.0) -> Iterator[tuple[dict, FakeApControl]]:
    """`apfd-fakeap --sitl --instance N` with only a control socket added: its ready line."""
    proc = children.popen(
        [sys.executable, "-m", "apfd.sim.fakeap", "--sitl", "--instance", str(instance), "--control", "0"],
        stdout=subprocess.PIPE, cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.stdout is not None
    ctl = None
    try:
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            assert sel.select(ready_timeout_s), "fake autopilot gave no ready line"
        ready = json.loads(proc.stdout.readline())
        ready["started_s"] = time.monotonic()
        ctl = FakeApControl(int(ready["control_port"]))
        yield ready, ctl
    finally:
        if ctl is not None:
            ctl.close()
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        proc.stdout.close()


@contextmanager
def sitl_daemon(tmp: Path, instance: int, beacon_port: int) -> Iterator[subprocess.Popen]:
    out = open(tmp / "apfd.out", "wb")
    cmd = [sys.executable, "-m", "apfd", "--config", str(CONFIG), "--sitl", "--instance", str(instance),
           "--set", f"beacon.port={beacon_port}", "--set", f"log.dir={tmp / 'logs'}",
           "--set", "log.format=json"]
    proc = children.popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=REPO,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        out.close()


def _records(tmp: Path) -> list[dict]:
    return flightlog.read_dir(tmp / "logs")


def _states(tmp: Path) -> list[str]:
    return [r["state"] for r in _records(tmp) if r.get("kind") == "state"]


def _output(tmp: Path) -> str:
    try:
        return (tmp / "apfd.out").read_text(errors="replace")
    except OSError:
        return ""


def _events(tmp: Path) -> list[dict]:
    events = []
    for line in _output(tmp).splitlines():
        try:
            events.append(json.loads(line))
        except ValueError:
            pass  # MAVSDK's own lines
    return events


# --- the --sitl options and the SITL configs (fast) ---------------------------------------


def test_sitl_overrides_follow_the_instance() -> None:
    cfg = config_mod.from_dict({"beacon": {"require_key": False}}, "<t>", cli.sitl_overrides(7))
    assert cfg.vehicle.connection == "udpin://0.0.0.0:14620"
    assert cfg.vehicle.id == 8
    assert cfg.beacon.address == "127.255.255.255"
    assert cfg.safety.arm_timeout_s >= 60  # SITL's EKF alone takes 35-40 s


@pytest.mark.parametrize("argv, message", [
    (["--sitl", "--instance", "-1"], "--instance -1: expected 0..5098"),
    (["--sitl", "--instance", "5099"], "--instance 5099: expected 0..5098"),
    (["--instance", "3", "--config", str(CONFIG)], "--instance needs --sitl"),
])
def test_bad_instance_is_a_config_error(argv: list[str], message: str, capsys) -> None:
    assert cli.main([*argv, "--check"]) == cli.EXIT_CONFIG
    assert message in capsys.readouterr().err


def test_highest_instance_still_has_a_port() -> None:
    cfg = config_mod.from_dict({"beacon": {"require_key": False}}, "<t>",
                               cli.sitl_overrides(cli.SITL_MAX_INSTANCE))
    assert cfg.vehicle.connection == "udpin://0.0.0.0:65530"


@pytest.mark.parametrize("name", ["sitl.yaml", "sitl/head_on-0.yaml", "sitl/head_on-1.yaml"])
def test_sitl_configs_validate_with_sitl_options(name: str, capsys) -> None:
    instance = int(name[-6]) if "head_on" in name else 0
    assert cli.main(["--config", str(REPO / "configs" / name), "--sitl", "--instance", str(instance),
                     "--check"]) == cli.EXIT_OK, capsys.readouterr().err


def test_head_on_configs_fly_to_each_others_home_500_m_apart() -> None:
    # The homes docs/sitl.md gives sim_vehicle.py --custom-location (and apfd-fakeap --home).
    homes = {0: (-35.363261, 149.165230, 584.0), 1: (-35.363261, 149.170732, 584.0)}
    for me, other in ((0, 1), (1, 0)):
        cfg = config_mod.load(REPO / "configs" / "sitl" / f"head_on-{me}.yaml", cli.sitl_overrides(me))
        assert cfg.vehicle.id == me + 1 and cfg.vehicle.connection.endswith(str(sitl_port(me)))
        (wp,) = cfg.mission.waypoints
        assert (wp.lat, wp.lon) == homes[other][:2]
        north, east, _ = GeoOrigin(*homes[me]).to_ned(wp.lat, wp.lon, homes[other][2])
        assert abs(north) < 0.5 and abs(abs(east) - 500.0) < 1.0
        assert (east > 0) == (me == 0)  # instance 0 flies east, instance 1 west: head-on


# --- the flight --------------------------------------------------------------------------


@pytest.mark.slow
def test_sitl_mode_waits_for_the_ekf_then_flies_the_mission_and_exits_0(tmp_path: Path) -> None:
    mission = yaml.safe_load(CONFIG.read_text())["mission"]
    goal = mission["waypoints"][-1]
    instance = free_sitl_instance()
    port = sitl_port(instance)
    beacon_port = free_udp_port()

    with sitl_fake(instance) as (ready, ctl), sitl_daemon(tmp_path, instance, beacon_port) as proc, \
            beacon_listener(beacon_port) as beacons:
        # The fake's SITL personality: SITL's port and system id, nothing set by the test.
        assert ready["out"] == ["127.0.0.1", port] and ready["sysid"] == instance + 1

        def alive(what: str) -> None:
            assert proc.poll() is None, f"apfd exited ({proc.returncode}) {what}:\n{_output(tmp_path)[-3000:]}"

        # Connected on the SITL port: out of "connecting" long before the EKF is ready.
        deadline = time.monotonic() + 20
        while "waiting_for_gps" not in _states(tmp_path):
            alive("before connecting")
            assert time.monotonic() < deadline, f"not connected on UDP {port}: {_output(tmp_path)[-3000:]}"
            time.sleep(0.2)

        # The whole EKF wait: the vehicle stays disarmed and apfd waits, no timeout, no fault.
        deadline = ready["started_s"] + SITL_EKF_DELAY_S + 15
        polls = 0
        while not (status := ctl.status())["position_ok"]:
            alive("during the EKF wait")
            assert not status["armed"]
            assert _states(tmp_path) == ["waiting_for_gps"]
            assert time.monotonic() < deadline, "the fake's EKF never became ready"
            polls += 1
            time.sleep(0.5)
        ekf_ready_s = time.monotonic()
        assert polls >= 20  # we really watched a long wait (0.5 s polls), not a quick start

        # Then it arms, takes off in GUIDED and flies; its beacons carry id N+1.
        deadline = time.monotonic() + 30
        while "avoiding" not in _states(tmp_path):
            alive("taking off")
            assert time.monotonic() < deadline, f"never airborne: {_states(tmp_path)}"
            time.sleep(0.2)
        airborne = ctl.status()
        assert airborne["armed"] and not airborne["landed"]
        heard = beacons(1.5)
        assert heard and {b.sender_id for b in heard} == {instance + 1}

        assert proc.wait(timeout=60) == 0, _output(tmp_path)[-3000:]
        truth = ctl.truth()
        status = ctl.status()

    records = _records(tmp_path)
    states = [r["state"] for r in records if r.get("kind") == "state"]
    assert states == ["waiting_for_gps", "ready", "taking_off", "avoiding", "landing", "landed"]
    start = next(r for r in records if r.get("kind") == "start")
    assert start["vehicle_id"] == instance + 1
    starting = next(e for e in _events(tmp_path) if e.get("event") == "starting")
    assert starting["connection"] == f"udpin://0.0.0.0:{port}"
    assert "takeoff interrupted" not in _output(tmp_path)
    sent = [r for r in records if r.get("kind") == "tick" and r["sent"]]
    assert sent and status["counters"]["setpoints"] >= len(sent) // 2
    # Landed where the mission ends, disarmed (ArduCopter disarms itself on touchdown).
    assert truth["landed"] and not truth["armed"]
    assert abs(truth["north_m"] - goal["north"]) < 3 and abs(truth["east_m"] - goal["east"]) < 3

    # What the operator waits for (printed for the report; `pytest -s` shows it).
    taking_off = next(r for r in records if r.get("kind") == "state" and r["state"] == "taking_off")
    refusals = [e for e in _events(tmp_path) if e.get("event") == "arm_refused_retrying"]
    print(f"\nSITL instance {instance} (UDP {port}): EKF ready {ekf_ready_s - ready['started_s']:.1f} s "
          f"after boot, takeoff started {taking_off['t_s'] - ready['started_s']:.1f} s after boot, "
          f"{len(refusals)} arm refusals")
