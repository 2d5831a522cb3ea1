"""Who is around at a tick: the neighbour table, silent vehicles and ADS-B traffic, assembled
into the controller's :class:`~apfd.core.state.NeighborState` tuple (pure; time is an argument).

The daemon assembles with :func:`assemble`; the fast engine (:mod:`apfd.sim.fast`), whose
beacons are already in the NED frame, builds each neighbour with the same
:func:`neighbor_state` and :func:`neighbor_kind`, so both give the controller the same inputs.

Order: the table's snapshot (by sender id), then silent vehicles, then ADS-B traffic.
"""

from __future__ import annotations

import math
from collections.abc import Container, Iterable, Mapping
from typing import Protocol

from apfd.core.adsb import ADSB_ID_BASE
from apfd.core.beacon import Beacon, Status
from apfd.core.geo import GeoOrigin
from apfd.core.state import NeighborState

ADSB_TIMEOUT_S = 10.0  # ADS-B traffic not heard for this long is dropped


class NedBeacon(Protocol):
    """A beacon's position and velocity in our NED frame (metres, m/s)."""

    sender_id: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


class AdsbReport(Protocol):
    """One ADS-B vehicle as the autopilot reports it (ADSB_VEHICLE)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    heading_deg: float
    horizontal_speed_m_s: float
    vertical_speed_m_s: float
    rx_s: float  # when it arrived (monotonic seconds)


def neighbor_kind(not_avoiding: bool, silent: bool = False) -> str:
    """``noncoop`` for a vehicle that will not give way (its beacon's PILOT flag says it is not
    avoiding, or it has gone silent), ``beacon`` for a cooperative one."""
    return "noncoop" if not_avoiding or silent else "beacon"


def neighbor_state(b: NedBeacon, age_s: float, kind: str) -> NeighborState:
    """The controller's view of one beacon (already in our NED frame), ``age_s`` old."""
    return NeighborState(b.sender_id, b.north_m, b.east_m, b.down_m, b.vn_m_s, b.ve_m_s, b.vd_m_s, age_s, kind)


def beacon_state(b: Beacon, origin: GeoOrigin, age_s: float, kind: str) -> NeighborState:
    """A received (geodetic) beacon as the controller's view of it, in the NED frame about
    ``origin``: the same numbers :func:`neighbor_state` gives for a beacon already in NED."""
    n, e, d = origin.to_ned(b.lat_deg, b.lon_deg, b.alt_m)
    vn, ve, vd = b.vel_ned_m_s
    return NeighborState(b.sender_id, n, e, d, vn, ve, vd, age_s, kind)


def adsb_state(icao: int, a: AdsbReport, age_s: float, origin: GeoOrigin) -> NeighborState:
    """ADS-B traffic (non-cooperative) as a neighbour, id above every beacon sender id."""
    n, e, d = origin.to_ned(a.lat_deg, a.lon_deg, a.alt_m)
    h = math.radians(a.heading_deg)
    return NeighborState(ADSB_ID_BASE + icao, n, e, d, a.horizontal_speed_m_s * math.cos(h),
                         a.horizontal_speed_m_s * math.sin(h), -a.vertical_speed_m_s, age_s, "adsb")


class SilentNeighbors:
    """Vehicles whose beacons stopped while they were in the air: kept in mind (and fed to the
    controller with their growing age) for ``memory_s``, so that the safe preset keeps its
    caution past the table's timeout. Off (``enabled=False``) for a preset without one."""

    def __init__(self, memory_s: float, enabled: bool = True) -> None:
        self.memory_s = memory_s
        self.enabled = enabled
        self.entries: dict[int, tuple[Beacon, float]] = {}  # sender id -> (last beacon, receive time)

    def update(self, expired: Iterable[tuple[Beacon, float]], heard: Container[int],
               now_s: float) -> list[tuple[Beacon, float]]:
        """Take in the table's newly expired entries; forget those heard again (``heard``: the
        table's sender ids) or silent longer than ``memory_s``. Returns the newly silent."""
        new = []
        for b, rx_s in expired:
            if self.enabled and b.flags & Status.IN_AIR and not b.flags & Status.LANDED:
                self.entries[b.sender_id] = (b, rx_s)
                new.append((b, rx_s))
        for sid, (_, rx_s) in list(self.entries.items()):
            if sid in heard or now_s - rx_s > self.memory_s:
                del self.entries[sid]
        return new

    def __bool__(self) -> bool:
        return bool(self.entries)

    def ids(self) -> list[int]:
        return sorted(self.entries)


def assemble(snapshot: Iterable[tuple[Beacon, float]], silent: SilentNeighbors,
             adsb: Mapping[int, AdsbReport], origin: GeoOrigin,
             now_s: float) -> tuple[tuple[NeighborState, ...], list[int]]:
    """Every known vehicle in our NED frame with the age of what we know of it: the table's
    ``snapshot`` (beacon, age), the silent ones, the ADS-B traffic. Returns the neighbours and
    the ADS-B ids past :data:`ADSB_TIMEOUT_S` (for the caller to drop)."""
    out = [beacon_state(b, origin, age_s, neighbor_kind(bool(b.flags & Status.PILOT))) for b, age_s in snapshot]
    out += [beacon_state(b, origin, now_s - rx_s, neighbor_kind(True, silent=True))
            for b, rx_s in silent.entries.values()]
    stale = []
    for icao, a in adsb.items():
        age_s = now_s - a.rx_s
        if age_s > ADSB_TIMEOUT_S:
            stale.append(icao)
            continue
        out.append(adsb_state(icao, a, age_s, origin))
    return tuple(out), stale
