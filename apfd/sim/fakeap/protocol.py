"""The fake autopilot's MAVLink side: the constants it speaks and what it does with what it hears.

:class:`ProtocolMixin` parses datagrams (COMMAND_LONG / COMMAND_INT, SET_MODE, setpoints,
TIMESYNC) and answers; it is one part of :class:`apfd.sim.fakeap.autopilot.FakeAutopilot`,
whose state it reads and changes. The behaviour on the wire is described in
:mod:`apfd.sim.fakeap`.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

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

MAX_PEER_STREAM_HZ = 50.0
DEFAULT_STREAM_HZ = 1.0  # SET_MESSAGE_INTERVAL with interval 0 ("default rate")


class ProtocolMixin:
    """MAVLink in: parse, dispatch commands and setpoints, acknowledge."""

    def _new_parser(self) -> Any:
        rx = M.MAVLink(None, srcSystem=self.config.sysid, srcComponent=1)
        rx.robust_parsing = True
        return rx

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
