"""The daemon: the imperative shell around the pure core.

A few long-lived tasks under one ``asyncio.TaskGroup``, each owning one thing:

- ``supervise``: connects, waits for GPS, takes off, and runs the action of each state the
  table in :mod:`apfd.supervisor` moves to (one action task at a time; a new state cancels
  the old action);
- ``control``: the fixed-rate tick on the monotonic clock (lateness measured): reads the
  telemetry cache and the neighbour table, runs :func:`apfd.tick.step`, sends the command
  while the state says so, logs every input and output, and turns what it sees (mode
  changes, link loss, GPS loss, landing) into events;
- ``beacon_send``: our beacon at ``beacon.rate_hz``; received beacons arrive by callback.

A thread watchdog, independent of the loop, stops MAVSDK's setpoint stream if the loop
stalls (MAVSDK re-sends the last setpoint from its own thread forever). Shutdown is one
path (:meth:`Daemon._shutdown`) for SIGTERM, errors and mission end alike.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import signal
import threading
import time
from pathlib import Path

from apfd import beacon as beacon_codec
from apfd import flightlog, keys, logsetup, sdnotify, tick
from apfd.apf import ControllerMemory, Target
from apfd.beacon import Beacon, Status
from apfd.config import Config
from apfd.geo import GeoOrigin
from apfd.mission import Mission, Progress
from apfd.neighbors import NeighborTable
from apfd.state import NeighborState, OwnState, VelocityCommand
from apfd.supervisor import ACTIONS, COMMANDING, Event, State, next_state
from apfd.transport import BeaconReceiver, BeaconTransport
from apfd.vehicle import MavsdkVehicle, Vehicle, VehicleError

log = logsetup.get("apfd.daemon")

EXIT_OK, EXIT_FAILED, EXIT_REFUSED = 0, 1, 2
ZERO = VelocityCommand(0.0, 0.0, 0.0)
ADSB_ID_BASE = 1_000_000  # ADS-B traffic ids live above every beacon sender id
ADSB_TIMEOUT_S = 10.0
# Modes the vehicle should show in each state (MAVSDK's names for ArduCopter's modes).
EXPECTED_MODES: dict[State, frozenset[str]] = {
    State.TAKING_OFF: frozenset({"OFFBOARD", "TAKEOFF"}),
    State.AVOIDING: frozenset({"OFFBOARD"}),
    State.HOLDING: frozenset({"HOLD", "OFFBOARD"}),
    State.LANDING: frozenset({"LAND"}),
}
MODE_SETTLE_S = 3.0  # a commanded mode shows in HEARTBEAT within this (MAVSDK note)


class Refused(RuntimeError):
    """A start the daemon refuses (key, log dir): exit code 2, nothing flown."""


class LoopWatchdog(threading.Thread):
    """Stops the setpoint stream if the event loop has not ticked for ``timeout_s``."""

    def __init__(self, vehicle: Vehicle, timeout_s: float) -> None:
        super().__init__(name="apfd-watchdog", daemon=True)
        self.vehicle = vehicle
        self.timeout_s = timeout_s
        self.alive_s = time.monotonic()
        self.armed = False  # only while we stream setpoints
        self.fired = 0
        self._stop_event = threading.Event()

    def feed(self, commanding: bool) -> None:
        self.alive_s = time.monotonic()
        self.armed = commanding

    def run(self) -> None:
        while not self._stop_event.wait(0.1):
            if self.armed and time.monotonic() - self.alive_s > self.timeout_s:
                self.armed = False
                self.fired += 1
                try:
                    self.vehicle.stop_stream_now()
                except Exception:  # nothing may kill the watchdog itself
                    pass

    def stop(self) -> None:
        self._stop_event.set()


class Daemon:
    def __init__(self, cfg: Config, vehicle: Vehicle | None = None) -> None:
        self.cfg = cfg
        self.vehicle: Vehicle = vehicle or MavsdkVehicle(cfg.vehicle.mavlink_system_id)
        self.params = cfg.apf.params()
        self.state = State.CONNECTING
        self.state_since_s = time.monotonic()
        self.switches = {
            "land_at_end": cfg.mission.land_at_end,
            "resume_after_link_loss": cfg.safety.resume_after_link_loss,
            "resume_after_pilot": cfg.safety.resume_after_pilot,
            "resume_after_gps": cfg.safety.resume_after_gps,
        }
        self.shadow = cfg.safety.mode == "shadow"
        self.passive = cfg.safety.mode == "passive"
        self.table = NeighborTable(cfg.vehicle.id, timeout_s=cfg.beacon.neighbor_timeout_s,
                                   max_senders=cfg.beacon.max_neighbors)
        self.keyring: beacon_codec.KeyArg = None
        self.receiver: BeaconReceiver | None = None
        self.transport: BeaconTransport | None = None
        self.flight_log: flightlog.FlightLog | None = None
        self.notifier = sdnotify.Notifier.from_env()
        self.gate = sdnotify.WatchdogGate.for_loop(cfg.apf.rate_hz, self.notifier.watchdog_interval_s())
        self.watchdog = LoopWatchdog(self.vehicle, cfg.safety.watchdog_s)
        self.origin: GeoOrigin | None = None
        self.plan: Mission | None = None
        self.progress = Progress()
        self.memory = ControllerMemory()
        self.last_command = ZERO
        self.epoch = 0
        self.seq = 0
        self.lateness_s: list[float] = []
        self.ticks = 0
        self.exit_code = EXIT_OK
        self._events: asyncio.Queue[Event] = asyncio.Queue()
        self._stop = asyncio.Event()
        self._action_task: asyncio.Task | None = None
        self._mode_settled = False
        self._takeoff_sent = False
        self._stall_requested = False
        self._commanding_since: float | None = None  # set while our setpoints steer the vehicle
        self.last_diag_avoiding = False
        self.counters: dict[str, int] = {"commands_sent": 0, "command_errors": 0}

    # --- start-up checks (exit 2, nothing flown) -----------------------------------------
    def _prepare(self) -> None:
        cfg = self.cfg
        try:
            self.keyring = keys.load_keyring(cfg.beacon.key_file, cfg.beacon.key_id,
                                             cfg.beacon.previous_key_file, cfg.beacon.previous_key_id,
                                             cfg.beacon.require_key)
        except keys.KeyFileError as exc:
            raise Refused(str(exc)) from None
        try:
            log_dir = flightlog.check_dir(cfg.log.dir)
        except flightlog.LogDirError as exc:
            raise Refused(str(exc)) from None
        epoch_file = cfg.beacon.epoch_file or str(log_dir / f".epoch-{cfg.vehicle.id}")
        self.epoch = keys.next_epoch(epoch_file)
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self.flight_log = flightlog.FlightLog(log_dir, f"apfd-{cfg.vehicle.id}-{stamp}-{os.getpid()}",
                                              cfg.log.max_bytes, cfg.log.keep_files, cfg.log.fsync_interval_s)
        self.receiver = BeaconReceiver(self.keyring, self.table)
        self.flight_log.write("start", {
            "schema": flightlog.SCHEMA, "vehicle_id": cfg.vehicle.id, "epoch": self.epoch,
            "params": _params_record(self.params), "mode": cfg.safety.mode,
            "mission": {"arrival_radius_m": cfg.mission.arrival_radius_m, "altitude_m": cfg.mission.altitude_m},
            "wall_time_s": time.time(), "t_s": time.monotonic(),
        })

    # --- the run -------------------------------------------------------------------------
    async def run(self) -> int:
        try:
            self._prepare()
        except Refused as exc:
            log.error("start_refused", reason=str(exc))
            print(f"apfd: refused to start: {exc}", flush=True)
            return EXIT_REFUSED
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self._on_signal, sig)
        if os.environ.get("APFD_TEST_STALL_SIGNAL") == "1":  # test hook: SIGUSR1 blocks the loop
            loop.add_signal_handler(signal.SIGUSR1, self._request_stall)
        self.watchdog.start()
        log.info("starting", vehicle_id=self.cfg.vehicle.id, connection=self.cfg.vehicle.connection,
                 preset=self.params.preset, mode=self.cfg.safety.mode, log=str(self.flight_log.path))
        try:
            async with asyncio.TaskGroup() as group:
                group.create_task(self._supervise(), name="supervise")
                group.create_task(self._control(), name="control")
                group.create_task(self._beacon_send(), name="beacon_send")
                group.create_task(self._until_stopped(), name="stopper")
        except* _Stop:
            pass
        except* Exception as errors:
            for exc in errors.exceptions:
                log.error("task_failed", error=repr(exc))
            self.exit_code = EXIT_FAILED
        finally:
            await self._shutdown()
        return self.exit_code

    async def _until_stopped(self) -> None:
        await self._stop.wait()
        raise _Stop()

    def _on_signal(self, sig: int) -> None:
        log.info("signal", signal=signal.Signals(sig).name)
        self._set_state(State.STOPPED, Event.STOP)
        self._stop.set()

    def _request_stall(self) -> None:
        self._stall_requested = True

    async def _shutdown(self) -> None:
        """The one way out: stop streaming, hold if we were commanding, flush, tell systemd."""
        self.notifier.stopping(f"stopping from {self.state.value}")
        if self._action_task is not None:
            self._action_task.cancel()
            with contextlib.suppress(BaseException):
                await self._action_task
        # Only if we were the ones commanding: after a pilot override the mode is theirs.
        if self._commanding_since is not None and not (self.passive or self.shadow):
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.vehicle.stop_offboard(), 5.0)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.vehicle.hold(), 5.0)
            log.info("shutdown_hold")
        self.watchdog.stop()
        if self.transport is not None:
            self.transport.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.vehicle.close(), 10.0)
        if self.flight_log is not None:
            self.flight_log.write("stop", {"t_s": time.monotonic(), "state": self.state.value,
                                           "exit_code": self.exit_code, "counters": self._all_counters(),
                                           "lateness": _lateness_summary(self.lateness_s)})
            self.flight_log.close()
        log.info("stopped", exit_code=self.exit_code, state=self.state.value, **self._all_counters())

    # --- state machine ---------------------------------------------------------------------
    def event(self, event: Event) -> None:
        target = next_state(self.state, event, self.switches)
        if target is not None and target is not self.state:
            self._set_state(target, event)

    def _set_state(self, target: State, event: Event) -> None:
        previous, self.state = self.state, target
        self.state_since_s = time.monotonic()
        self._mode_settled = False
        log.info("state", state=target.value, previous=previous.value, trigger=event.value)
        self.notifier.status(target.value)
        if self.flight_log is not None:
            self.flight_log.write("state", {"t_s": self.state_since_s, "state": target.value,
                                            "previous": previous.value, "event": event.value})
        if target in COMMANDING:
            self._commanding_since = self.state_since_s
        elif ACTIONS[target] in ("release", "hold", "land"):
            # Stop feeding setpoints right away, before any await: the tick checks the state.
            self._commanding_since = None
        if self._action_task is not None and not self._action_task.done():
            self._action_task.cancel()
        action = ACTIONS[target]
        if action != "none" and target is not State.STOPPED:
            self._action_task = asyncio.get_running_loop().create_task(self._run_action(action, target))

    async def _run_action(self, action: str, state: State) -> None:
        try:
            if self.shadow or self.passive:
                log.info("action_suppressed", action=action, mode=self.cfg.safety.mode)
                return
            if action == "arm_and_takeoff":
                await self._arm_and_takeoff()
            elif action == "start_offboard":
                await self.vehicle.start_offboard(self.last_command)
            elif action == "hold":
                with contextlib.suppress(Exception):
                    await self.vehicle.stop_offboard()
                await self.vehicle.hold()
            elif action == "land":
                with contextlib.suppress(Exception):
                    await self.vehicle.stop_offboard()
                await self.vehicle.land()
            elif action in ("release", "stop_stream"):
                # The pilot has the vehicle, or the link is gone: end MAVSDK's setpoint
                # stream so no stale velocity reaches it; never touch the mode.
                self.vehicle.release_stream()
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            log.error("action_failed", action=action, state=state.value, error=str(exc))
            if self.state is state:
                self.event(Event.FAULT)

    async def _arm_and_takeoff(self) -> None:
        sc = self.cfg.safety
        await self.vehicle.arm(sc.arm_timeout_s)
        self._takeoff_sent = True
        await self.vehicle.takeoff(self.cfg.mission.altitude_m, timeout_s=60.0)
        start = self.cfg.mission.start_time_unix_s
        if start is not None and time.time() < start:
            log.info("waiting_for_start_time", seconds=round(start - time.time(), 1))
            await asyncio.sleep(start - time.time())  # GUIDED holds position after takeoff
        self.event(Event.AIRBORNE)

    # --- supervise: connect, wait for GPS, decide how to start -----------------------------
    async def _supervise(self) -> None:
        cfg = self.cfg
        tel = self.vehicle.telemetry
        try:
            await self.vehicle.connect(cfg.vehicle.connection, cfg.vehicle.connect_timeout_s)
        except VehicleError as exc:
            log.error("connect_failed", error=str(exc))
            self.exit_code = EXIT_FAILED
            self._stop.set()
            return
        await self.vehicle.request_streams()
        self.transport = BeaconTransport(cfg.beacon.address, cfg.beacon.port, cfg.beacon.interface,
                                         send_port=cfg.beacon.send_port)
        await self.transport.start(self._on_datagram)
        self.event(Event.PASSIVE if self.passive else Event.CONNECTED)
        if self.passive:
            await self._watch_link()
            return
        # Waiting for GPS: a 3D fix, a global position estimate and a home position.
        while not (self._gps_ok() and tel.home is not None):
            await asyncio.sleep(0.2)
            if tel.home is None and tel.global_position_ok:
                await self.vehicle.request_streams()  # home arrives on request only
        self._set_origin()
        self.event(Event.GPS_OK)
        self.notifier.ready(self.state.value)
        # Restart safety: a vehicle already airborne is never armed or taken off again.
        if tel.armed and tel.in_air:
            log.info("found_airborne", on_restart=cfg.safety.on_restart, mode=tel.flight_mode)
            if self.shadow or (cfg.safety.on_restart == "resume" and tel.flight_mode in ("OFFBOARD",)):
                self.event(Event.AIRBORNE_RESUME)
            else:
                self.event(Event.AIRBORNE)
        elif cfg.mission.takeoff and not self.shadow:
            self.event(Event.START)
        else:
            # The pilot takes off; we take over once airborne in GUIDED (or shadow it).
            while not (tel.armed and tel.in_air and (self.shadow or tel.flight_mode == "OFFBOARD")):
                await asyncio.sleep(0.2)
            self.event(Event.AIRBORNE_RESUME)
        await self._watch_link()

    async def _watch_link(self) -> None:
        """Reconnects: re-request streams after the link returns (autopilot reboot)."""
        tel = self.vehicle.telemetry
        was = tel.connected
        while True:
            await asyncio.sleep(0.2)
            if tel.connected and not was:
                log.info("link_back")
                await self.vehicle.request_streams()
            was = tel.connected

    def _gps_ok(self) -> bool:
        tel = self.vehicle.telemetry
        fresh = tel.position_age_s(time.monotonic()) < self.cfg.safety.telemetry_timeout_s
        return tel.gps_fix >= self.cfg.safety.min_gps_fix and tel.global_position_ok and fresh \
            and math.isfinite(tel.lat_deg)

    def _set_origin(self) -> None:
        lat, lon, alt = self.vehicle.telemetry.home
        self.origin = GeoOrigin(lat, lon, alt)
        down = -self.cfg.mission.altitude_m
        wps = []
        for wp in self.cfg.mission.waypoints:
            if wp.lat is not None:
                n, e, _ = self.origin.to_ned(wp.lat, wp.lon, alt)
            else:
                n, e = wp.north, wp.east
            wps.append(Target(n, e, down))
        self.plan = Mission(tuple(wps), self.cfg.mission.arrival_radius_m)
        self.flight_log.write("origin", {"lat_deg": lat, "lon_deg": lon, "alt_m": alt,
                                         "waypoints": [[w.north_m, w.east_m, w.down_m] for w in wps]})
        log.info("origin", lat=lat, lon=lon, alt_m=alt, waypoints=len(wps))

    # --- beacons ---------------------------------------------------------------------------
    def _on_datagram(self, data: bytes) -> None:
        self.receiver.handle(data, time.monotonic())

    def _status_flags(self) -> Status:
        tel = self.vehicle.telemetry
        flags = Status(0)
        if tel.armed:
            flags |= Status.ARMED
        if tel.in_air:
            flags |= Status.IN_AIR
        else:
            flags |= Status.LANDED
        if self._gps_ok():
            flags |= Status.GPS_OK
        if self.state is State.AVOIDING and self.last_diag_avoiding:
            flags |= Status.AVOIDING
        if self.state in (State.HOLDING, State.FAILSAFE):
            flags |= Status.HOLDING
        if self.state is State.PILOT or self.passive or self.shadow or not self.cfg.apf.avoid:
            flags |= Status.PILOT  # "not avoiding": others must not count on us giving way
        return flags

    async def _beacon_send(self) -> None:
        period = 1.0 / self.cfg.beacon.rate_hz
        tel = self.vehicle.telemetry
        next_s = time.monotonic()
        while True:
            next_s += period
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))
            if self.transport is None or not math.isfinite(tel.lat_deg) or not self._gps_ok():
                continue
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            b = Beacon(sender_id=self.cfg.vehicle.id, epoch=self.epoch, seq=self.seq,
                       timestamp_us=time.time_ns() // 1000 + int(self.cfg.beacon.clock_offset_s * 1e6), lat_deg=tel.lat_deg, lon_deg=tel.lon_deg,
                       alt_m=tel.abs_alt_m, vel_ned_m_s=_clamp_vel(tel.vel_ned_m_s),
                       flags=self._status_flags(), gps_error_m=self._gps_error_m())
            try:
                self.transport.send(beacon_codec.encode(b, self.keyring))
            except beacon_codec.BeaconError as exc:
                log.warning("beacon_not_sent", error=str(exc))

    def _gps_error_m(self) -> float:
        return float(self.params.gps_margin_m) if self.params.gps_margin_m > 0 else 5.0

    # --- the control tick ------------------------------------------------------------------
    def _neighbors(self, now_s: float) -> tuple[NeighborState, ...]:
        """Every known vehicle, in our NED frame, with the age of what we know of it."""
        self.table.expire(now_s)
        out: list[NeighborState] = []
        for b, age_s in self.table.snapshot(now_s):
            n, e, d = self.origin.to_ned(b.lat_deg, b.lon_deg, b.alt_m)
            vn, ve, vd = b.vel_ned_m_s
            kind = "noncoop" if b.flags & Status.PILOT else "beacon"
            out.append(NeighborState(b.sender_id, n, e, d, vn, ve, vd, age_s, kind))
        adsb = self.vehicle.telemetry.adsb
        for icao, a in list(adsb.items()):
            age_s = now_s - a.rx_s
            if age_s > ADSB_TIMEOUT_S:
                del adsb[icao]
                continue
            n, e, d = self.origin.to_ned(a.lat_deg, a.lon_deg, a.alt_m)
            h = math.radians(a.heading_deg)
            out.append(NeighborState(ADSB_ID_BASE + icao, n, e, d, a.horizontal_speed_m_s * math.cos(h),
                                     a.horizontal_speed_m_s * math.sin(h), -a.vertical_speed_m_s, age_s, "adsb"))
        return tuple(out)

    def _own(self) -> OwnState:
        tel = self.vehicle.telemetry
        n, e, d = self.origin.to_ned(tel.lat_deg, tel.lon_deg, tel.abs_alt_m)
        vn, ve, vd = tel.vel_ned_m_s
        return OwnState(n, e, d, vn, ve, vd)

    async def _control(self) -> None:
        period = 1.0 / self.cfg.apf.rate_hz
        next_s = time.monotonic() + period
        while True:
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))
            now_s = time.monotonic()
            lateness = now_s - next_s
            next_s += period
            if lateness > period:  # skip missed ticks rather than bursting to catch up
                next_s = now_s + period
            self.ticks += 1
            if len(self.lateness_s) < 100_000:
                self.lateness_s.append(lateness)
            if self.gate.tick(now_s, lateness):
                self.notifier.watchdog()
            self.watchdog.feed(commanding=self._commanding_since is not None)
            if self._stall_requested:  # test hook only (APFD_TEST_STALL_SIGNAL)
                self._stall_requested = False
                time.sleep(3.0)
            self._observe(now_s)
            if self.origin is None or self.plan is None:
                continue
            await self._tick(now_s, lateness)

    async def _tick(self, now_s: float, lateness: float) -> None:
        tel = self.vehicle.telemetry
        if tel.position_age_s(now_s) > self.cfg.safety.telemetry_timeout_s or not math.isfinite(tel.lat_deg):
            return  # no fresh own position: no tick (the observer handles link and GPS loss)
        neighbors = self._neighbors(now_s) if self.cfg.apf.avoid else ()
        inp = tick.TickInput(now_s, self._own(), neighbors, self.progress, self.memory)
        out = tick.step(inp, self.plan, self.params, self.cfg.vehicle.id)
        commanding = self.state in COMMANDING and self._commanding_since is not None
        sent = False
        if commanding and not (self.shadow or self.passive):
            try:
                await self.vehicle.send_velocity(out.command)
                self.counters["commands_sent"] += 1
                sent = True
            except Exception as exc:
                self.counters["command_errors"] += 1
                log.warning("command_failed", error=str(exc))
        if self.state in COMMANDING or self.shadow:
            # The mission only advances while we fly it; the memory only with our commands.
            self.progress, self.memory = out.progress, out.memory
            self.last_command = out.command
            self.last_diag_avoiding = out.diagnostics.avoiding
            if out.mission_done and self.state is State.AVOIDING:
                self.event(Event.MISSION_DONE)
        self.flight_log.write("tick", {
            **tick.input_record(inp), **{"out": tick.output_record(out)},
            "state": self.state.value, "sent": sent, "lateness_s": lateness, "mode": tel.flight_mode,
            "geo": [tel.lat_deg, tel.lon_deg, tel.abs_alt_m],
        })

    def _observe(self, now_s: float) -> None:
        """Turn what telemetry shows into events (the table decides what they mean)."""
        tel = self.vehicle.telemetry
        if self.state in (State.CONNECTING, State.STOPPED, State.PASSIVE):
            return
        if self.watchdog.fired and self._commanding_since is not None:
            log.error("loop_stalled_watchdog_fired", fired=self.watchdog.fired)
            self.watchdog.fired = 0
            self.event(Event.FAULT)
            return
        link_ok = tel.connected and tel.position_age_s(now_s) < max(3.0, self.cfg.safety.telemetry_timeout_s)
        if self.state is State.LINK_LOST:
            if link_ok:
                self.event(Event.LINK_BACK)
            return
        if not link_ok and self.state is not State.LANDED:
            self.event(Event.LINK_LOST)
            return
        if self.state is State.LANDED:
            return
        gps_ok = self._gps_ok()
        if not gps_ok:
            self.event(Event.GPS_BAD)
        elif self.state is State.HOLDING:
            self.event(Event.GPS_OK)
        landed = not tel.in_air and not tel.armed and now_s - tel.in_air_s < 5.0
        if landed and self.state in (State.LANDING, State.HOLDING, State.AVOIDING, State.PILOT, State.FAILSAFE):
            self.event(Event.LANDED)
            if self.cfg.mission.exit_after_landing:
                log.info("mission_complete_landed")
                self._stop.set()
            return
        if self.shadow:
            return
        if self.state is State.PILOT:
            if tel.flight_mode == "OFFBOARD":
                self.event(Event.PILOT_HANDBACK)
            return
        expected = EXPECTED_MODES.get(self.state)
        if expected is None:
            return
        if tel.flight_mode in expected:
            self._mode_settled = True
            return
        if self.state is State.TAKING_OFF and not self._takeoff_sent:
            return  # still arming in the start-up mode
        if self._mode_settled or now_s - self.state_since_s > MODE_SETTLE_S:
            log.warning("pilot_override", mode=tel.flight_mode, state=self.state.value)
            self.event(Event.PILOT_OVERRIDE)

    def _all_counters(self) -> dict[str, int]:
        out = dict(self.counters)
        if self.receiver is not None:
            out.update({f"rx_{k}": v for k, v in self.receiver.counters.items()})
        out.update({f"table_{k}": v for k, v in self.table.counters.items()})
        out["ticks"] = self.ticks
        out["watchdog_fired"] = self.watchdog.fired
        return out


class _Stop(Exception):
    """Raised inside the task group to end it on SIGTERM or at mission end."""


def _clamp_vel(v: tuple[float, float, float]) -> tuple[float, float, float]:
    lim = beacon_codec.VEL_MAX_M_S
    return tuple(max(-lim, min(lim, x)) if math.isfinite(x) else 0.0 for x in v)  # type: ignore[return-value]


def _params_record(params) -> dict:
    from dataclasses import asdict

    return asdict(params)


def _lateness_summary(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    s = sorted(values)
    pick = lambda q: s[min(len(s) - 1, int(q * len(s)))]  # noqa: E731
    return {"p50_s": pick(0.5), "p99_s": pick(0.99), "max_s": s[-1], "n": len(s)}


def run(cfg: Config) -> int:
    logsetup.configure(cfg.log.format, cfg.log.level)
    return asyncio.run(Daemon(cfg).run())
