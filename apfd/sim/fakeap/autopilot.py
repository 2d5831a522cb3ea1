"""The fake ArduCopter's brain, sans I/O: MAVLink bytes and control requests in, bytes out.

:class:`FakeAutopilot` owns the vehicle (:mod:`apfd.sim.model`), the MAVLink protocol state
(stream intervals, home, pre-arm checks) and the injected faults. It never reads a clock or
touches a socket: :mod:`apfd.sim.fakeap.main` feeds it datagrams and the monotonic time, and
sends what it returns. Its parts: :mod:`~apfd.sim.fakeap.protocol` (MAVLink in),
:mod:`~apfd.sim.fakeap.telemetry` (MAVLink out), :mod:`~apfd.sim.fakeap.faults` and
:mod:`~apfd.sim.fakeap.control`; this module holds the state, the clock views and physics.
The behaviour on the wire is described in :mod:`apfd.sim.fakeap`.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Any

from apfd.core.geo import GeoOrigin
from apfd.sim import model
from apfd.sim.fakeap.control import AdsbTrack, ControlMixin
from apfd.sim.fakeap.faults import GPS_LOSS_DRIFT_M_S, FaultsMixin
from apfd.sim.fakeap.protocol import M, ProtocolMixin
from apfd.sim.fakeap.telemetry import TelemetryMixin
from apfd.sim.model import Mode


@dataclass(frozen=True)
class FakeApConfig:
    """Everything that makes one fake autopilot (see the CLI in :mod:`apfd.sim.fakeap.main`)."""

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
    echo_adsb: bool = False  # the companion's ADSB_VEHICLE comes back to it (see fakeap.gcs)
    params: model.VehicleParams = field(default_factory=lambda: model.DEFAULT_PARAMS)


class FakeAutopilot(ProtocolMixin, TelemetryMixin, FaultsMixin, ControlMixin):
    """One simulated ArduCopter. All methods take the monotonic time ``now_s``."""

    def __init__(self, config: FakeApConfig, now_s: float, unix_offset_s: float = 0.0) -> None:
        self.config = config
        self.sysid = config.sysid
        self.params = config.params
        self.origin = GeoOrigin(config.origin_lat_deg, config.origin_lon_deg, config.origin_alt_m)
        self._unix_offset_s = unix_offset_s
        self._dt_s = 1.0 / config.rate_hz
        self._tx = M.MAVLink(None, srcSystem=config.sysid, srcComponent=M.MAV_COMP_ID_AUTOPILOT1)
        self._rx = self._new_parser()
        self._rng = random.Random(config.seed ^ 0x5EED)
        self.state = model.initial_state(
            config.start_north_m, config.start_east_m, config.start_yaw_deg, config.initial_mode
        )
        self.gps_err = model.gps_error(config.gps_error_m, config.seed)
        self.adsb: dict[int, AdsbTrack] = {}
        self.routed: list[bytes] = []  # the companion's untargeted messages, for the GCS link (fakeap.gcs)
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

    def tick(self, now_s: float) -> list[bytes]:
        """Run physics up to ``now_s`` and return the messages due."""
        self.advance_physics(now_s)
        self._update_faults(now_s)
        out: list[bytes] = []
        ready = self.position_ok(now_s)
        if ready and not self._was_ready:
            self._home_set = True  # ArduPilot sets home when the EKF gets its origin
            out_text = self._text(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
            self._pending.extend([out_text, b"HOME"])
        self._was_ready = ready
        if self.is_silent(now_s):
            self._pending.clear()
            return out
        for item in self._pending:
            out.extend(self._produce(M.MAVLINK_MSG_ID_HOME_POSITION, now_s) if item == b"HOME" else [item])
        self._pending.clear()
        if now_s >= self._next_heartbeat:
            out.append(self._heartbeat())
            self._next_heartbeat = max(self._next_heartbeat + 1.0, now_s - 0.5)
        for msg_id, slot in list(self._streams.items()):
            interval_s, due = slot
            if now_s >= due:
                out.extend(self._produce(msg_id, now_s))
                slot[1] = self.next_slot_s(now_s, interval_s)
        return out

    def next_slot_s(self, now_s: float, interval_s: float) -> float:
        """The first instant after ``now_s`` on the stream's grid, ``boot + k * interval_s``.
        Streams on one grid (10 Hz position, 2 Hz status, 1 Hz heartbeat) fall due together,
        as ArduPilot's scheduler sends what is due in one loop: one wake-up for all of them,
        not one per stream at phases set by when each was asked for."""
        return self._boot_s + (math.floor((now_s - self._boot_s) / interval_s) + 1) * interval_s

    def next_due_s(self) -> float:
        """When :meth:`tick` next has a message to send (heartbeat or a requested stream)."""
        return min([self._next_heartbeat] + [slot[1] for slot in self._streams.values()])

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
                t.north_m += t.vn_m_s * dt
                t.east_m += t.ve_m_s * dt
                t.down_m += t.vd_m_s * dt
        self._phys_t += steps * dt
        if self.gps_lost(self._phys_t):
            self._drift_n += self._drift_dir[0] * GPS_LOSS_DRIFT_M_S * steps * dt
            self._drift_e += self._drift_dir[1] * GPS_LOSS_DRIFT_M_S * steps * dt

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
            "vn_m_s": round(s.vn_m_s, 4),
            "ve_m_s": round(s.ve_m_s, 4),
            "vd_m_s": round(s.vd_m_s, 4),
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
