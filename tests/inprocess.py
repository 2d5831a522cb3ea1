"""The daemon in this process against a scripted vehicle: the shell's wiring in a few seconds.

No MAVSDK, no fake autopilot, no subprocess: :class:`ScriptedVehicle` implements the
``Vehicle`` protocol on a :class:`~apfd.shell.vehicle.Telemetry` the test edits, and records
every call. The full-stack tests (daemon_harness.py) prove the same wiring with MAVSDK.

Import from tests: ``from inprocess import ScriptedVehicle, daemon_running, wait_until``.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from apfd import config
from apfd.core.state import VelocityCommand
from apfd.shell import flightlog
from apfd.shell.daemon import Daemon
from apfd.shell.vehicle import Telemetry
from apfd.sim.stack import free_udp_port

HOME = (39.4816, -0.3462, 50.0)


class ScriptedVehicle:
    """A vehicle that does at once what it is asked; telemetry stays fresh while ``link_up``."""

    def __init__(self) -> None:
        self.telemetry = Telemetry()
        self.calls: list[str] = []
        self.setpoints = 0
        self.gcs_messages: list[tuple[str, dict]] = []
        self.link_up = True
        self.on_send_velocity: Callable[[], None] | None = None  # runs while send_velocity awaits
        self._feeder: asyncio.Task | None = None

    def _fresh(self) -> None:
        now_s = time.monotonic()
        tel = self.telemetry
        tel.position_s = now_s
        tel.armed_s = tel.in_air_s = tel.flight_mode_s = now_s

    async def _feed(self) -> None:
        while True:
            if self.link_up:
                self._fresh()
            await asyncio.sleep(0.05)

    async def connect(self, url: str, timeout_s: float) -> None:
        self.calls.append("connect")
        tel = self.telemetry
        tel.lat_deg, tel.lon_deg, tel.abs_alt_m = HOME
        tel.rel_alt_m = 0.0
        tel.gps_fix, tel.satellites, tel.gps_h_acc_m = 3, 12, 1.0
        tel.global_position_ok = True
        tel.home = HOME
        tel.flight_mode = "HOLD"
        tel.connected = True
        self._fresh()
        self._feeder = asyncio.get_running_loop().create_task(self._feed())

    def refresh_telemetry(self) -> None:
        pass  # the test edits the telemetry in place

    async def request_streams(self) -> None:
        self.calls.append("request_streams")

    async def arm(self, timeout_s: float) -> None:
        self.calls.append("arm")
        self.telemetry.armed = True

    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        self.calls.append("takeoff")
        tel = self.telemetry
        tel.flight_mode, tel.in_air = "OFFBOARD", True
        tel.abs_alt_m, tel.rel_alt_m = HOME[2] + altitude_m, altitude_m

    async def start_offboard(self, cmd: VelocityCommand) -> None:
        self.calls.append("start_offboard")

    async def send_velocity(self, cmd: VelocityCommand) -> None:
        self.setpoints += 1
        if self.on_send_velocity is not None:
            self.on_send_velocity()
        await asyncio.sleep(0)  # MAVSDK's call runs in an executor: the loop moves on meanwhile

    async def hold(self) -> None:
        self.calls.append("hold")
        self.telemetry.flight_mode = "HOLD"

    async def land(self) -> None:
        self.calls.append("land")

    async def send_status_text(self, severity: int, text: str) -> None:
        self.gcs_messages.append(("STATUSTEXT", {"severity": severity, "text": text}))

    async def send_mavlink(self, message: str, fields: dict) -> None:
        self.gcs_messages.append((message, fields))

    def release_stream(self) -> None:
        self.calls.append("release")

    def stop_stream_now(self) -> None:
        self.calls.append("stop_stream_now")

    async def close(self) -> None:
        self.calls.append("close")
        if self._feeder is not None:
            self._feeder.cancel()
            with contextlib.suppress(BaseException):
                await self._feeder


def deep_merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        out[key] = deep_merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def make_config(tmp: Path, overrides: dict | None = None) -> config.Config:
    raw = {
        "vehicle": {"id": 1, "connection": "udpin://127.0.0.1:14550"},
        "mission": {"altitude_m": 10, "waypoints": [{"north": 150, "east": 0}]},
        "beacon": {"port": free_udp_port(), "address": "127.255.255.255", "require_key": False},
        "log": {"dir": str(tmp / "logs"), "format": "json"},
    }
    return config.from_dict(deep_merge(raw, overrides or {}))


async def wait_until(predicate: Callable[[], Any], timeout_s: float = 10.0, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        await asyncio.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Running:
    def __init__(self, daemon: Daemon, vehicle: ScriptedVehicle, task: asyncio.Task) -> None:
        self.daemon, self.vehicle, self.task = daemon, vehicle, task

    async def wait_state(self, state: str, timeout_s: float = 10.0) -> None:
        await wait_until(lambda: self.daemon.state.value == state, timeout_s, f"state {state}")

    async def exit_code(self, timeout_s: float = 20.0) -> int:
        try:
            return await asyncio.wait_for(asyncio.shield(self.task), timeout_s)
        except TimeoutError:
            for task in asyncio.all_tasks():  # where the daemon is stuck, for the report
                task.print_stack()
            raise

    def records(self) -> list[dict]:
        path = self.daemon.flight_log.path
        return list(flightlog.read(path))


@contextlib.asynccontextmanager
async def daemon_running(tmp: Path, overrides: dict | None = None,
                         vehicle: ScriptedVehicle | None = None) -> AsyncIterator[Running]:
    """A Daemon run as a task of this loop; stopped (as by SIGTERM) at the end if still running."""
    vehicle = vehicle or ScriptedVehicle()
    daemon = Daemon(make_config(tmp, overrides), vehicle=vehicle)
    task = asyncio.get_running_loop().create_task(daemon.run())
    running = Running(daemon, vehicle, task)
    try:
        yield running
    finally:
        if not task.done():
            daemon._on_signal(signal.SIGTERM)
        with contextlib.suppress(BaseException):
            await asyncio.wait_for(task, 20.0)
