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
from fakeap_fixtures import REPO, FakeAp, free_udp_port, start_fakeap, stop_fakeap

from apfd import beacon as bc
from apfd import flightlog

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

    def records(self) -> list[dict]:
        files = sorted(self.log_dir.glob("*.jsonl"))
        return [r for f in files for r in flightlog.read(f)]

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
    proc = subprocess.Popen([sys.executable, "-m", "apfd", "--config", str(cfg_path), *(extra_args or [])],
                            stdout=out, stderr=subprocess.STDOUT, cwd=REPO,
                            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
    d = RunningDaemon(proc, ap, cfg_path, Path(cfg["log"]["dir"]), beacon_port, out_path)
    try:
        yield d
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        out.close()
        stop_fakeap(ap)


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


__all__ = ["running_daemon", "beacon_listener", "ticks", "json"]
