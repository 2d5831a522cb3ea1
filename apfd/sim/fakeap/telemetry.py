"""The fake autopilot's telemetry producers: one MAVLink message (or none) per requested id.

:class:`TelemetryMixin` encodes what the vehicle reports (heartbeat, SYS_STATUS, GPS,
attitude, positions, home, battery, EKF status, ADS-B traffic) from the state of
:class:`apfd.sim.fakeap.autopilot.FakeAutopilot`.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from apfd.sim import model
from apfd.sim.fakeap.protocol import ADSB_FLAGS_VALID, SENSORS_PRESENT, M

BATTERY_FULL_V, BATTERY_EMPTY_V = 16.8, 14.0
BATTERY_ENDURANCE_S = 1500.0  # 25 minutes of hover


class TelemetryMixin:
    """MAVLink out: the messages the vehicle sends, on request or in its streams."""

    def _pack(self, msg: Any) -> bytes:
        return msg.pack(self._tx)

    def _text(self, severity: int, text: str) -> bytes:
        return self._pack(self._tx.statustext_encode(severity, text.encode()[:50]))

    def _heartbeat(self) -> bytes:
        s = self.state
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if s.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if s.armed else M.MAV_STATE_STANDBY
        return self._pack(
            self._tx.heartbeat_encode(
                M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, s.mode, status, 3
            )
        )

    def _producers(self) -> dict[int, Callable[[float], list[Any]]]:
        return {
            M.MAVLINK_MSG_ID_SYS_STATUS: self._m_sys_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self._m_system_time,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._m_gps_raw_int,
            M.MAVLINK_MSG_ID_ATTITUDE: self._m_attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._m_attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._m_local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._m_global_position_int,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._m_gps_global_origin,
            M.MAVLINK_MSG_ID_VFR_HUD: self._m_vfr_hud,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._m_battery_status,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._m_autopilot_version,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._m_home_position,
            M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: self._m_ekf_status_report,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._m_extended_sys_state,
            M.MAVLINK_MSG_ID_ADSB_VEHICLE: self._m_adsb_vehicles,
        }

    def _produce(self, msg_id: int, now_s: float) -> list[bytes]:
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return [self._heartbeat()]
        producer = self._producer_table.get(msg_id)
        if producer is None:
            return []
        return [self._pack(m) for m in producer(now_s)]

    def _m_sys_status(self, now_s: float) -> list[Any]:
        health = SENSORS_PRESENT & ~(M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_AHRS)
        if self.gps_fix(now_s):
            health |= M.MAV_SYS_STATUS_SENSOR_GPS
        if self.position_ok(now_s):
            health |= M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_AHRS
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
            return [self._tx.gps_raw_int_encode(usec, M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 9999, 9999, 0, 0, 0)]
        r = model.gps_reading(s, self.gps_err)
        lat, lon, alt = self.origin.to_geodetic(r.north_m, r.east_m, r.down_m)
        speed = math.hypot(s.vn_m_s, s.ve_m_s)
        cog = int(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) % 360.0 * 100) if speed > 0.2 else 0
        h_acc_mm = int(max(300.0, self.gps_err.radius_m * 1000.0))
        return [
            self._tx.gps_raw_int_encode(
                usec, M.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 121, 200,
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
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)  # fmt: skip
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
            speed = math.hypot(t.vn_m_s, t.ve_m_s)
            heading = int(math.degrees(math.atan2(t.ve_m_s, t.vn_m_s)) % 360.0 * 100) % 36000
            out.append(
                self._tx.adsb_vehicle_encode(
                    t.icao, int(round(lat * 1e7)), int(round(lon * 1e7)),
                    M.ADSB_ALTITUDE_TYPE_GEOMETRIC, int(round(alt * 1000)), heading,
                    min(int(round(speed * 100)), 65535), max(-32768, min(32767, int(round(-t.vd_m_s * 100)))),
                    t.callsign.encode(), t.emitter_type, 0, ADSB_FLAGS_VALID, t.squawk,
                )
            )  # fmt: skip
        return out
