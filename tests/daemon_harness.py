"""Run one real `apfd` daemon against one fake autopilot over UDP loopback, for tests.

Every wait is bounded; ports are free ones; beacons stay on 127.255.255.255.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import yaml
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from fakeap_fixtures import REPO, FakeAp, free_udp_port, start_fakeap, stop_fakeap

from apfd.core import beacon as bc
from apfd.shell import flightlog
from apfd.sim import children
from apfd.sim.model import Mode

HOME = "39.4816,-0.3462,30,0"


def deep_merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


@dataclass
class RunningDaemon:
    proc: subprocess.Popen
    ap: FakeAp
    cfg_path: Path
    log_dir: Path
    beacon_port: int
    output_path: Path
    extra_args: list[str] = None  # type: ignore[assignment]
    env: dict | None = None
    runs: int = 1
    _out: Any = None

    def records(self) -> list[dict]:
        return flightlog.read_dir(self.log_dir)

    def states(self) -> list[str]:
        return [r["state"] for r in self.records() if r.get("kind") == "state"]

    def wait_for(self, predicate: Callable[[], Any], timeout_s: float, what: str) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            if self.proc.poll() is not None and not predicate():
                raise AssertionError(f"daemon exited ({self.proc.returncode}) waiting for {what}:\n{self.output()}")
            time.sleep(0.1)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; states {self.states()}\n"
                             f"{self.output()[-3000:]}")

    def wait_state(self, state: str, timeout_s: float = 30.0) -> None:
        self.wait_for(lambda: state in self.states(), timeout_s, f"state {state}")

    def setpoints(self) -> int:
        return int(self.ap.ctl.status()["counters"]["setpoints"])

    def output(self) -> str:
        try:
            return self.output_path.read_text(errors="replace")
        except OSError:
            return ""

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait_exit(self, timeout_s: float = 20.0) -> int:
        return self.proc.wait(timeout=timeout_s)

    # --- restart safety and friends ------------------------------------------------------
    def kill(self) -> float:
        """SIGKILL the daemon (as a crash or the OOM killer would); returns the wall time."""
        t = time.time()
        self.proc.kill()
        self.proc.wait(10)
        return t

    def start_again(self, extra_args: list[str] | None = None, env: dict | None = None) -> None:
        """Start a new daemon on the same config and autopilot (as systemd would)."""
        self.runs += 1
        self.output_path = self.output_path.with_name(f"{self.output_path.stem.split('.')[0]}.{self.runs}.out")
        self._out = open(self.output_path, "wb")
        self.proc = _spawn_daemon(self.cfg_path, self._out, extra_args or self.extra_args, env or self.env)

    def stop_record(self) -> dict:
        stops = [r for r in self.records() if r.get("kind") == "stop"]
        assert stops, f"no stop record in the flight log\n{self.output()[-2000:]}"
        return stops[-1]

    def rss_kb(self) -> int:
        return rss_kb(self.proc.pid)

    def inject(self, packets: list[bytes]) -> None:
        """Send datagrams to the daemon's beacon port (loopback broadcast, as a peer would)."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            for p in packets:
                s.sendto(p, ("127.255.255.255", self.beacon_port))


def base_config(tmp: Path, vehicle_id: int, mav_port: int, beacon_port: int) -> dict:
    return {
        "vehicle": {"id": vehicle_id, "connection": f"udpin://127.0.0.1:{mav_port}", "connect_timeout_s": 20},
        "mission": {"altitude_m": 10, "takeoff": True, "land_at_end": True,
                    "waypoints": [{"north": 150, "east": 0}]},
        "apf": {"preset": "paper"},
        "beacon": {"port": beacon_port, "address": "127.255.255.255", "require_key": False},
        "log": {"dir": str(tmp / f"logs-{vehicle_id}"), "format": "json"},
    }


@contextmanager
def running_daemon(tmp: Path, overrides: dict | None = None, ap_args: list[str] | None = None,
                   vehicle_id: int = 1, beacon_port: int | None = None, env: dict | None = None,
                   extra_args: list[str] | None = None) -> Iterator[RunningDaemon]:
    mav_port = free_udp_port()
    beacon_port = beacon_port or free_udp_port()
    ap = start_fakeap(["--sysid", str(vehicle_id), "--home", HOME, "--ekf-delay-s", "1", *(ap_args or [])],
                      gcs_port=mav_port)
    cfg = deep_merge(base_config(tmp, vehicle_id, mav_port, beacon_port), overrides or {})
    cfg_path = tmp / f"apfd-{vehicle_id}.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    out_path = tmp / f"apfd-{vehicle_id}.out"
    out = open(out_path, "wb")
    proc = _spawn_daemon(cfg_path, out, extra_args, env)
    d = RunningDaemon(proc, ap, cfg_path, Path(cfg["log"]["dir"]), beacon_port, out_path,
                      list(extra_args or []), env, 1, out)
    try:
        yield d
    finally:
        if d.proc.poll() is None:
            d.proc.send_signal(signal.SIGTERM)
            try:
                d.proc.wait(15)
            except subprocess.TimeoutExpired:
                d.proc.kill()
                d.proc.wait(5)
        d._out.close()
        out.close()
        stop_fakeap(ap)


def _spawn_daemon(cfg_path: Path, out: Any, extra_args: list[str] | None, env: dict | None) -> subprocess.Popen:
    return children.popen([sys.executable, "-m", "apfd", "--config", str(cfg_path), *(extra_args or [])],
                            stdout=out, stderr=subprocess.STDOUT, cwd=REPO,
                            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})


def rss_kb(pid: int) -> int:
    """Resident set size of a process, from /proc/PID/status (VmRSS, kB)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for pid {pid}")


def run_cli(args: list[str], timeout_s: float = 30.0, env: dict | None = None) -> subprocess.CompletedProcess:
    """``python -m apfd ARGS`` to completion, output captured (for refused starts)."""
    return subprocess.run([sys.executable, "-m", "apfd", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=timeout_s, env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})


def report_metric(name: str, data: dict) -> None:
    """Measured numbers for tools/safety_report: written only when APFD_SAFETY_METRICS names a dir."""
    out = os.environ.get("APFD_SAFETY_METRICS")
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / f"{name}.json").write_text(json.dumps(data, indent=1, sort_keys=True))


class Pilot:
    """A second GCS on the fake autopilot (pymavlink), standing in for a pilot's RC and
    ground station: arm, take off, switch modes, without apfd."""

    def __init__(self, ap: FakeAp) -> None:
        from pymavlink import mavutil

        host, port = ap.ready["mavlink"]
        self.mav = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=200, source_component=1)
        self.target = ap.sysid

    def _command(self, command: int, *params: float, timeout_s: float = 2.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.mav.command_long_send(self.target, 1, command, 0, *p)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            if msg is not None and msg.command == command:
                return int(msg.result)
        return -1

    def heartbeat(self) -> None:
        self.mav.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def takeoff(self, altitude_m: float, timeout_s: float = 30.0) -> None:
        """GUIDED, arm (retried while the EKF settles), NAV_TAKEOFF (accepted; the climb goes on)."""
        deadline = time.monotonic() + timeout_s
        self.heartbeat()
        while self._command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED) != 0:
            assert time.monotonic() < deadline, "GUIDED refused"
            time.sleep(0.5)
        while self._command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
            assert time.monotonic() < deadline, "arming refused"
            time.sleep(0.5)
        assert self._command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m) == 0, "takeoff refused"

    def close(self) -> None:
        self.mav.close()


@contextmanager
def beacon_listener(port: int) -> Iterator[Callable[[float], list[bc.Beacon]]]:
    """Collect beacons broadcast on loopback ``port`` for a while (unauthenticated)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("", port))
    s.settimeout(0.2)

    def collect(duration_s: float) -> list[bc.Beacon]:
        got = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            try:
                data = s.recv(2048)
            except socket.timeout:
                continue
            try:
                got.append(bc.decode(data, None))
            except bc.BeaconError:
                pass
        return got

    try:
        yield collect
    finally:
        s.close()


def ticks(records: list[dict]) -> list[dict]:
    return [r for r in records if r.get("kind") == "tick"]


__all__ = ["running_daemon", "beacon_listener", "ticks", "json", "rss_kb", "run_cli", "report_metric",
           "Pilot", "states_of"]


def states_of(records: list[dict]) -> list[str]:
    return [r["state"] for r in records if r.get("kind") == "state"]
