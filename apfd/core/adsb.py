"""Beacon neighbours as ADSB_VEHICLE traffic for the ground station (and AP_Avoidance).

Pure: beacons and times in, MAVLink field values and decisions out. The daemon hands the
fields to MAVSDK's MAVLink pass-through; the flight-log export writes the same fields into
a .tlog.

ICAO addresses: sender id ``s`` (u16) is ICAO ``APFD_ICAO_BASE + s``, i.e. the block
``0xF10000..0xF1FFFF``: in the ``F`` range above ICAO's own special-use blocks, which (as
we read ICAO Annex 10 Vol. III, Table 9-1) is allocated to no state, so no real transponder
should use it; apfd owns it inside a swarm. Traffic in this block that comes back in
(ArduPilot SITL never sent it back to the companion in tools/sitl-gcs-routing, but a MAVLink
router or a second companion could) is apfd's own and is dropped on the way in (:func:`is_apfd_icao`): the beacons already carry it,
fresher and authenticated.

Rate: each neighbour at most ``per_vehicle_hz`` and all of them together at most
``total_hz`` (:class:`AdsbSchedule`), the longest-waiting first, so a telemetry radio
(57.6 kbit/s, shared with the autopilot's own streams) never carries more than a few
hundred bytes a second of it: 38 bytes of payload (50 on the wire) per message, so the
daemon's default of 5 a second (``gcs.adsb_total_hz``) is 250 B/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from apfd.core.beacon import Beacon

__all__ = ["APFD_ICAO_BASE", "APFD_ICAO_LAST", "icao_of", "is_apfd_icao", "sender_of", "callsign_of",
           "heading_cdeg", "adsb_fields", "beacon_adsb_fields", "AdsbSchedule", "ADSB_ID_BASE"]

APFD_ICAO_BASE: Final = 0xF10000
APFD_ICAO_LAST: Final = APFD_ICAO_BASE + 0xFFFF
# In the controller, ADS-B traffic is neighbour id ADSB_ID_BASE + ICAO: above every beacon sender id.
ADSB_ID_BASE: Final = 1_000_000

# MAVLink enums (common.xml), by value so this module needs no pymavlink.
ALTITUDE_GEOMETRIC: Final = 1  # ADSB_ALTITUDE_TYPE_GEOMETRIC: GPS altitude (AMSL), as beacons carry
EMITTER_UAV: Final = 14  # ADSB_EMITTER_TYPE_UAV
FLAG_COORDS, FLAG_ALTITUDE, FLAG_HEADING, FLAG_VELOCITY, FLAG_CALLSIGN = 1, 2, 4, 8, 16
FLAG_VERTICAL_VELOCITY = 128
HEADING_MIN_SPEED_M_S: Final = 0.5  # slower than this, the velocity's direction is noise


def icao_of(sender_id: int) -> int:
    if type(sender_id) is not int or not 0 <= sender_id <= 0xFFFF:
        raise ValueError(f"sender id must be an integer 0..65535, got {sender_id!r}")
    return APFD_ICAO_BASE + sender_id


def is_apfd_icao(icao_address: int) -> bool:
    """True for apfd's own block: traffic that came from an apfd beacon, never an intruder."""
    return APFD_ICAO_BASE <= icao_address <= APFD_ICAO_LAST


def sender_of(icao_address: int) -> int | None:
    return icao_address - APFD_ICAO_BASE if is_apfd_icao(icao_address) else None


def callsign_of(sender_id: int) -> str:
    return f"APFD{sender_id}"  # at most 9 characters: ADSB_VEHICLE.callsign is char[9]


def heading_cdeg(vn_m_s: float, ve_m_s: float) -> int:
    """Course over ground in centidegrees 0..35999 (clockwise from north)."""
    return round(math.degrees(math.atan2(ve_m_s, vn_m_s)) * 100) % 36000


def adsb_fields(icao_address: int, callsign: str, lat_deg: float, lon_deg: float, alt_m: float,
                vel_ned_m_s: tuple[float, float, float], age_s: float) -> dict[str, int | str]:
    """ADSB_VEHICLE field values (MAVLink names and units)."""
    vn, ve, vd = vel_ned_m_s
    speed = math.hypot(vn, ve)
    flags = FLAG_COORDS | FLAG_ALTITUDE | FLAG_VELOCITY | FLAG_CALLSIGN | FLAG_VERTICAL_VELOCITY
    heading = 0
    if speed >= HEADING_MIN_SPEED_M_S:
        flags |= FLAG_HEADING
        heading = heading_cdeg(vn, ve)
    return {
        "ICAO_address": icao_address,
        "lat": round(lat_deg * 1e7),
        "lon": round(lon_deg * 1e7),
        "altitude_type": ALTITUDE_GEOMETRIC,
        "altitude": round(alt_m * 1000),  # mm
        "heading": heading,  # cdeg
        "hor_velocity": min(65535, round(speed * 100)),  # cm/s
        "ver_velocity": max(-32767, min(32767, round(-vd * 100))),  # cm/s, up positive
        "callsign": callsign,
        "emitter_type": EMITTER_UAV,
        "tslc": max(0, min(255, int(age_s))),  # s since last communication
        "flags": flags,
        "squawk": 0,
    }


def beacon_adsb_fields(beacon: Beacon, age_s: float) -> dict[str, int | str]:
    """ADSB_VEHICLE for one neighbour's latest beacon."""
    return adsb_fields(icao_of(beacon.sender_id), callsign_of(beacon.sender_id), beacon.lat_deg, beacon.lon_deg,
                       beacon.alt_m, beacon.vel_ned_m_s, age_s)


@dataclass
class AdsbSchedule:
    """Which neighbours to send now: each at most ``per_vehicle_hz``, all at most ``total_hz``.

    Time is an argument (``now_s``, any monotonic clock). ``due`` returns the ids to send,
    longest-waiting first, and marks them sent; ids no longer offered are forgotten.
    """

    per_vehicle_hz: float = 1.0
    total_hz: float = 5.0

    def __post_init__(self) -> None:
        if not (self.per_vehicle_hz > 0 and self.total_hz > 0):
            raise ValueError("ADS-B rates must be > 0")
        self._last_sent_s: dict[int, float] = {}
        self._budget = 0.0  # messages we may send now (token bucket, at most one second's worth)
        self._budget_t_s: float | None = None

    def due(self, now_s: float, ids: list[int]) -> list[int]:
        if self._budget_t_s is None:
            self._budget = self.total_hz
        else:
            self._budget = min(self.total_hz, self._budget + (now_s - self._budget_t_s) * self.total_hz)
        self._budget_t_s = now_s
        offered = set(ids)
        for gone in [i for i in self._last_sent_s if i not in offered]:
            del self._last_sent_s[gone]
        period = 1.0 / self.per_vehicle_hz
        waiting = sorted((self._last_sent_s.get(i, -math.inf), i) for i in offered
                         if now_s - self._last_sent_s.get(i, -math.inf) >= period)
        out = [i for _, i in waiting[: int(self._budget)]]
        for i in out:
            self._last_sent_s[i] = now_s
        self._budget -= len(out)
        return out
