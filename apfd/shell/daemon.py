"""The daemon: the imperative shell around the pure core.

A few long-lived tasks under one ``asyncio.TaskGroup``, each owning one thing:

- ``supervise``: connects, starts the beacon transport, then watches the link: it
  re-requests the telemetry streams after a reconnect, and whenever telemetry goes stale
  while the autopilot is still there (an autopilot reboot can be too short for MAVSDK to
  report a disconnect, but it leaves every stream off);
- ``control``: the fixed-rate tick on the monotonic clock (lateness measured): hands a
  telemetry snapshot to :func:`apfd.core.observe.observe` (which decides when an event fires)
  and its events to the table in :mod:`apfd.core.supervisor` (which says what they mean),
  assembles the neighbours (:func:`apfd.core.neighborhood.assemble`), runs
  :func:`apfd.core.tick.step`, sends the command while the state says so and logs every
  input and output;
- ``beacon_send``: our beacon at ``beacon.rate_hz``. Received beacons are read by the tick
  (:meth:`apfd.shell.transport.BeaconTransport.poll`, with the kernel's arrival times), and
  MAVSDK's telemetry is applied by it (``Vehicle.refresh_telemetry``): with the periodic
  tasks on one :class:`Schedule` the loop wakes about once per tick, each wake-up on a small
  CPU costing more than the tick's Python work (docs/performance.md, 3c).

On entering a state the daemon runs that state's action (one action task at a time; a new
state cancels the old action). A thread watchdog, independent of the loop, ends MAVSDK's
setpoint stream if the loop stalls (MAVSDK re-sends the last setpoint from its own thread
forever). Shutdown is one path (:meth:`Daemon._shutdown`) for SIGTERM, errors and mission
end alike. docs/safety.md lists every failsafe with the test that proves it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import contextlib
import json
import math
import os
import signal
import time
from pathlib import Path

from apfd.core import beacon as beacon_codec
from apfd.shell import flightlog
from apfd.core import tick
from apfd.shell import keys, logsetup, sdnotify
from apfd.core.apf import ControllerMemory, Target
from apfd.core.beacon import Beacon, Status
from apfd.config import Config
from apfd.core.geo import GeoOrigin
from apfd.core.mission import Mission, Progress
from apfd.core.neighborhood import SilentNeighbors, assemble
from apfd.core.neighbors import NeighborTable
from apfd.core.observe import (ObserverMemory, SafetyRules, TelemetrySnapshot, beacon_flags, found_airborne,
                               observe, position_usable)
from apfd.core.state import NeighborState, OwnState, VelocityCommand
from apfd.core.supervisor import ACTIONS, COMMANDING, SWITCHES, Event, State, next_state
from apfd.core.liveness import WatchdogGate
from apfd.core.receive import OWN_ECHOES, BeaconReceiver
from apfd.shell.atomic import write_atomic
from apfd.shell.gcs import GcsReporter
from apfd.shell.transport import BeaconTransport, log_drop
from apfd.shell.vehicle import MavsdkVehicle, Vehicle, VehicleError
from apfd.shell.watchdog import LoopWatchdog

log = logsetup.get("apfd.daemon")

EXIT_OK, EXIT_FAILED, EXIT_REFUSED = 0, 1, 2
ZERO = VelocityCommand(0.0, 0.0, 0.0)
STREAM_RETRY_S = 2.0  # re-request streams this often while telemetry is stale
HOLD_RETRY_S = 1.0  # a refused BRAKE (no GPS) is asked again this often
LINK_CHECK_S = 0.2  # the link watch looks this often
AFTER_TICK_S = 1e-6  # the other periodic tasks fall due just after the tick: in a shared turn it runs first
REPLAY_MEMORY_S = 3600.0  # high-water marks of forgotten senders are kept this long


class Refused(RuntimeError):
    """A start the daemon refuses (key, log dir, epoch file): exit code 2, nothing flown."""


class Daemon:
    def __init__(self, cfg: Config, vehicle: Vehicle | None = None) -> None:
        self.cfg = cfg
        self.vehicle: Vehicle = vehicle or MavsdkVehicle(cfg.vehicle.mavlink_system_id)
        self.params = cfg.apf.params()
        self.state = State.CONNECTING
        self.state_since_s = time.monotonic()
        self._stopped_from: str | None = None  # the state a signal stopped us in, for systemd
        # Every switch a guard of the table names (supervisor.SWITCHES), and no other.
        self.switches = {"land_at_end": cfg.mission.land_at_end,
                         **{name: getattr(cfg.safety, name) for name in SWITCHES if name != "land_at_end"}}
        self.shadow = cfg.safety.mode == "shadow"
        self.passive = cfg.safety.mode == "passive"
        freshness = cfg.beacon.freshness_s or None
        self.table = NeighborTable(cfg.vehicle.id, timeout_s=cfg.beacon.neighbor_timeout_s,
                                   max_senders=cfg.beacon.max_neighbors, max_age_s=freshness,
                                   remember_s=REPLAY_MEMORY_S)
        # Silent neighbours (expired while in the air): only a preset with a stale caution uses them.
        self.silent = SilentNeighbors(cfg.safety.silent_neighbor_memory_s,
                                      enabled=self.params.stale_caution_radius_m > 0.0)
        sc = cfg.safety
        self.rules = SafetyRules(sc.telemetry_timeout_s, sc.min_gps_fix, sc.min_satellites, sc.max_gps_error_m,
                                 shadow=self.shadow, takeoff=cfg.mission.takeoff,
                                 resume_on_restart=sc.on_restart == "resume")
        self.observer = ObserverMemory(state_since_s=self.state_since_s)
        self.keyring: beacon_codec.KeyArg = None
        self.receiver: BeaconReceiver | None = None
        self.transport: BeaconTransport | None = None
        self.flight_log: flightlog.FlightLog | None = None
        self.notifier = sdnotify.Notifier.from_env()
        self.gate = WatchdogGate.for_loop(cfg.apf.rate_hz, self.notifier.watchdog_interval_s())
        self.watchdog = LoopWatchdog(self.vehicle, cfg.safety.watchdog_s)
        self.gcs = GcsReporter(self.vehicle, cfg.gcs)  # STATUSTEXT, ADSB_VEHICLE to the ground station
        self.origin: GeoOrigin | None = None
        self.plan: Mission | None = None
        self.progress = Progress()
        self.progress_file: Path | None = None
        self._progress_writer = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="apfd-progress")
        self.memory = ControllerMemory()
        self.epoch = 0
        self.seq = 0
        self.lateness_s: list[float] = []
        self.ticks = 0
        self.exit_code = EXIT_OK
        self._stop = asyncio.Event()
        # The one origin of every periodic task's schedule (Schedule): with commensurate rates
        # (10 Hz ticks, 5 Hz beacons, 5 Hz link checks) their timers fall due at the very same
        # instants and one loop wake-up serves them all.
        self._clock_origin_s = time.monotonic()
        self._action_task: asyncio.Task | None = None
        self._takeoff_sent = False
        self._identity_alarm: tuple | None = None  # what _check_identity last reported
        self._stall_requested = False
        self._faulted = False
        self._ready_sent = False
        self._commanding_since: float | None = None  # set while our setpoints steer the vehicle
        self.last_diag_avoiding = False
        self.counters: dict[str, int] = {"commands_sent": 0, "command_errors": 0, "stream_requests": 0,
                                         "hold_refused": 0, "neighbors_silent": 0,
                                         "takeoff_refused_id_conflict": 0}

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
        try:
            self.epoch = keys.next_epoch(epoch_file)
        except keys.EpochFileError as exc:
            raise Refused(str(exc)) from None
        self.progress_file = log_dir / f".progress-{cfg.vehicle.id}.json"
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self.flight_log = flightlog.FlightLog(log_dir, f"apfd-{cfg.vehicle.id}-{stamp}-{os.getpid()}",
                                              cfg.log.max_bytes, cfg.log.keep_files, cfg.log.fsync_interval_s,
                                              encoding=cfg.log.flight_format)
        self.receiver = BeaconReceiver(self.keyring, self.table, report=log_drop, own_echoes=OWN_ECHOES)
        if self.keyring is None:
            msg = ("beacons are NOT authenticated (no beacon.key_file): anyone on the network can "
                   "inject positions. Acceptable only for a demo or SITL on loopback.")
            log.warning("beacons_unauthenticated", detail=msg)
            print(f"apfd: WARNING: {msg}", flush=True)
        self.flight_log.write("start", {
            "schema": flightlog.SCHEMA, "vehicle_id": cfg.vehicle.id, "epoch": self.epoch,
            "params": dataclasses.asdict(self.params), "mode": cfg.safety.mode,
            "rate_hz": cfg.apf.rate_hz, "avoid": cfg.apf.avoid,
            "mission": {"arrival_radius_m": cfg.mission.arrival_radius_m, "altitude_m": cfg.mission.altitude_m},
            "authenticated": self.keyring is not None, "safety": dataclasses.asdict(cfg.safety),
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
        self.notifier.status(self.state.value)  # systemctl status shows "connecting" at once
        log.info("starting", vehicle_id=self.cfg.vehicle.id, connection=self.cfg.vehicle.connection,
                 preset=self.params.preset, mode=self.cfg.safety.mode, log=str(self.flight_log.path))
        try:
            async with asyncio.TaskGroup() as group:
                group.create_task(self._supervise(), name="supervise")
                group.create_task(self._control(), name="control")
                group.create_task(self._beacon_send(), name="beacon_send")
                group.create_task(self._until_stopped(), name="stopper")
                group.create_task(self.gcs.run(), name="gcs")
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
        if self._stopped_from is None:
            self._stopped_from = f"{self.state.value} ({signal.Signals(sig).name})"
        self.event(Event.STOP)  # the table's STOP rows (every state but STOPPED itself)
        self._stop.set()

    def _request_stall(self) -> None:
        self._stall_requested = True

    async def _shutdown(self) -> None:
        """The one way out: stop streaming, hold if we were commanding, flush, tell systemd."""
        self.notifier.stopping(f"stopping from {self._stopped_from or self.state.value}")
        if self._action_task is not None:
            self._action_task.cancel()
            with contextlib.suppress(BaseException):
                await self._action_task
        # Only if we were the ones commanding: after a pilot override the mode is theirs.
        if self._commanding_since is not None and not (self.passive or self.shadow):
            with contextlib.suppress(Exception):
                self.vehicle.release_stream()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.vehicle.hold(), 5.0)
            log.info("shutdown_hold")
        self.watchdog.stop()
        self._progress_writer.shutdown(wait=True)  # the last progress is on the card
        if self.transport is not None:
            self.transport.close()
        await self.gcs.close(self.exit_code)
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
        self.observer = self.observer.entered(self.state_since_s)
        log.info("state", state=target.value, previous=previous.value, trigger=event.value)
        self.notifier.status(target.value)
        self.gcs.state_change(target.value, event.value)
        if self.flight_log is not None:
            self.flight_log.write("state", {"t_s": self.state_since_s, "state": target.value,
                                            "previous": previous.value, "event": event.value,
                                            "wall_time_s": time.time()})
        if target is State.FAILSAFE:
            self._faulted = True
        # "Commanding" follows the state. STOPPED keeps what it was: shutdown holds only if we were.
        if target in COMMANDING:
            self._commanding_since = self.state_since_s
        elif target is not State.STOPPED and self._commanding_since is not None:
            # Out of a commanding state (pilot, link, hold, land, also landed): end MAVSDK's
            # setpoint stream right away, before any await; the tick checks the state.
            self._commanding_since = None
            if not (self.shadow or self.passive):
                self.vehicle.release_stream()
        if target is State.READY and not self._ready_sent:
            self._ready_sent = True
            self.notifier.ready(target.value)
        if self._action_task is not None and not self._action_task.done():
            self._action_task.cancel()
        action = ACTIONS[target]
        if action != "none" and target is not State.STOPPED:
            self._action_task = asyncio.get_running_loop().create_task(self._run_action(action, target))
        if target is State.AVOIDING:
            self._save_progress()  # on record from the first moment the mission flies
        if target is State.LANDED:
            flown = self.plan is not None and self.progress.done(self.plan)
            if self._faulted or not (flown or previous is State.PILOT or self.shadow):
                # A failsafe, or on the ground before the mission's end without a pilot's hand
                # (an autopilot reboot on the ground, its own failsafe landing): a failure, so
                # that systemd's Restart=on-failure sees it.
                self.exit_code = EXIT_FAILED
                log.error("landed_mission_not_flown", waypoint=self.progress.index, previous=previous.value,
                          faulted=self._faulted)
            if self.cfg.mission.exit_after_landing:
                log.info("mission_complete_landed" if self.exit_code == EXIT_OK else "landed_exiting")
                self._stop.set()

    async def _run_action(self, action: str, state: State) -> None:
        try:
            if self.shadow or self.passive:
                log.info("action_suppressed", action=action, mode=self.cfg.safety.mode)
                return
            if action == "arm_and_takeoff":
                await self._arm_and_takeoff()
            elif action == "start_offboard":
                await self.vehicle.start_offboard(ZERO)
            elif action == "hold":
                await self._hold(state)
            elif action == "land":
                self.vehicle.release_stream()
                await self.vehicle.land()
            elif action == "release":
                # The pilot has the vehicle, or the link is gone: end MAVSDK's setpoint
                # stream so no stale velocity reaches it; never touch the mode.
                self.vehicle.release_stream()
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            log.error("action_failed", action=action, state=state.value, error=str(exc))
            if self.state is state:
                self.gcs.failsafe_reason = f"{action} failed"
                self.event(Event.FAULT)

    async def _hold(self, state: State) -> None:
        """End the stream at once, then ask for BRAKE until the autopilot accepts it (it
        refuses while it has no position estimate, e.g. without GPS)."""
        self.vehicle.release_stream()
        tel = self.vehicle.telemetry
        if not tel.in_air:
            return  # nothing to hold on the ground
        while True:
            try:
                await self.vehicle.hold()
                log.info("holding", state=state.value)
                return
            except Exception as exc:
                self.counters["hold_refused"] += 1
                if self.counters["hold_refused"] % 10 == 1:
                    log.warning("hold_refused_retrying", state=state.value, error=str(exc))
            await asyncio.sleep(HOLD_RETRY_S)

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

    # --- supervise: connect, then keep the telemetry coming ---------------------------------
    async def _supervise(self) -> None:
        cfg = self.cfg
        try:
            await self.vehicle.connect(cfg.vehicle.connection, cfg.vehicle.connect_timeout_s)
        except VehicleError as exc:
            log.error("connect_failed", error=str(exc))
            self.exit_code = EXIT_FAILED
            self._stop.set()
            return
        await self._request_streams("connect")
        self.gcs.connected(cfg.safety.mode)
        # Polled by the control tick (no loop wake-up per beacon); kernel stamps keep the ages exact.
        self.transport = BeaconTransport(cfg.beacon.address, cfg.beacon.port, cfg.beacon.interface,
                                         send_port=cfg.beacon.send_port, polled=True)
        await self.transport.start(self._on_datagram)
        self.event(Event.PASSIVE if self.passive else Event.CONNECTED)
        await self._watch_link()

    async def _request_streams(self, reason: str) -> None:
        self.counters["stream_requests"] += 1
        if self.flight_log is not None:
            self.flight_log.write("streams", {"t_s": time.monotonic(), "reason": reason})
        await self.vehicle.request_streams()

    async def _watch_link(self) -> None:
        """Re-request streams after a reconnect, and while telemetry is stale but the
        autopilot is there (a reboot too short for MAVSDK to call it a disconnect leaves
        every stream off); ask for home until it arrives (ArduPilot sends it on request)."""
        tel = self.vehicle.telemetry
        was = tel.connected
        last_request_s = time.monotonic()
        schedule = Schedule(self._clock_origin_s, LINK_CHECK_S, after_s=AFTER_TICK_S)
        while True:
            _, now_s = await self._wake(schedule)
            if tel.connected and not was:
                log.info("link_back")
                last_request_s = now_s
                await self._request_streams("reconnect")
            elif tel.connected and now_s - last_request_s >= STREAM_RETRY_S:
                stale = tel.position_age_s(now_s) > self.cfg.safety.telemetry_timeout_s
                no_home = tel.home is None and tel.global_position_ok
                if stale or no_home:
                    log.info("telemetry_stale_rerequest" if stale else "home_rerequest")
                    last_request_s = now_s
                    await self._request_streams("stale" if stale else "home")
            was = tel.connected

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
        saved = self._saved_progress()
        if saved is not None and saved.index < len(self.plan.waypoints):
            self.rules = dataclasses.replace(self.rules, mission_interrupted=True)
            log.warning("interrupted_mission_no_takeoff", waypoint=saved.index, progress_file=str(self.progress_file),
                        detail="the last run of this mission ended on the ground before its end: "
                               "no takeoff by apfd; the pilot takes off (then GUIDED hands over) "
                               "or deletes the progress file to start anew")
        self.flight_log.write("origin", {"lat_deg": lat, "lon_deg": lon, "alt_m": alt,
                                         "waypoints": [[w.north_m, w.east_m, w.down_m] for w in wps]})
        log.info("origin", lat=lat, lon=lon, alt_m=alt, waypoints=len(wps))

    # --- mission progress survives a restart ---------------------------------------------
    def _plan_key(self) -> list:
        return [[round(w.north_m, 3), round(w.east_m, 3), round(w.down_m, 3)] for w in self.plan.waypoints]

    def _save_progress(self) -> None:
        """Queue the progress for writing: the fsyncs run on one writer thread (in order), off
        the loop, like the flight log's (on an SD card one can take tens of milliseconds)."""
        if self.progress_file is None or self.plan is None:
            return
        text = json.dumps({"waypoints": self._plan_key(), "index": self.progress.index})
        self._progress_writer.submit(self._write_progress, self.progress_file, text)

    @staticmethod
    def _write_progress(path: Path, text: str) -> None:
        try:
            write_atomic(path, text)
        except OSError as exc:
            log.warning("progress_not_saved", error=str(exc))

    def _load_progress(self) -> Progress:
        """The previous run's waypoint index, if it flew the same mission."""
        return self._saved_progress() or Progress()

    def _saved_progress(self) -> Progress | None:
        """The progress on record for this very mission, or None (no file, another mission,
        torn). A record exists once a run of the mission has flown (see :meth:`_set_state`)."""
        try:
            saved = json.loads(self.progress_file.read_text())
            if saved.get("waypoints") == self._plan_key():
                index = int(saved["index"])
                if 0 <= index <= len(self.plan.waypoints):
                    return Progress(index)
        except (OSError, ValueError, TypeError, KeyError, AttributeError):
            pass
        return None

    # --- beacons ---------------------------------------------------------------------------
    def _on_datagram(self, data: bytes, rx_s: float, rx_unix_us: int) -> None:
        # Our reading of the senders' clock at the arrival (shifted like our own beacons for fault runs).
        clock_us = rx_unix_us + int(self.cfg.beacon.clock_offset_s * 1e6)
        self.receiver.handle(data, rx_s, clock_us)

    def _status_flags(self, snap: TelemetrySnapshot) -> Status:
        steering = not (self.passive or self.shadow) and self.cfg.apf.avoid
        return beacon_flags(snap, self.state, self.rules, steering=steering, manoeuvring=self.last_diag_avoiding)

    async def _beacon_send(self) -> None:
        schedule = Schedule(self._clock_origin_s, 1.0 / self.cfg.beacon.rate_hz, after_s=AFTER_TICK_S)
        tel = self.vehicle.telemetry
        while True:
            _, now_s = await self._wake(schedule)
            # Beacon whenever our position is worth anything, whatever the state (also
            # degraded GPS: the beacon carries the error; also yielded to the pilot).
            snap = self._snapshot(now_s)  # one reading of the telemetry per beacon
            if self.transport is None or not position_usable(snap, self.rules):
                continue
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            b = Beacon(sender_id=self.cfg.vehicle.id, epoch=self.epoch, seq=self.seq,
                       timestamp_us=time.time_ns() // 1000 + int(self.cfg.beacon.clock_offset_s * 1e6),
                       lat_deg=tel.lat_deg, lon_deg=tel.lon_deg,
                       alt_m=tel.abs_alt_m, vel_ned_m_s=_clamp_vel(tel.vel_ned_m_s),
                       flags=self._status_flags(snap), gps_error_m=self._gps_error_m())
            try:
                data = beacon_codec.encode(b, self.keyring)
            except beacon_codec.BeaconError as exc:
                log.warning("beacon_not_sent", error=str(exc))
                continue
            self.receiver.note_sent(data)  # its echo is ours, not an id conflict
            self.transport.send(data)
            if self.passive and not self._ready_sent:
                self._ready_sent = True
                self.notifier.ready("passive")

    def _gps_error_m(self) -> float:
        h = self.vehicle.telemetry.gps_h_acc_m
        if math.isfinite(h):
            return h  # what the receiver itself says
        return float(self.params.gps_margin_m) if self.params.gps_margin_m > 0 else 5.0

    # --- the control tick ------------------------------------------------------------------
    def _neighbors(self, now_s: float) -> tuple[tuple[NeighborState, ...], tuple[tuple[Beacon, float], ...]]:
        """Every known vehicle in our NED frame (:func:`apfd.core.neighborhood.assemble`), and
        the table's snapshot (beacon, age) they came from."""
        expired = self.table.expire_entries(now_s)
        for b, rx_s in self.silent.update(expired, self.table, now_s):
            self.counters["neighbors_silent"] += 1
            log.warning("neighbor_silent", sender_id=b.sender_id, age_s=round(now_s - rx_s, 2))
            self.flight_log.write("neighbor_silent", {"t_s": now_s, "id": b.sender_id, "age_s": now_s - rx_s})
        adsb = self.vehicle.telemetry.adsb
        snap = self.table.snapshot(now_s)
        neighbors, stale = assemble(snap, self.silent, adsb, self.origin, now_s)
        for icao in stale:
            del adsb[icao]
        return neighbors, snap

    def _own(self) -> OwnState:
        tel = self.vehicle.telemetry
        n, e, d = self.origin.to_ned(tel.lat_deg, tel.lon_deg, tel.abs_alt_m)
        vn, ve, vd = tel.vel_ned_m_s
        return OwnState(n, e, d, vn, ve, vd)

    async def _control(self) -> None:
        period = 1.0 / self.cfg.apf.rate_hz
        schedule = Schedule(self._clock_origin_s, period)
        while True:
            due_s, now_s = await self._wake(schedule)
            lateness = now_s - due_s
            if self.transport is not None:
                self.transport.poll()  # the beacons that arrived since, with their arrival times
            self.ticks += 1
            if len(self.lateness_s) < 100_000:
                self.lateness_s.append(lateness)
            if self.gate.tick(now_s, lateness):
                self.notifier.watchdog()
            self.watchdog.feed(commanding=self._commanding_since is not None)
            if self._stall_requested:  # test hook only (APFD_TEST_STALL_SIGNAL)
                self._stall_requested = False
                self.flight_log.write("test_stall", {"t_s": time.monotonic(), "wall_time_s": time.time(),
                                                     "seconds": 3.0})
                time.sleep(3.0)
                now_s = time.monotonic()
            self._observe(now_s, lateness)
            if self.origin is None or self.plan is None:
                continue
            await self._tick(now_s, lateness)

    async def _tick(self, now_s: float, lateness: float) -> None:
        tel = self.vehicle.telemetry
        if tel.position_age_s(now_s) > self.cfg.safety.telemetry_timeout_s or not math.isfinite(tel.lat_deg):
            return  # no fresh own position: no tick (the observer handles link and GPS loss)
        if self.cfg.apf.avoid:
            neighbors, beacons = self._neighbors(now_s)
        else:  # the table is read for the ground station's traffic only
            neighbors, beacons = (), self.table.snapshot(now_s) if self.cfg.gcs.adsb_out else ()
        inp = tick.TickInput(now_s, self._own(), neighbors, self.progress, self.memory)
        # Read with the tick's inputs: telemetry arriving during the await below is the next tick's.
        mode, geo = tel.flight_mode, [tel.lat_deg, tel.lon_deg, tel.abs_alt_m]
        out = tick.step(inp, self.plan, self.params, self.cfg.vehicle.id)
        self.gcs.tick(now_s, inp.own, neighbors, out.diagnostics, beacons if self.cfg.gcs.adsb_out else ())
        sent = False
        if self.state in COMMANDING and not (self.shadow or self.passive):
            try:
                await self.vehicle.send_velocity(out.command)
                self.counters["commands_sent"] += 1
                sent = True
            except Exception as exc:
                self.counters["command_errors"] += 1
                log.warning("command_failed", error=str(exc))
        if self.state in COMMANDING:
            # The mission only advances while we fly it (shadow: while we would fly it);
            # the memory only with our commands.
            if out.progress != self.progress:
                self.progress = out.progress
                self._save_progress()
            self.memory = out.memory
            self.last_diag_avoiding = out.diagnostics.avoiding
            if out.mission_done and self.state is State.AVOIDING:
                self.event(Event.MISSION_DONE)
        record = {
            **tick.input_record(inp), **{"out": tick.output_record(out)},
            "state": self.state.value, "sent": sent, "lateness_s": lateness, "mode": mode, "geo": geo,
        }
        if self.silent:
            record["silent"] = self.silent.ids()
        self.flight_log.write("tick", record)

    def _snapshot(self, now_s: float, lateness_s: float = 0.0, watchdog_fired: bool = False) -> TelemetrySnapshot:
        """The vehicle's telemetry at ``now_s`` as the core's observer reads it."""
        tel = self.vehicle.telemetry
        return TelemetrySnapshot(
            connected=tel.connected, position_age_s=tel.position_age_s(now_s),
            position_finite=math.isfinite(tel.lat_deg), gps_fix=tel.gps_fix, satellites=tel.satellites,
            gps_h_acc_m=tel.gps_h_acc_m, global_position_ok=tel.global_position_ok,
            home_known=tel.home is not None,
            status_known=tel.armed_s > 0 and tel.in_air_s > 0 and tel.flight_mode_s > 0,
            armed=tel.armed, in_air=tel.in_air, in_air_age_s=now_s - tel.in_air_s, flight_mode=tel.flight_mode,
            lateness_s=lateness_s, watchdog_fired=watchdog_fired, takeoff_sent=self._takeoff_sent)

    def _check_identity(self, now_s: float) -> None:
        """Another vehicle beaconing with our id, or two under one neighbour's id: an error in
        the log and in the systemd STATUS while it lasts (and no takeoff: _observe holds the start decision)."""
        own = self.receiver.id_conflict(now_s, self.cfg.beacon.neighbor_timeout_s)
        others = self.table.conflicts(now_s)
        key = (own, others, self.state) if own or others else None
        if key == self._identity_alarm:
            return
        if key is None:
            log.info("id_conflict_cleared")
        if own:
            b = self.receiver.id_conflict_beacon
            log.error("id_conflict", id=self.cfg.vehicle.id, our_epoch=self.epoch, their_epoch=b.epoch,
                      their_seq=b.seq, count=self.receiver.counters.get("id_conflict", 0))
        if others:
            log.error("stream_conflict", ids=list(others), count=self.table.counters["stream_conflict"])
        was_own, was_others, _ = self._identity_alarm or (False, (), None)
        if own and not was_own:
            self.gcs.id_conflict(self.cfg.vehicle.id)  # the pilot hears it once, when it begins
        for sid in sorted(set(others) - set(was_others)):
            self.gcs.id_conflict(sid)
        self._identity_alarm = key
        text = self.state.value
        if own:
            text += f"; ID CONFLICT: another vehicle beacons as id {self.cfg.vehicle.id} (no takeoff)"
        if others:
            text += f"; two vehicles beacon as id {', '.join(map(str, others))}"
        self.notifier.status(text)

    def _observe(self, now_s: float, lateness: float) -> None:
        """What telemetry shows, as events (:func:`apfd.core.observe.observe` decides when
        they fire, the table what they mean); here only their I/O: logs, origin, progress."""
        self._check_identity(now_s)
        fired = self.watchdog.fired > 0
        if fired:
            self.watchdog.fired = 0
            log.error("loop_stalled_watchdog_fired", silence_s=round(self.watchdog.last_silence_s, 3))
            self.flight_log.write("watchdog", {"t_s": now_s, "wall_time_s": time.time(),
                                               "silence_s": self.watchdog.last_silence_s})
        snap = self._snapshot(now_s, lateness, fired)
        state, before = self.state, self.observer
        if state is State.READY and before.first_decision and not snap.armed and \
                self.receiver.id_conflict(now_s, self.cfg.beacon.neighbor_timeout_s):
            self.counters["takeoff_refused_id_conflict"] += 1  # the start decision waits (per tick)
            return
        events, self.observer = observe(snap, state, before, self.rules, now_s)
        for event in events:
            self._explain(event, state, snap, found_airborne(snap, state, before))
            self.event(event)

    def _explain(self, event: Event, state: State, snap: TelemetrySnapshot, restarted_in_flight: bool) -> None:
        """Log why an observed event fired, and do what must precede its transition."""
        if event is Event.GPS_OK and state is State.WAITING_GPS and self.origin is None:
            self._set_origin()
        elif event is Event.FAULT and snap.watchdog_fired:
            self.gcs.failsafe_reason = f"loop stall, watchdog {self.watchdog.last_silence_s:.1f}s"
        elif event is Event.GPS_BAD and state in (State.TAKING_OFF, State.AVOIDING):
            log.warning("gps_bad", fix=snap.gps_fix, satellites=snap.satellites, h_acc_m=snap.gps_h_acc_m,
                        position_ok=snap.global_position_ok)
        elif event is Event.PILOT_OVERRIDE:
            if state is State.LINK_LOST:
                log.warning("mode_changed_during_link_loss", mode=snap.flight_mode)
            else:
                log.warning("pilot_override", mode=snap.flight_mode, state=state.value)
        elif restarted_in_flight and event in (Event.AIRBORNE, Event.AIRBORNE_RESUME, Event.AIRBORNE_PILOT):
            log.info("found_airborne", on_restart=self.cfg.safety.on_restart, mode=snap.flight_mode)
            if event is Event.AIRBORNE_RESUME:
                self.progress = self._load_progress()
                log.info("resuming_mission", waypoint=self.progress.index)

    async def _wake(self, schedule: "Schedule") -> tuple[float, float]:
        """Sleep to ``schedule``'s next due time, skip what a stall made it miss (no burst to
        catch up), and take in the telemetry MAVSDK delivered since: every periodic task starts
        its turn so. Returns (due_s, now_s)."""
        due_s = await schedule.wait()
        now_s = time.monotonic()
        schedule.skip_missed(now_s)
        self.vehicle.refresh_telemetry()
        return due_s, now_s

    def _all_counters(self) -> dict[str, int]:
        out = dict(self.counters)
        if self.receiver is not None:
            out.update({f"rx_{k}": v for k, v in self.receiver.counters.items()})
        out.update({f"table_{k}": v for k, v in self.table.counters.items()})
        out["table_remembered"] = self.table.remembered()
        if self.transport is not None:
            out.update({"udp_received": self.transport.received, "udp_receive_errors": self.transport.receive_errors,
                        "udp_sent": self.transport.sent, "udp_send_failures": self.transport.send_failures})
        out["ticks"] = self.ticks
        out["watchdog_fired"] = self.watchdog.fired_total
        out.update(self.gcs.counters)
        out["adsb_own_dropped"] = getattr(self.vehicle.telemetry, "adsb_own_dropped", 0)
        out.update(self.notifier.counters())  # notify_sent, notify_failed
        if self.flight_log is not None:
            out["log_fsync_failed"] = self.flight_log.sync_failures
        return out


class Schedule:
    """A periodic task's due times, ``origin_s + k * period_s (+ after_s)`` on the monotonic clock.

    Computed by multiplication from one origin, not by adding periods, so schedules of
    commensurate periods share their instants; :meth:`wait` sleeps with ``loop.call_at`` to
    the instant itself (``asyncio.sleep`` would add its delay to a fresh reading of the
    clock), so the loop pops all timers due at it in one turn, after one wake-up (the loop
    wakes a fraction of a millisecond late, so ``after_s`` of a microsecond still shares the
    turn, and orders it: the control tick first, its lateness not the beacon's work).
    """

    def __init__(self, origin_s: float, period_s: float, after_s: float = 0.0) -> None:
        self.origin_s, self.period_s = origin_s + after_s, period_s
        self.k = 0

    async def wait(self) -> float:
        """Sleep until the next due time; returns it."""
        self.k += 1
        due_s = self.origin_s + self.k * self.period_s
        loop = asyncio.get_running_loop()
        woken = loop.create_future()
        timer = loop.call_at(due_s, _resolve, woken)
        try:
            await woken
        finally:
            timer.cancel()
        return due_s

    def skip_missed(self, now_s: float) -> None:
        """After a stall of more than a period: the next due time is the first after ``now_s``."""
        if self.origin_s + (self.k + 1) * self.period_s < now_s:
            self.k = int((now_s - self.origin_s) / self.period_s)


def _resolve(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


class _Stop(Exception):
    """Raised inside the task group to end it on SIGTERM or at mission end."""


def _clamp_vel(v: tuple[float, float, float]) -> tuple[float, float, float]:
    lim = beacon_codec.VEL_MAX_M_S
    return tuple(max(-lim, min(lim, x)) if math.isfinite(x) else 0.0 for x in v)  # type: ignore[return-value]


def _lateness_summary(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    s = sorted(values)
    pick = lambda q: s[min(len(s) - 1, int(q * len(s)))]  # noqa: E731
    return {"p50_s": pick(0.5), "p99_s": pick(0.99), "p999_s": pick(0.999), "max_s": s[-1], "n": len(s)}


def run(cfg: Config) -> int:
    logsetup.configure(cfg.log.format, cfg.log.level, vehicle_id=cfg.vehicle.id)
    return asyncio.run(Daemon(cfg).run())
