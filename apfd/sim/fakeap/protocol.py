"""The fake autopilot's MAVLink side: the constants it speaks and what it does with what it hears.

:class:`ProtocolMixin` parses datagrams (COMMAND_LONG / COMMAND_INT, SET_MODE, setpoints,
TIMESYNC) and answers; it is one part of :class:`apfd.sim.fakeap.autopilot.FakeAutopilot`,
whose state it reads and changes. The behaviour on the wire is described in
:mod:`apfd.sim.fakeap`.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from apfd.shell import logsetup
from apfd.sim import model
from apfd.sim.fakeap import gcs
from apfd.sim.model import Mode

M = mavlink2
log = logsetup.get("apfd.fakeap")

# --- MAVLink: every id, enum and flag comes from pymavlink's dialect (M.*); these are the
# combinations of them the fake uses.
SENSORS_PRESENT = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)  # fmt: skip
ARM_FORCE_MAGIC = (2989.0, 21196.0)  # ARM_DISARM param2 that skips the pre-arm checks (ArduPilot)

# SET_POSITION_TARGET_* type_mask bits and frames.
TM_POS_IGNORE = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_Z_IGNORE)  # fmt: skip
TM_VEL_IGNORE = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)  # fmt: skip
FRAMES_NED = frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED})
FRAMES_BODY = frozenset({M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD})  # rotate by yaw
FRAMES_GLOBAL = frozenset({  # velocities are NED in the global frames
    M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})

ADSB_FLAGS_VALID = (M.ADSB_FLAGS_VALID_COORDS | M.ADSB_FLAGS_VALID_ALTITUDE | M.ADSB_FLAGS_VALID_HEADING
                    | M.ADSB_FLAGS_VALID_VELOCITY | M.ADSB_FLAGS_VALID_CALLSIGN)  # fmt: skip

MAX_PEER_STREAM_HZ = 50.0
DEFAULT_STREAM_HZ = 1.0  # SET_MESSAGE_INTERVAL with interval 0 ("default rate")


class ProtocolMixin:
    """MAVLink in: parse, dispatch commands and setpoints, acknowledge."""

    def _new_parser(self) -> Any:
        rx = M.MAVLink(None, srcSystem=self.config.sysid, srcComponent=M.MAV_COMP_ID_AUTOPILOT1)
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
                gcs.on_companion_message(self, msg)  # ArduPilot's routing to the GCS link
                out.extend(self._handle(msg, now_s))
            except Exception:  # a malformed field must never kill the autopilot
                self.counters["rx_bad"] += 1
        return out

    def _handle(self, msg: Any, now_s: float) -> list[bytes]:
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, self.sysid) or msg.target_component not in (
                    M.MAV_COMP_ID_ALL, M.MAV_COMP_ID_AUTOPILOT1):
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
            return [self._ack(msg, M.MAVLINK_MSG_ID_SET_MODE, result)]  # the ACK names the message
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
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(p1, p2, now_s, texts)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            result = self._try_set_mode(int(p2), now_s, texts)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            r = model.takeoff(self.state, p7)
            if r.accepted:
                self.state = r.state
                result = M.MAV_RESULT_ACCEPTED
            else:
                texts.append(self._text(M.MAV_SEVERITY_WARNING, r.refused or "Takeoff refused"))
                result = M.MAV_RESULT_FAILED
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = self._try_set_mode(Mode.LAND, now_s, texts)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._try_set_mode(Mode.RTL, now_s, texts)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(p1), p2, now_s)
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p1)
            if msg_id in self._streams:
                interval_us = int(self._streams[msg_id][0] * 1e6)
            else:
                interval_us = 1_000_000 if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT else 0
            after.append(self._pack(self._tx.message_interval_encode(msg_id, interval_us)))
            result = M.MAV_RESULT_ACCEPTED
        elif cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = {M.MAV_CMD_GET_HOME_POSITION: M.MAVLINK_MSG_ID_HOME_POSITION}.get(cmd, int(p1))
            if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                msg_id = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            produced = self._produce(msg_id, now_s)
            if produced:
                after.extend(produced)
                result = M.MAV_RESULT_ACCEPTED
            else:
                result = M.MAV_RESULT_FAILED
        elif cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and int(p1) == 1:
            if self.state.armed:
                texts.append(self._text(M.MAV_SEVERITY_WARNING, "Reboot: disarm first"))
                result = M.MAV_RESULT_FAILED
            else:
                result = M.MAV_RESULT_ACCEPTED
                ack = self._ack(msg, cmd, result)
                self.reboot(now_s)
                return [ack]
        else:
            self.counters["commands_unsupported"] += 1
            result = M.MAV_RESULT_UNSUPPORTED
        log.debug("command", command=cmd, param1=p1, param2=p2, param7=p7, src_system=msg.get_srcSystem(),
                  src_component=msg.get_srcComponent(), result=result)
        return [self._ack(msg, cmd, result), *texts, *after]

    def _arm_disarm(self, p1: float, p2: float, now_s: float, texts: list[bytes]) -> int:
        force = p2 in ARM_FORCE_MAGIC
        if p1 == 1.0:
            if self.state.armed:
                return M.MAV_RESULT_ACCEPTED
            if not force:
                if not self.gps_fix(now_s):
                    texts.append(self._text(M.MAV_SEVERITY_CRITICAL, "PreArm: Need 3D Fix"))
                    return M.MAV_RESULT_FAILED
                if not self.position_ok(now_s):
                    texts.append(
                        self._text(M.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")
                    )
                    return M.MAV_RESULT_FAILED
            r = model.arm(self.state)
            if not r.accepted:
                texts.append(self._text(M.MAV_SEVERITY_CRITICAL, r.refused or "Arm: refused"))
                return M.MAV_RESULT_FAILED
            self.state = r.state
            self._home_set = True
            self._pending.append(b"HOME")  # ArduPilot announces the new home
            return M.MAV_RESULT_ACCEPTED
        if p1 == 0.0:
            r = model.disarm(self.state)
            if not r.accepted:
                texts.append(self._text(M.MAV_SEVERITY_WARNING, r.refused or "Disarm refused"))
                return M.MAV_RESULT_FAILED
            self.state = r.state
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _try_set_mode(self, mode: int, now_s: float, texts: list[bytes] | None = None) -> int:
        reason = self.set_mode(mode, now_s)
        if reason is None:
            return M.MAV_RESULT_ACCEPTED
        if texts is not None:
            texts.append(self._text(M.MAV_SEVERITY_WARNING, reason))
        return M.MAV_RESULT_FAILED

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
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return M.MAV_RESULT_ACCEPTED  # always 1 Hz, as ArduPilot's heartbeat
        if msg_id not in self._producer_table:
            return M.MAV_RESULT_FAILED
        if interval_us < 0:
            self._streams.pop(msg_id, None)
            return M.MAV_RESULT_ACCEPTED
        interval_s = 1.0 / DEFAULT_STREAM_HZ if interval_us == 0 else interval_us * 1e-6
        interval_s = max(interval_s, 1.0 / MAX_PEER_STREAM_HZ)
        self._streams[msg_id] = [interval_s, now_s]
        return M.MAV_RESULT_ACCEPTED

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
        yaw_deg = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE else math.degrees(float(msg.yaw))
        r = model.set_velocity_setpoint(self.state, vn, ve, vd, yaw_deg)
        if r.accepted:
            self.state = r.state
        else:
            self.counters["setpoints_ignored"] += 1
