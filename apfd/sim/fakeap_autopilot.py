"""The fake ArduCopter's brain, sans I/O: MAVLink bytes and control requests in, bytes out.

:class:`FakeAutopilot` owns the vehicle (:mod:`apfd.sim.model`), the MAVLink protocol state
(stream intervals, home, pre-arm checks) and the injected faults. It never reads a clock or
touches a socket: :mod:`apfd.sim.fakeap` feeds it datagrams and the monotonic time, and
sends what it returns. The behaviour on the wire is described in :mod:`apfd.sim.fakeap`.
"""

from __future__ import annotations

import logging
import math
import random
from dataclasses import dataclass, field, replace
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from apfd.core.geo import GeoOrigin
from apfd.sim import model
from apfd.sim.model import Mode

M = mavlink2
log = logging.getLogger("apfd.fakeap")

# --- MAVLink constants used here (named like the spec) ------------------------------------
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

MAV_SEVERITY_CRITICAL, MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO = 2, 4, 6

# SYS_STATUS sensor bits.
S_GYRO, S_ACCEL, S_MAG, S_BARO = 0x1, 0x2, 0x4, 0x8
S_GPS = 0x20
S_RATE, S_ATT, S_YAW, S_Z, S_XY, S_MOTORS, S_RC = (
    0x400, 0x800, 0x1000, 0x2000, 0x4000, 0x8000, 0x10000
)  # fmt: skip
S_AHRS = 0x200000
S_BATTERY = 0x2000000
S_PREARM = 0x10000000
SENSORS_PRESENT = (
    S_GYRO | S_ACCEL | S_MAG | S_BARO | S_GPS | S_RATE | S_ATT | S_YAW | S_Z | S_XY
    | S_MOTORS | S_RC | S_AHRS | S_BATTERY | S_PREARM
)  # fmt: skip

# Commands.
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
ARM_FORCE_MAGIC = (2989.0, 21196.0)

# SET_POSITION_TARGET_* type_mask bits and frames.
TM_POS_IGNORE = 0x007
TM_VEL_IGNORE = 0x038
TM_YAW_IGNORE = 0x400
FRAMES_NED = frozenset({1, 7})  # LOCAL_NED, LOCAL_OFFSET_NED
FRAMES_BODY = frozenset({8, 9, 12})  # BODY_NED, BODY_OFFSET_NED, BODY_FRD: rotate by yaw
FRAMES_GLOBAL = frozenset({0, 3, 5, 6, 10, 11})  # velocities are NED in the global frames

# Message ids.
ID_HEARTBEAT = 0
ID_SYS_STATUS = 1
ID_SYSTEM_TIME = 2
ID_GPS_RAW_INT = 24
ID_ATTITUDE = 30
ID_ATTITUDE_QUATERNION = 31
ID_LOCAL_POSITION_NED = 32
ID_GLOBAL_POSITION_INT = 33
ID_GPS_GLOBAL_ORIGIN = 49
ID_VFR_HUD = 74
ID_BATTERY_STATUS = 147
ID_AUTOPILOT_VERSION = 148
ID_HOME_POSITION = 242
ID_EKF_STATUS_REPORT = 193  # ArduPilot dialect; MAVSDK's set_rate_health asks for it
ID_EXTENDED_SYS_STATE = 245
ID_ADSB_VEHICLE = 246

ADSB_FLAGS_VALID = 1 | 2 | 4 | 8 | 16  # coords, altitude, heading, velocity, callsign
ADSB_ALTITUDE_TYPE_GEOMETRIC = 1

GPS_LOSS_DRIFT_M_S = 0.5  # how fast the estimate wanders while the GPS is lost
MAX_PEER_STREAM_HZ = 50.0
DEFAULT_STREAM_HZ = 1.0  # SET_MESSAGE_INTERVAL with interval 0 ("default rate")
BATTERY_FULL_V, BATTERY_EMPTY_V = 16.8, 14.0
BATTERY_ENDURANCE_S = 1500.0  # 25 minutes of hover


@dataclass(frozen=True)
class FakeApConfig:
    """Everything that makes one fake autopilot (see the CLI in :mod:`apfd.sim.fakeap`)."""

    sysid: int = 1
    origin_lat_deg: float = -35.363261  # ArduPilot SITL's default home (CMAC)
    origin_lon_deg: float = 149.165230
    origin_alt_m: float = 584.0
    start_yaw_deg: float = 353.0
    start_north_m: float = 0.0
    start_east_m: float = 0.0
    gps_error_m: float = 0.0
    seed: int = 0
    ekf_delay_s: float = 2.0
    gps_fix_delay_s: float = 0.0
    rate_hz: float = 50.0
    initial_mode: int = Mode.STABILIZE
    reboot_silence_s: float = 2.0
    ekf_failsafe_s: float = 0.0  # 0: no EKF failsafe on GPS loss
    params: model.VehicleParams = field(default_factory=lambda: model.DEFAULT_PARAMS)


@dataclass
class AdsbTrack:
    """A non-cooperative vehicle flying a constant velocity (NED about the origin)."""

    icao: int
    north_m: float
    east_m: float
    down_m: float
    vn: float
    ve: float
    vd: float
    callsign: str
    emitter_type: int
    squawk: int


class ControlError(ValueError):
    """A control request that cannot be carried out (the reply says why)."""


def _f(req: dict[str, Any], key: str, default: float | None = None) -> float:
    value = req.get(key, default)
    if value is None:
        raise ControlError(f"missing '{key}'")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ControlError(f"'{key}' must be a finite number, got {value!r}")
    return float(value)


class FakeAutopilot:
    """One simulated ArduCopter. All methods take the monotonic time ``now_s``."""

    def __init__(self, config: FakeApConfig, now_s: float, unix_offset_s: float = 0.0) -> None:
        self.config = config
        self.sysid = config.sysid
        self.params = config.params
        self.origin = GeoOrigin(config.origin_lat_deg, config.origin_lon_deg, config.origin_alt_m)
        self._unix_offset_s = unix_offset_s
        self._dt_s = 1.0 / config.rate_hz
        self._tx = M.MAVLink(None, srcSystem=config.sysid, srcComponent=1)
        self._rx = self._new_parser()
        self._rng = random.Random(config.seed ^ 0x5EED)
        self.state = model.initial_state(
            config.start_north_m, config.start_east_m, config.start_yaw_deg, config.initial_mode
        )
        self.gps_err = model.gps_error(config.gps_error_m, config.seed)
        self.adsb: dict[int, AdsbTrack] = {}
        self.counters: dict[str, int] = {
            "rx_packets": 0,
            "rx_messages": 0,
            "rx_bad": 0,
            "rx_ignored": 0,
            "rx_dropped_silent": 0,
            "commands": 0,
            "commands_unsupported": 0,
            "setpoints": 0,
            "setpoints_ignored": 0,
            "control_requests": 0,
            "control_errors": 0,
        }
        self._phys_t = now_s
        self._acc_n = self._acc_e = 0.0
        self._yaw_rate = 0.0
        self._armed_s = 0.0  # time armed, for the battery
        self._pending: list[bytes] = []  # messages to send at the next tick (e.g. HOME on change)
        self.shutdown_requested = False
        self._producer_table = self._producers()
        self._boot(now_s, ekf_instant=False)
        self._silent_until = now_s  # start talking at once
        self._gps_loss_until = -math.inf
        self._gps_loss_start = -math.inf
        self._drift_n = self._drift_e = 0.0
        self._drift_dir = (0.0, 0.0)
        self._reboot_end = -math.inf

    def _new_parser(self) -> Any:
        rx = M.MAVLink(None, srcSystem=self.config.sysid, srcComponent=1)
        rx.robust_parsing = True
        return rx

    # ------------------------------------------------------------------ boot and time

    def _boot(self, now_s: float, ekf_instant: bool) -> None:
        self._boot_s = now_s
        self._streams: dict[int, list[float]] = {}  # id -> [interval_s, next_due_s]
        self._next_heartbeat = now_s
        self._ekf_instant = ekf_instant
        self._home_set = ekf_instant and getattr(self, "_home_set", False)
        self._was_ready = self._home_set

    def time_boot_ms(self, now_s: float) -> int:
        return int((now_s - self._boot_s) * 1000.0) & 0xFFFFFFFF

    def unix_s(self, now_s: float) -> float:
        return now_s + self._unix_offset_s

    def is_silent(self, now_s: float) -> bool:
        """True during injected link silence and reboots: nothing in, nothing out."""
        return now_s < self._silent_until

    def gps_lost(self, now_s: float) -> bool:
        return now_s < self._gps_loss_until

    def gps_fix(self, now_s: float) -> bool:
        if self.gps_lost(now_s):
            return False
        return self._ekf_instant or now_s - self._boot_s >= self.config.gps_fix_delay_s

    def position_ok(self, now_s: float) -> bool:
        """The EKF has a position estimate (pre-arm "Need Position Estimate" passes)."""
        if not self.gps_fix(now_s):
            return False
        return self._ekf_instant or now_s - self._boot_s >= self.config.ekf_delay_s

    # ------------------------------------------------------------------ input

    def receive(self, data: bytes, now_s: float) -> list[bytes]:
        """One UDP datagram from the GCS side; returns the replies to send."""
        if self.is_silent(now_s):
            self.counters["rx_dropped_silent"] += 1
            return []
        self.counters["rx_packets"] += 1
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on garbage; count and drop
            self.counters["rx_bad"] += 1
            msgs = []
        if len(self._rx.buf) > self._rx.buf_index:
            # A UDP datagram carries whole packets: a torn tail is junk, and must not swallow
            # the start of the next datagram.
            self.counters["rx_bad"] += 1
            self._rx = self._new_parser()
        out: list[bytes] = []
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.counters["rx_bad"] += 1
                continue
            self.counters["rx_messages"] += 1
            try:
                out.extend(self._handle(msg, now_s))
            except Exception:  # a malformed field must never kill the autopilot
                self.counters["rx_bad"] += 1
        return out

    def _handle(self, msg: Any, now_s: float) -> list[bytes]:
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, 1):
                return []
            return self._command(msg, now_s)
        if kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            if msg.target_system not in (0, self.sysid):
                return []
            self._setpoint(msg, kind)
            return []
        if kind == "SET_MODE":
            if msg.target_system != self.sysid:
                return []
            result = self._try_set_mode(int(msg.custom_mode), now_s)
            return [self._ack(msg, 11, result)]
        if kind == "TIMESYNC":
            if msg.tc1 == 0:
                now_ns = int(self.unix_s(now_s) * 1e9)
                return [self._pack(self._tx.timesync_encode(now_ns, msg.ts1))]
            return []
        if kind != "HEARTBEAT":
            self.counters["rx_ignored"] += 1
        return []

    def _ack(self, msg: Any, command: int, result: int) -> bytes:
        return self._pack(
            self._tx.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _command(self, msg: Any, now_s: float) -> list[bytes]:
        self.counters["commands"] += 1
        cmd = int(msg.command)
        p1, p2 = float(msg.param1), float(msg.param2)
        p7 = float(msg.z) if msg.get_type() == "COMMAND_INT" else float(msg.param7)
        after: list[bytes] = []  # sent after the ACK (the requested message)
        texts: list[bytes] = []
        if cmd == CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(p1, p2, now_s, texts)
        elif cmd == CMD_DO_SET_MODE:
            result = self._try_set_mode(int(p2), now_s, texts)
        elif cmd == CMD_NAV_TAKEOFF:
            r = model.takeoff(self.state, p7)
            if r.accepted:
                self.state = r.state
                result = MAV_RESULT_ACCEPTED
            else:
                texts.append(self._text(MAV_SEVERITY_WARNING, r.refused or "Takeoff refused"))
                result = MAV_RESULT_FAILED
        elif cmd == CMD_NAV_LAND:
            result = self._try_set_mode(Mode.LAND, now_s, texts)
        elif cmd == CMD_NAV_RETURN_TO_LAUNCH:
            result = self._try_set_mode(Mode.RTL, now_s, texts)
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(p1), p2, now_s)
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p1)
            if msg_id in self._streams:
                interval_us = int(self._streams[msg_id][0] * 1e6)
            else:
                interval_us = 1_000_000 if msg_id == ID_HEARTBEAT else 0
            after.append(self._pack(self._tx.message_interval_encode(msg_id, interval_us)))
            result = MAV_RESULT_ACCEPTED
        elif cmd in (CMD_REQUEST_MESSAGE, CMD_GET_HOME_POSITION, CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = {CMD_GET_HOME_POSITION: ID_HOME_POSITION}.get(cmd, int(p1))
            if cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                msg_id = ID_AUTOPILOT_VERSION
            produced = self._produce(msg_id, now_s)
            if produced:
                after.extend(produced)
                result = MAV_RESULT_ACCEPTED
            else:
                result = MAV_RESULT_FAILED
        elif cmd == CMD_PREFLIGHT_REBOOT_SHUTDOWN and int(p1) == 1:
            if self.state.armed:
                texts.append(self._text(MAV_SEVERITY_WARNING, "Reboot: disarm first"))
                result = MAV_RESULT_FAILED
            else:
                result = MAV_RESULT_ACCEPTED
                ack = self._ack(msg, cmd, result)
                self.reboot(now_s)
                return [ack]
        else:
            self.counters["commands_unsupported"] += 1
            result = MAV_RESULT_UNSUPPORTED
        log.debug("command %d (%g, %g, %g) from %d/%d -> result %d", cmd, p1, p2, p7,
                  msg.get_srcSystem(), msg.get_srcComponent(), result)  # fmt: skip
        return [self._ack(msg, cmd, result), *texts, *after]

    def _arm_disarm(self, p1: float, p2: float, now_s: float, texts: list[bytes]) -> int:
        force = p2 in ARM_FORCE_MAGIC
        if p1 == 1.0:
            if self.state.armed:
                return MAV_RESULT_ACCEPTED
            if not force:
                if not self.gps_fix(now_s):
                    texts.append(self._text(MAV_SEVERITY_CRITICAL, "PreArm: Need 3D Fix"))
                    return MAV_RESULT_FAILED
                if not self.position_ok(now_s):
                    texts.append(
                        self._text(MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")
                    )
                    return MAV_RESULT_FAILED
            r = model.arm(self.state)
            if not r.accepted:
                texts.append(self._text(MAV_SEVERITY_CRITICAL, r.refused or "Arm: refused"))
                return MAV_RESULT_FAILED
            self.state = r.state
            self._home_set = True
            self._pending.append(b"HOME")  # ArduPilot announces the new home
            return MAV_RESULT_ACCEPTED
        if p1 == 0.0:
            r = model.disarm(self.state)
            if not r.accepted:
                texts.append(self._text(MAV_SEVERITY_WARNING, r.refused or "Disarm refused"))
                return MAV_RESULT_FAILED
            self.state = r.state
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_DENIED

    def _try_set_mode(self, mode: int, now_s: float, texts: list[bytes] | None = None) -> int:
        reason = self.set_mode(mode, now_s)
        if reason is None:
            return MAV_RESULT_ACCEPTED
        if texts is not None:
            texts.append(self._text(MAV_SEVERITY_WARNING, reason))
        return MAV_RESULT_FAILED

    def set_mode(self, mode: int, now_s: float) -> str | None:
        """Change mode as ArduCopter would; returns the refusal reason or None."""
        try:
            name = Mode(mode).name
        except ValueError:
            return f"Unknown mode {mode}"
        if mode in model.POSITION_MODES and not self.position_ok(now_s) and mode != self.state.mode:
            return f"Mode change to {name} failed: requires position"
        r = model.set_mode(self.state, mode)
        if r.accepted:
            self.state = r.state
        return r.refused

    def _set_interval(self, msg_id: int, interval_us: float, now_s: float) -> int:
        if msg_id == ID_HEARTBEAT:
            return MAV_RESULT_ACCEPTED  # always 1 Hz, as ArduPilot's heartbeat
        if msg_id not in self._producer_table:
            return MAV_RESULT_FAILED
        if interval_us < 0:
            self._streams.pop(msg_id, None)
            return MAV_RESULT_ACCEPTED
        interval_s = 1.0 / DEFAULT_STREAM_HZ if interval_us == 0 else interval_us * 1e-6
        interval_s = max(interval_s, 1.0 / MAX_PEER_STREAM_HZ)
        self._streams[msg_id] = [interval_s, now_s]
        return MAV_RESULT_ACCEPTED

    def _setpoint(self, msg: Any, kind: str) -> None:
        self.counters["setpoints"] += 1
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        frames = FRAMES_GLOBAL if kind == "SET_POSITION_TARGET_GLOBAL_INT" else FRAMES_NED | FRAMES_BODY
        velocity_only = (mask & TM_POS_IGNORE) == TM_POS_IGNORE and (mask & TM_VEL_IGNORE) == 0
        if frame not in frames or not velocity_only:
            self.counters["setpoints_ignored"] += 1  # positions and accelerations: not modelled
            return
        vn, ve, vd = float(msg.vx), float(msg.vy), float(msg.vz)
        if frame in FRAMES_BODY:
            yaw = math.radians(self.state.yaw_deg)
            vn, ve = vn * math.cos(yaw) - ve * math.sin(yaw), vn * math.sin(yaw) + ve * math.cos(yaw)
        yaw_deg = None if mask & TM_YAW_IGNORE else math.degrees(float(msg.yaw))
        r = model.set_velocity_setpoint(self.state, vn, ve, vd, yaw_deg)
        if r.accepted:
            self.state = r.state
        else:
            self.counters["setpoints_ignored"] += 1

    # ------------------------------------------------------------------ time passes

    def tick(self, now_s: float) -> list[bytes]:
        """Run physics up to ``now_s`` and return the messages due."""
        self.advance_physics(now_s)
        self._update_faults(now_s)
        out: list[bytes] = []
        ready = self.position_ok(now_s)
        if ready and not self._was_ready:
            self._home_set = True  # ArduPilot sets home when the EKF gets its origin
            out_text = self._text(MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
            self._pending.extend([out_text, b"HOME"])
        self._was_ready = ready
        if self.is_silent(now_s):
            self._pending.clear()
            return out
        for item in self._pending:
            out.extend(self._produce(ID_HOME_POSITION, now_s) if item == b"HOME" else [item])
        self._pending.clear()
        if now_s >= self._next_heartbeat:
            out.append(self._heartbeat())
            self._next_heartbeat = max(self._next_heartbeat + 1.0, now_s - 0.5)
        for msg_id, slot in list(self._streams.items()):
            interval_s, due = slot
            if now_s >= due:
                out.extend(self._produce(msg_id, now_s))
                slot[1] = due + interval_s if now_s - due < interval_s else now_s + interval_s
        return out

    def advance_physics(self, now_s: float) -> None:
        dt = self._dt_s
        steps = int((now_s - self._phys_t) / dt)
        if steps <= 0:
            return
        if steps > 25:  # fell far behind (suspended?): do not replay the gap at once
            self._phys_t = now_s - 25 * dt
            steps = 25
        p = self.params
        for _ in range(steps):
            before = self.state
            self.state = model.step(before, p, dt)
            self.gps_err = model.advance_gps_error(self.gps_err, dt)
            self._acc_n = (self.state.vn_m_s - before.vn_m_s) / dt
            self._acc_e = (self.state.ve_m_s - before.ve_m_s) / dt
            dyaw = (self.state.yaw_deg - before.yaw_deg + 180.0) % 360.0 - 180.0
            self._yaw_rate = math.radians(dyaw) / dt
            if self.state.armed:
                self._armed_s += dt
            for t in self.adsb.values():
                t.north_m += t.vn * dt
                t.east_m += t.ve * dt
                t.down_m += t.vd * dt
        self._phys_t += steps * dt
        if self.gps_lost(self._phys_t):
            self._drift_n += self._drift_dir[0] * GPS_LOSS_DRIFT_M_S * steps * dt
            self._drift_e += self._drift_dir[1] * GPS_LOSS_DRIFT_M_S * steps * dt

    def _update_faults(self, now_s: float) -> None:
        if self._reboot_end != -math.inf and now_s >= self._reboot_end:
            self._reboot_end = -math.inf
            self._boot(now_s, ekf_instant=self.state.in_air)
            self._pending.append(self._text(MAV_SEVERITY_INFO, "ArduCopter V4.6.0 (apfd fakeap)"))
        if not self.gps_lost(now_s) and (self._drift_n or self._drift_e):
            self._drift_n = self._drift_e = 0.0  # GPS back: the EKF snaps to it again
        fs = self.config.ekf_failsafe_s
        if (
            fs > 0.0
            and self.gps_lost(now_s)
            and now_s - self._gps_loss_start >= fs
            and self.state.in_air
            and self.state.mode in model.POSITION_MODES
        ):
            self.state = model.set_mode(self.state, Mode.LAND).state
            self._pending.append(self._text(MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode"))

    # ------------------------------------------------------------------ faults (control)

    def reboot(self, now_s: float) -> None:
        """Simulate the autopilot process restarting (see the module doc of fakeap)."""
        self._silent_until = now_s + self.config.reboot_silence_s
        self._reboot_end = self._silent_until
        self._streams = {}
        if self.state.in_air:
            # The vehicle keeps flying; the restarted autopilot holds position, still armed.
            self.state = model.set_mode(self.state, Mode.BRAKE).state
        else:
            self.state = replace(
                model.set_mode(self.state, self.config.initial_mode).state, armed=False
            )
            self._home_set = False
            self._was_ready = False
        self._boot_s = now_s  # time_boot_ms restarts; the EKF delay counts again on the ground

    def link_silence(self, seconds: float, now_s: float) -> None:
        self._silent_until = max(self._silent_until, now_s + seconds)

    def gps_loss(self, seconds: float, now_s: float) -> None:
        if seconds <= 0:
            self._gps_loss_until = -math.inf
            return
        if not self.gps_lost(now_s):
            self._gps_loss_start = now_s
            angle = self._rng.uniform(0.0, 2.0 * math.pi)
            self._drift_dir = (math.cos(angle), math.sin(angle))
        self._gps_loss_until = now_s + seconds

    def gps_degrade(self, error_m: float) -> None:
        old = self.gps_err
        if old.radius_m > 0 and error_m > 0:
            k = error_m / old.radius_m
            self.gps_err = replace(
                old,
                radius_m=error_m,
                north_m=old.north_m * k,
                east_m=old.east_m * k,
                drive_n_m=old.drive_n_m * k,
                drive_e_m=old.drive_e_m * k,
            )
        else:
            self.gps_err = model.gps_error(error_m, self.config.seed)

    # ------------------------------------------------------------------ control channel

    def control(self, req: Any, now_s: float) -> dict[str, Any]:
        """Handle one control request (a decoded JSON object); returns the reply object."""
        self.counters["control_requests"] += 1
        reply: dict[str, Any]
        try:
            if not isinstance(req, dict):
                raise ControlError("request must be a JSON object")
            cmd = req.get("cmd")
            handler = self._control_handlers().get(cmd) if isinstance(cmd, str) else None
            if handler is None:
                raise ControlError(f"unknown cmd {cmd!r}")
            reply = {"ok": True, **handler(req, now_s)}
        except ControlError as exc:
            self.counters["control_errors"] += 1
            reply = {"ok": False, "error": str(exc)}
        if isinstance(req, dict) and "id" in req:
            reply["id"] = req["id"]
        return reply

    def _control_handlers(self) -> dict[str, Callable[[dict[str, Any], float], dict[str, Any]]]:
        return {
            "set_mode": self._c_set_mode,
            "link_silence": self._c_link_silence,
            "gps_loss": self._c_gps_loss,
            "gps_degrade": self._c_gps_degrade,
            "reboot": self._c_reboot,
            "adsb": self._c_adsb,
            "adsb_remove": self._c_adsb_remove,
            "truth": lambda req, now: {"truth": self.truth(now)},
            "status": lambda req, now: self.status(now),
            "shutdown": self._c_shutdown,
        }

    def _c_set_mode(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        mode = req.get("mode")
        if isinstance(mode, str):
            try:
                mode = Mode[mode.upper()].value
            except KeyError:
                raise ControlError(f"unknown mode {mode!r}") from None
        if isinstance(mode, bool) or not isinstance(mode, int):
            raise ControlError("'mode' must be an ArduCopter mode number or name")
        reason = self.set_mode(mode, now_s)
        if reason is not None:
            raise ControlError(reason)
        return {"mode": self.state.mode}

    def _c_link_silence(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        seconds = _f(req, "seconds")
        if seconds < 0:
            raise ControlError("'seconds' must be >= 0")
        self.link_silence(seconds, now_s)
        return {"silent_until_s": round(self._silent_until - now_s, 3)}

    def _c_gps_loss(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        seconds = _f(req, "seconds")
        self.gps_loss(seconds, now_s)
        return {"gps_lost": self.gps_lost(now_s)}

    def _c_gps_degrade(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        error_m = _f(req, "error_m")
        if error_m < 0:
            raise ControlError("'error_m' must be >= 0")
        self.gps_degrade(error_m)
        return {"gps_error_m": error_m}

    def _c_reboot(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        self.reboot(now_s)
        return {"silent_s": self.config.reboot_silence_s, "in_air": self.state.in_air}

    def _c_adsb(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        icao = req.get("icao")
        if isinstance(icao, bool) or not isinstance(icao, int) or not 0 <= icao <= 0xFFFFFF:
            raise ControlError("'icao' must be an integer 0..0xFFFFFF")
        if "down_m" in req:
            down = _f(req, "down_m")
        else:
            down = self.origin.alt_m - _f(req, "alt_m")
        callsign = req.get("callsign", f"FAKE{icao % 10000:04d}")
        if not isinstance(callsign, str) or len(callsign) > 8 or not callsign.isascii():
            raise ControlError("'callsign' must be ASCII, at most 8 characters")
        track = AdsbTrack(
            icao,
            _f(req, "north_m"),
            _f(req, "east_m"),
            down,
            _f(req, "vn", 0.0),
            _f(req, "ve", 0.0),
            _f(req, "vd", 0.0),
            callsign,
            int(_f(req, "emitter_type", 1)),
            int(_f(req, "squawk", 1200)),
        )
        self.adsb[icao] = track
        return {"adsb": len(self.adsb)}

    def _c_adsb_remove(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        icao = req.get("icao")
        if icao == "all":
            self.adsb.clear()
        elif self.adsb.pop(icao, None) is None:  # type: ignore[arg-type]
            raise ControlError(f"no ADS-B vehicle {icao!r}")
        return {"adsb": len(self.adsb)}

    def _c_shutdown(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        self.shutdown_requested = True
        return {}

    # ------------------------------------------------------------------ views

    def reported_ned(self, now_s: float) -> tuple[float, float, float]:
        """The autopilot's position estimate: truth + GPS error (+ drift while GPS is lost)."""
        r = model.gps_reading(self.state, self.gps_err)
        return r.north_m + self._drift_n, r.east_m + self._drift_e, r.down_m

    def truth(self, now_s: float) -> dict[str, Any]:
        """The true state as one truth-file line (see :mod:`apfd.sim.fakeap`)."""
        s = self.state
        lat, lon, alt = self.origin.to_geodetic(s.north_m, s.east_m, s.down_m)
        return {
            "t_s": round(self.unix_s(now_s), 3),
            "sysid": self.sysid,
            "north_m": round(s.north_m, 4),
            "east_m": round(s.east_m, 4),
            "down_m": round(s.down_m, 4),
            "lat": round(lat, 9),
            "lon": round(lon, 9),
            "alt_m": round(alt, 4),
            "vn": round(s.vn_m_s, 4),
            "ve": round(s.ve_m_s, 4),
            "vd": round(s.vd_m_s, 4),
            "mode": s.mode,
            "armed": s.armed,
            "landed": s.landed,
        }

    def status(self, now_s: float) -> dict[str, Any]:
        names = {v: k for k, v in vars(M).items() if k.startswith("MAVLINK_MSG_ID_")}
        return {
            "sysid": self.sysid,
            "mode": self.state.mode,
            "mode_name": Mode(self.state.mode).name,
            "armed": self.state.armed,
            "landed": self.state.landed,
            "position_ok": self.position_ok(now_s),
            "gps_fix": self.gps_fix(now_s),
            "gps_lost": self.gps_lost(now_s),
            "gps_error_m": self.gps_err.radius_m,
            "silent": self.is_silent(now_s),
            "streams": {
                names.get(i, str(i)).removeprefix("MAVLINK_MSG_ID_"): round(1.0 / s[0], 3)
                for i, s in sorted(self._streams.items())
            },
            "adsb": sorted(self.adsb),
            "counters": dict(self.counters),
        }

    # ------------------------------------------------------------------ message producers

    def _pack(self, msg: Any) -> bytes:
        return msg.pack(self._tx)

    def _text(self, severity: int, text: str) -> bytes:
        return self._pack(self._tx.statustext_encode(severity, text.encode()[:50]))

    def _heartbeat(self) -> bytes:
        s = self.state
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        if s.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        status = MAV_STATE_ACTIVE if s.armed else MAV_STATE_STANDBY
        return self._pack(
            self._tx.heartbeat_encode(
                MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, base, s.mode, status, 3
            )
        )

    def _producers(self) -> dict[int, Callable[[float], list[Any]]]:
        return {
            ID_SYS_STATUS: self._m_sys_status,
            ID_SYSTEM_TIME: self._m_system_time,
            ID_GPS_RAW_INT: self._m_gps_raw_int,
            ID_ATTITUDE: self._m_attitude,
            ID_ATTITUDE_QUATERNION: self._m_attitude_quaternion,
            ID_LOCAL_POSITION_NED: self._m_local_position_ned,
            ID_GLOBAL_POSITION_INT: self._m_global_position_int,
            ID_GPS_GLOBAL_ORIGIN: self._m_gps_global_origin,
            ID_VFR_HUD: self._m_vfr_hud,
            ID_BATTERY_STATUS: self._m_battery_status,
            ID_AUTOPILOT_VERSION: self._m_autopilot_version,
            ID_HOME_POSITION: self._m_home_position,
            ID_EKF_STATUS_REPORT: self._m_ekf_status_report,
            ID_EXTENDED_SYS_STATE: self._m_extended_sys_state,
            ID_ADSB_VEHICLE: self._m_adsb_vehicles,
        }

    def _produce(self, msg_id: int, now_s: float) -> list[bytes]:
        if msg_id == ID_HEARTBEAT:
            return [self._heartbeat()]
        producer = self._producer_table.get(msg_id)
        if producer is None:
            return []
        return [self._pack(m) for m in producer(now_s)]

    def _m_sys_status(self, now_s: float) -> list[Any]:
        health = SENSORS_PRESENT & ~(S_GPS | S_PREARM | S_AHRS)
        if self.gps_fix(now_s):
            health |= S_GPS
        if self.position_ok(now_s):
            health |= S_PREARM | S_AHRS
        volts, remaining = self._battery()
        return [
            self._tx.sys_status_encode(
                SENSORS_PRESENT, SENSORS_PRESENT, health, 150, int(volts * 1000),
                self._current_ca(), remaining, 0, 0, 0, 0, 0, 0,
            )
        ]  # fmt: skip

    def _battery(self) -> tuple[float, int]:
        frac = max(0.0, 1.0 - self._armed_s / BATTERY_ENDURANCE_S)
        return BATTERY_EMPTY_V + (BATTERY_FULL_V - BATTERY_EMPTY_V) * frac, int(round(frac * 100))

    def _current_ca(self) -> int:
        return 1500 if self.state.in_air else (300 if self.state.armed else 50)

    def _m_system_time(self, now_s: float) -> list[Any]:
        return [self._tx.system_time_encode(int(self.unix_s(now_s) * 1e6), self.time_boot_ms(now_s))]

    def _m_gps_raw_int(self, now_s: float) -> list[Any]:
        s = self.state
        usec = int((now_s - self._boot_s) * 1e6)
        if not self.gps_fix(now_s):
            return [self._tx.gps_raw_int_encode(usec, 1, 0, 0, 0, 9999, 9999, 0, 0, 0)]
        r = model.gps_reading(s, self.gps_err)
        lat, lon, alt = self.origin.to_geodetic(r.north_m, r.east_m, r.down_m)
        speed = math.hypot(s.vn_m_s, s.ve_m_s)
        cog = int(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) % 360.0 * 100) if speed > 0.2 else 0
        h_acc_mm = int(max(300.0, self.gps_err.radius_m * 1000.0))
        return [
            self._tx.gps_raw_int_encode(
                usec, 3, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 121, 200,
                int(speed * 100), cog, 10, int(alt * 1000), h_acc_mm, 500, 100, 0, 0,
            )
        ]  # fmt: skip

    def _attitude(self) -> tuple[float, float, float]:
        yaw = math.radians(self.state.yaw_deg)
        fwd = self._acc_n * math.cos(yaw) + self._acc_e * math.sin(yaw)
        right = -self._acc_n * math.sin(yaw) + self._acc_e * math.cos(yaw)
        roll = math.atan2(right, 9.80665)
        pitch = -math.atan2(fwd, 9.80665)
        return roll, pitch, math.atan2(math.sin(yaw), math.cos(yaw))

    def _m_attitude(self, now_s: float) -> list[Any]:
        roll, pitch, yaw = self._attitude()
        return [self._tx.attitude_encode(self.time_boot_ms(now_s), roll, pitch, yaw, 0.0, 0.0, self._yaw_rate)]

    def _m_attitude_quaternion(self, now_s: float) -> list[Any]:
        roll, pitch, yaw = self._attitude()
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        q = (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
        return [self._tx.attitude_quaternion_encode(self.time_boot_ms(now_s), *q, 0.0, 0.0, self._yaw_rate)]

    def _m_local_position_ned(self, now_s: float) -> list[Any]:
        # ArduPilot's local frame is about the EKF origin: where this vehicle started.
        n, e, d = self.reported_ned(now_s)
        s = self.state
        return [
            self._tx.local_position_ned_encode(
                self.time_boot_ms(now_s), n - self.config.start_north_m,
                e - self.config.start_east_m, d, s.vn_m_s, s.ve_m_s, s.vd_m_s,
            )
        ]  # fmt: skip

    def _m_global_position_int(self, now_s: float) -> list[Any]:
        s = self.state
        n, e, d = self.reported_ned(now_s)
        lat, lon, alt = self.origin.to_geodetic(n, e, d)
        if not self.gps_fix(now_s) and not self._home_set:
            lat = lon = 0.0  # like SITL before its first fix
        rel_alt = s.home_down_m - d
        return [
            self._tx.global_position_int_encode(
                self.time_boot_ms(now_s), int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(round(alt * 1000)), int(round(rel_alt * 1000)), int(round(s.vn_m_s * 100)),
                int(round(s.ve_m_s * 100)), int(round(s.vd_m_s * 100)),
                int(round(s.yaw_deg * 100)) % 36000,
            )
        ]  # fmt: skip

    def _home_lla(self) -> tuple[float, float, float]:
        s = self.state
        return self.origin.to_geodetic(s.home_north_m, s.home_east_m, s.home_down_m)

    def _m_gps_global_origin(self, now_s: float) -> list[Any]:
        if not self._home_set:
            return []
        lat, lon, alt = self.origin.to_geodetic(self.config.start_north_m, self.config.start_east_m, 0.0)
        return [self._tx.gps_global_origin_encode(int(lat * 1e7), int(lon * 1e7), int(alt * 1000))]

    def _m_home_position(self, now_s: float) -> list[Any]:
        if not self._home_set:
            return []
        s = self.state
        lat, lon, alt = self._home_lla()
        return [
            self._tx.home_position_encode(
                int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                s.home_north_m - self.config.start_north_m,
                s.home_east_m - self.config.start_east_m, s.home_down_m,
                (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(self.unix_s(now_s) * 1e6),
            )
        ]  # fmt: skip

    def _m_vfr_hud(self, now_s: float) -> list[Any]:
        s = self.state
        _, _, alt = self.origin.to_geodetic(s.north_m, s.east_m, s.down_m)
        throttle = 40 if s.in_air else 0
        return [self._tx.vfr_hud_encode(s.speed_m_s, s.speed_m_s, int(s.yaw_deg) % 360, throttle, alt, -s.vd_m_s)]

    def _m_battery_status(self, now_s: float) -> list[Any]:
        volts, remaining = self._battery()
        cell_mv = int(volts * 1000 / 4)
        cells = [cell_mv] * 4 + [65535] * 6
        used_mah = int(self._armed_s / BATTERY_ENDURANCE_S * 5000)
        return [self._tx.battery_status_encode(0, 0, 1, 32767, cells, self._current_ca(), used_mah, -1, remaining)]

    def _m_autopilot_version(self, now_s: float) -> list[Any]:
        caps = 1 | 2 | 4 | 8 | 128 | 256 | 8192  # mission float/int, params, command_int, targets, mavlink2
        version = (4 << 24) | (6 << 16) | (0 << 8) | 0  # 4.6.0 dev
        zeros8 = [0] * 8
        return [
            self._tx.autopilot_version_encode(
                caps, version, 0, 0, 0, zeros8, zeros8, zeros8, 0x1209, 0x5740, self.sysid
            )
        ]

    def _m_ekf_status_report(self, now_s: float) -> list[Any]:
        if self.position_ok(now_s):
            flags = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT
                     | M.EKF_POS_HORIZ_REL | M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS
                     | M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS)  # fmt: skip
            pos_var = 0.05
        elif self.gps_lost(now_s) and self._home_set:
            # Dead reckoning: relative position only, variance growing towards failsafe (> 1).
            flags = M.EKF_ATTITUDE | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL | M.EKF_POS_VERT_ABS
            pos_var = min(2.0, 0.05 + 0.2 * (now_s - self._gps_loss_start))
        else:
            flags = M.EKF_ATTITUDE | M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS | M.EKF_CONST_POS_MODE
            pos_var = 1.0
        return [self._tx.ekf_status_report_encode(flags, 0.05, pos_var, 0.02, 0.03, 0.0, 0.0)]

    def _m_extended_sys_state(self, now_s: float) -> list[Any]:
        return [self._tx.extended_sys_state_encode(0, int(model.landed_state(self.state)))]

    def _m_adsb_vehicles(self, now_s: float) -> list[Any]:
        out = []
        for t in self.adsb.values():
            lat, lon, alt = self.origin.to_geodetic(t.north_m, t.east_m, t.down_m)
            speed = math.hypot(t.vn, t.ve)
            heading = int(math.degrees(math.atan2(t.ve, t.vn)) % 360.0 * 100) % 36000
            out.append(
                self._tx.adsb_vehicle_encode(
                    t.icao, int(round(lat * 1e7)), int(round(lon * 1e7)),
                    ADSB_ALTITUDE_TYPE_GEOMETRIC, int(round(alt * 1000)), heading,
                    min(int(round(speed * 100)), 65535), max(-32768, min(32767, int(round(-t.vd * 100)))),
                    t.callsign.encode(), t.emitter_type, 0, ADSB_FLAGS_VALID, t.squawk,
                )
            )  # fmt: skip
        return out
