"""The vehicle edge: a small ``Vehicle`` interface and its MAVSDK 4 (native binding) adapter.

The daemon only talks to :class:`Vehicle`. :class:`MavsdkVehicle` keeps a latest-value
telemetry cache fed by MAVSDK subscriptions (on MAVSDK's thread, applied on the loop's by
``refresh_telemetry``), requests stream rates (ArduPilot streams nothing until
asked, and again after every reconnect), and turns flight-mode changes into a pilot
override signal. See docs (and the team's MAVSDK note) for the ArduPilot specifics.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

from apfd.core.adsb import is_apfd_icao
from apfd.core.state import VelocityCommand
from apfd.shell import logsetup

log = logsetup.get("apfd.vehicle")


class VehicleError(RuntimeError):
    """A command the autopilot refused or never acknowledged."""


@dataclass
class AdsbTraffic:
    icao: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL
    heading_deg: float
    horizontal_speed_m_s: float
    vertical_speed_m_s: float  # up positive, as ADSB_VEHICLE
    rx_s: float


@dataclass
class Telemetry:
    """Latest values and when each arrived (monotonic seconds; 0 = never)."""

    lat_deg: float = math.nan
    lon_deg: float = math.nan
    abs_alt_m: float = math.nan
    rel_alt_m: float = math.nan
    position_s: float = 0.0
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    armed: bool = False
    armed_s: float = 0.0
    flight_mode: str = "UNKNOWN"
    flight_mode_s: float = 0.0
    gps_fix: int = 0
    satellites: int = 0
    gps_h_acc_m: float = math.nan  # GPS_RAW_INT h_acc: the receiver's horizontal uncertainty
    in_air: bool = False
    in_air_s: float = 0.0
    global_position_ok: bool = False
    home: tuple[float, float, float] | None = None  # lat, lon, AMSL alt
    connected: bool = False
    adsb: dict[int, AdsbTraffic] = field(default_factory=dict)
    adsb_own_dropped: int = 0  # ADSB_VEHICLE in apfd's own ICAO block: our swarm, forwarded back
    status_text: str = ""

    def position_age_s(self, now_s: float) -> float:
        return math.inf if self.position_s == 0.0 else now_s - self.position_s


class Vehicle(Protocol):
    telemetry: Telemetry

    async def connect(self, url: str, timeout_s: float) -> None: ...
    def refresh_telemetry(self) -> None: ...  # apply what arrived (the loop calls it before reading)
    async def request_streams(self) -> None: ...
    async def arm(self, timeout_s: float) -> None: ...
    async def takeoff(self, altitude_m: float, timeout_s: float) -> None: ...
    async def start_offboard(self, cmd: VelocityCommand) -> None: ...
    async def send_velocity(self, cmd: VelocityCommand) -> None: ...
    async def hold(self) -> None: ...
    async def land(self) -> None: ...
    def release_stream(self) -> None: ...  # end the setpoint stream, no mode change
    def stop_stream_now(self) -> None: ...  # thread-safe, for the watchdog
    async def send_status_text(self, severity: int, text: str) -> None: ...  # to the GCS, via the autopilot
    async def send_mavlink(self, message: str, fields: dict) -> None: ...  # e.g. ADSB_VEHICLE
    async def close(self) -> None: ...


class MavsdkVehicle:
    """MAVSDK 4.x (``mavsdk.asyncio``) adapter. One instance per daemon."""

    STREAM_RATES_HZ = {"position": 10.0, "velocity_ned": 10.0, "gps_info": 2.0, "health": 2.0,
                       "in_air": 2.0, "home": 1.0}

    def __init__(self, system_id: int = 255, component_id: int = 190) -> None:
        self.telemetry = Telemetry()
        self._system_id = system_id
        self._component_id = component_id
        self._mavsdk = None
        self._system = None
        self._telemetry_plugin = None
        self._action = None
        self._offboard = None
        self._transponder = None
        self._server_utility = None
        self._mavlink_direct = None
        # (plugin, subscribe method name, handle) of every native subscription, for close().
        self._subscriptions: list[tuple[object, str, object]] = []
        # What MAVSDK's thread delivered and the loop has not applied yet: name -> (value, rx_s).
        self._pending: dict[str, tuple[object, float]] = {}
        self._pending_adsb: dict[int, tuple[object, float]] = {}
        self._pending_lock = threading.Lock()
        # Native setpoint calls (the loop) and the plugin's destruction (the loop, or the
        # watchdog thread) never overlap: a destroyed plugin is never called.
        self._stream_lock = threading.Lock()

    # --- connection ---------------------------------------------------------------
    async def connect(self, url: str, timeout_s: float) -> None:
        from mavsdk.asyncio import Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.server_utility import ServerUtilityAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.asyncio.plugins.transponder import TransponderAsync

        _route_mavsdk_log()
        # SYSID_MYGCS defaults to 255 on ArduPilot: its GCS failsafe watches that id.
        cfg = Configuration.create_manual(self._system_id, self._component_id, True)
        self._mavsdk = Mavsdk(cfg)
        await self._mavsdk.add_any_connection(url)
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise VehicleError(f"no autopilot heard on {url} within {timeout_s:g} s")
        self._system = system
        self._telemetry_plugin = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        self._transponder = TransponderAsync(system)
        self._server_utility = ServerUtilityAsync(system)  # STATUSTEXT
        self._mavlink_direct = MavlinkDirectAsync(system)  # any other message (ADSB_VEHICLE)
        self.telemetry.connected = await system.is_connected()
        self._start_subscriptions()

    def _start_subscriptions(self) -> None:
        """Subscribe on MAVSDK's own thread; :meth:`refresh_telemetry` applies on the loop's.

        The handlers run on MAVSDK's callback thread and only park the latest value and its
        arrival time under a lock: no loop wake-up per message (MAVSDK's asyncio wrappers
        cost one each, about 40 a second, the largest part of the idle daemon's loop).
        Position, velocity and heading all come from GLOBAL_POSITION_INT, so only the
        position is subscribed (its arrival time is what staleness needs); the velocity and
        heading of the same message are read from MAVSDK's cache when it is applied.
        """
        plugin = self._telemetry_plugin._plugin
        lock = self._pending_lock
        now = time.monotonic

        def park(name: str):
            def handler(value, _user_data=None) -> None:
                stamped = (value, now())
                with lock:
                    self._pending[name] = stamped
            handler.__name__ = f"on_{name}"
            return handler

        def on_adsb(a, _user_data=None) -> None:
            stamped = (a, now())
            with lock:
                self._pending_adsb[int(a.icao_address)] = stamped

        feeds = [(plugin.subscribe_position, park("position")), (plugin.subscribe_armed, park("armed")),
                 (plugin.subscribe_flight_mode, park("flight_mode")), (plugin.subscribe_gps_info, park("gps_info")),
                 (plugin.subscribe_raw_gps, park("raw_gps")), (plugin.subscribe_in_air, park("in_air")),
                 (plugin.subscribe_health, park("health")), (plugin.subscribe_home, park("home")),
                 (plugin.subscribe_status_text, park("status_text")),
                 (self._transponder._plugin.subscribe_transponder, on_adsb),
                 (self._system._system.subscribe_is_connected, park("connected"))]
        for subscribe, handler in feeds:
            try:
                self._subscriptions.append((subscribe.__self__, subscribe.__name__, subscribe(handler)))
            except Exception as exc:  # the others still feed the cache; the daemon holds without them
                log.warning("subscription_failed", stream=handler.__name__, error=str(exc))

    def refresh_telemetry(self) -> None:
        """Apply what arrived since the last call to :attr:`telemetry`, on the loop's thread
        (the daemon calls it before it reads the cache: one tick reads one consistent set)."""
        with self._pending_lock:
            if not self._pending and not self._pending_adsb:
                return
            pending, self._pending = self._pending, {}
            adsb, self._pending_adsb = self._pending_adsb, {}
        tel = self.telemetry
        for name, (value, rx_s) in pending.items():
            self._apply(tel, name, value, rx_s)
        for icao, (a, rx_s) in adsb.items():
            if is_apfd_icao(icao):  # our own neighbours, routed back by the autopilot
                tel.adsb_own_dropped += 1
                continue
            tel.adsb[icao] = AdsbTraffic(icao, a.latitude_deg, a.longitude_deg, a.absolute_altitude_m,
                                         a.heading_deg, a.horizontal_velocity_m_s, a.vertical_velocity_m_s, rx_s)

    def _apply(self, tel: Telemetry, name: str, v, rx_s: float) -> None:
        match name:
            case "position":
                tel.lat_deg, tel.lon_deg = v.latitude_deg, v.longitude_deg
                tel.abs_alt_m, tel.rel_alt_m = v.absolute_altitude_m, v.relative_altitude_m
                tel.position_s = rx_s
                plugin = self._telemetry_plugin._plugin
                try:  # the velocity and heading of the same GLOBAL_POSITION_INT, from MAVSDK's cache
                    vel = plugin.velocity_ned()
                    tel.vel_ned_m_s = (vel.north_m_s, vel.east_m_s, vel.down_m_s)
                    tel.heading_deg = plugin.heading().heading_deg
                except Exception as exc:  # a plugin being destroyed at shutdown: the old values stay
                    log.warning("telemetry_read_failed", error=str(exc))
            case "armed":
                tel.armed, tel.armed_s = bool(v), rx_s
            case "flight_mode":
                tel.flight_mode, tel.flight_mode_s = _enum_name(v), rx_s
            case "gps_info":
                tel.gps_fix, tel.satellites = int(v.fix_type), int(v.num_satellites)
            case "raw_gps":
                h = float(v.horizontal_uncertainty_m)
                tel.gps_h_acc_m = h if math.isfinite(h) and h > 0 else math.nan
            case "in_air":
                tel.in_air, tel.in_air_s = bool(v), rx_s
            case "health":
                tel.global_position_ok = bool(v.is_global_position_ok)
            case "home":
                tel.home = (v.latitude_deg, v.longitude_deg, v.absolute_altitude_m)
            case "status_text":
                tel.status_text = str(v.text)
            case "connected":
                tel.connected = bool(v)

    async def request_streams(self) -> None:
        """Ask for every stream we use; ArduPilot sends nothing else (again after a reboot)."""
        t = self._telemetry_plugin
        for name, rate in self.STREAM_RATES_HZ.items():
            try:
                await getattr(t, f"set_rate_{name}")(rate)
            except Exception as exc:  # an autopilot that does not ACK: keep going, say so
                log.warning("stream_rate_refused", stream=name, error=str(exc))
        with contextlib.suppress(Exception):
            await self._transponder.set_rate_transponder(2.0)
        with contextlib.suppress(Exception):
            async with asyncio.timeout(3.0):  # not wait_for: it can lose a cancellation on 3.11
                home = await t.home()  # subscribe_home only fires on change
            self.telemetry.home = (home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)

    # --- commands -----------------------------------------------------------------
    async def arm(self, timeout_s: float) -> None:
        """Arm, retrying while the autopilot refuses (SITL's EKF needs ~40 s for GPS)."""
        from mavsdk.plugins.action import ActionError

        deadline = time.monotonic() + timeout_s
        attempt = 0
        while True:
            attempt += 1
            try:
                await self._action.arm()
                return
            except ActionError as exc:
                self.refresh_telemetry()  # the STATUSTEXT that says why
                if time.monotonic() > deadline:
                    raise VehicleError(f"arming refused for {timeout_s:g} s: {exc} "
                                       f"({self.telemetry.status_text or 'no STATUSTEXT'})") from None
                log.info("arm_refused_retrying", attempt=attempt, reason=self.telemetry.status_text)
                await asyncio.sleep(1.0)

    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        await self._action.set_takeoff_altitude(altitude_m)
        await self._action.takeoff()  # on ArduPilot this switches to GUIDED itself
        sent_s = time.monotonic()
        deadline = sent_s + timeout_s
        while True:
            self.refresh_telemetry()
            if not self.telemetry.rel_alt_m < 0.95 * altitude_m:
                return
            now = time.monotonic()
            if now > deadline:
                raise VehicleError(f"takeoff: {self.telemetry.rel_alt_m:.1f} m after {timeout_s:g} s, "
                                   f"wanted {altitude_m:g} m")
            # The new mode shows in the next HEARTBEAT (1 Hz): judge the mode only after that.
            if now - sent_s > 3.0 and self.telemetry.flight_mode not in ("OFFBOARD", "TAKEOFF"):
                raise VehicleError(f"takeoff interrupted: mode {self.telemetry.flight_mode}")
            await asyncio.sleep(0.1)

    async def start_offboard(self, cmd: VelocityCommand) -> None:
        await self.send_velocity(cmd)  # a setpoint before start(), as MAVSDK requires
        await self._offboard.start()

    async def send_velocity(self, cmd: VelocityCommand) -> None:
        from mavsdk.plugins.offboard import VelocityNedYaw

        # Yaw is obeyed: pass the current heading, or the vehicle turns north.
        setpoint = VelocityNedYaw(cmd.vn_m_s, cmd.ve_m_s, cmd.vd_m_s, self.telemetry.heading_deg)
        # A native call that stores the setpoint and queues one message (no ACK): made here,
        # not in the executor, whose two thread hops cost more than the call itself.
        with self._stream_lock:
            self._offboard._plugin.set_velocity_ned(setpoint)

    def release_stream(self) -> None:
        """End MAVSDK's setpoint stream *without* a mode change (the pilot has the vehicle).

        ``offboard.stop()`` would switch ArduCopter to BRAKE, taking the vehicle from the
        pilot; and MAVSDK does not reliably end its 20 Hz re-send on a mode change by
        itself. Destroying the native offboard plugin ends the stream at once; a fresh one
        takes its place for later. Thread-safe (the plugin's destroy is).
        """
        from mavsdk.asyncio.plugins.offboard import OffboardAsync

        if self._offboard is None:
            return
        with self._stream_lock:
            old, self._offboard = self._offboard, OffboardAsync(self._system)
            old._plugin.destroy()

    def stop_stream_now(self) -> None:
        """For the watchdog thread, while the event loop is stuck: end the stream, then hold."""
        self.release_stream()
        if self._action is not None:
            self._action._plugin.hold()  # synchronous native call, not the (maybe busy) executor

    async def hold(self) -> None:
        await self._action.hold()

    async def land(self) -> None:
        await self._action.land()

    async def send_status_text(self, severity: int, text: str) -> None:
        from mavsdk.plugins.server_utility import StatusTextType

        # StatusTextType counts up from DEBUG = 0; MAV_SEVERITY counts down from EMERGENCY = 0.
        # Native and non-blocking (queues one message, no ACK): no executor hop.
        self._server_utility._plugin.send_status_text(StatusTextType(7 - severity), text)

    async def send_mavlink(self, message: str, fields: dict) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        # MAVSDK sends it as itself (vehicle.mavlink_system_id, component 190), whatever ids we give.
        # Native and non-blocking, like send_status_text.
        self._mavlink_direct._plugin.send_message(MavlinkMessage(message, 0, 0, 0, 0, json.dumps(fields)))

    async def close(self) -> None:
        for plugin, subscribe_name, handle in self._subscriptions:
            with contextlib.suppress(Exception):
                getattr(plugin, "un" + subscribe_name)(handle)
        self._subscriptions.clear()
        if self._mavsdk is not None:
            mav, self._mavsdk = self._mavsdk, None
            # destroy() can block if a call still waits for an ACK: bounded, off the loop.
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.get_running_loop().run_in_executor(None, mav.destroy), 5.0)


_mavsdk_log_routed = False


def _route_mavsdk_log() -> None:
    """MAVSDK's own log into ours: warnings and errors as events, its debug chatter dropped."""
    global _mavsdk_log_routed
    if _mavsdk_log_routed:
        return
    from mavsdk.logging import LogLevel, log_subscribe

    mav_log = logsetup.get("mavsdk")

    def on_log(level, message: str, file, line) -> bool:
        if level >= LogLevel.WARN:
            mav_log.warning("mavsdk", level=level.name, message=message)
        return True  # suppress MAVSDK's default printing to stdout

    log_subscribe(on_log)
    _mavsdk_log_routed = True


def _enum_name(value) -> str:
    return getattr(value, "name", str(value))
