"""Writing MAVLink telemetry logs (``.tlog``), the format :mod:`apfd.replay.tlog` reads.

A tlog is a sequence of frames: an 8-byte big-endian timestamp (microseconds since the Unix
epoch) followed by one MAVLink packet. Mission Planner, MAVExplorer and QGroundControl's
replay open it. Packets are MAVLink 2 (ardupilotmega dialect), each with the system and
component id of whoever "sent" it, so one file can hold a whole swarm. Every frame is
flushed to the kernel as it is written: a killed writer loses nothing but a torn last frame,
which the readers skip.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path
from typing import Any

from apfd.core.adsb import heading_cdeg
from apfd.core.beacon import Beacon, Status

__all__ = ["TlogWriter", "global_position_int_fields", "heartbeat_fields", "beacon_position_fields",
           "COMPANION_COMPONENT"]

COMPANION_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: what a companion computer uses
_TIMESTAMP = struct.Struct(">Q")
_TEXT_FIELDS = {"callsign", "name", "text"}  # char[] fields: pymavlink wants bytes


def _dialect():
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


class TlogWriter:
    """Append MAVLink messages with timestamps to a .tlog file."""

    def __init__(self, path: str | Path) -> None:
        self._m = _dialect()
        self.path = Path(path)
        self._file = open(self.path, "wb", buffering=0)  # unbuffered: each frame reaches the kernel whole
        self._mav = self._m.MAVLink(None, srcSystem=255, srcComponent=COMPANION_COMPONENT)
        self._seq: dict[tuple[int, int], int] = {}
        self.frames = 0

    def write(self, message: str, fields: dict[str, Any], t_unix_s: float, src_system: int,
              src_component: int = COMPANION_COMPONENT) -> None:
        """One message ``message`` (e.g. ``"GLOBAL_POSITION_INT"``) with MAVLink field values."""
        cls = getattr(self._m, f"MAVLink_{message.lower()}_message")
        values = {k: (v.encode("utf-8") if k in _TEXT_FIELDS and isinstance(v, str) else v)
                  for k, v in fields.items()}
        msg = cls(**values)
        mav = self._mav
        mav.srcSystem, mav.srcComponent = src_system, src_component
        key = (src_system, src_component)
        mav.seq = self._seq.get(key, 0)  # a sequence per sender, as each real sender keeps its own
        packet = msg.pack(mav)
        self._seq[key] = (mav.seq + 1) % 256
        self._file.write(_TIMESTAMP.pack(int(round(t_unix_s * 1e6))) + packet)
        self.frames += 1

    def close(self) -> None:
        if not self._file.closed:
            os.fsync(self._file.fileno())
            self._file.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def global_position_int_fields(time_boot_ms: int, lat_deg: float, lon_deg: float, alt_m: float,
                               relative_alt_m: float, vel_ned_m_s: tuple[float, float, float]) -> dict[str, int]:
    vn, ve, vd = vel_ned_m_s
    hdg = heading_cdeg(vn, ve) if math.hypot(vn, ve) >= 0.5 else 65535  # 65535: unknown
    return {"time_boot_ms": int(time_boot_ms) % (1 << 32), "lat": round(lat_deg * 1e7), "lon": round(lon_deg * 1e7),
            "alt": round(alt_m * 1000), "relative_alt": round(relative_alt_m * 1000),
            "vx": round(vn * 100), "vy": round(ve * 100), "vz": round(vd * 100), "hdg": hdg}


def heartbeat_fields(flags: Status | None = None, custom_mode: int = 0) -> dict[str, int]:
    """A quadrotor's HEARTBEAT (ArduPilot), armed bit from the beacon flags."""
    armed = 128 if flags is not None and flags & Status.ARMED else 0
    return {"type": 2, "autopilot": 3, "base_mode": 1 | armed, "custom_mode": custom_mode,
            "system_status": 4 if flags is not None and flags & Status.IN_AIR else 3, "mavlink_version": 3}


def beacon_position_fields(beacon: Beacon, relative_alt_m: float) -> dict[str, int]:
    return global_position_int_fields(beacon.timestamp_us // 1000, beacon.lat_deg, beacon.lon_deg, beacon.alt_m,
                                      relative_alt_m, beacon.vel_ned_m_s)
