"""The swarm picture: what the ground monitor shows, computed from the neighbour table.

Pure: a snapshot of :class:`apfd.core.neighbors.NeighborTable` (``(beacon, age_s)`` pairs)
and the monitor's parameters in, one :class:`Picture` value out. No clock, socket or file:
the terminal view, the web page and the tests all render the same value.

Geometry is the daemon's: positions in NED about a fixed origin (the first vehicle heard),
horizontal separation from north/east (what the controller keeps), 3-D for the record.
A vehicle whose last beacon is older than ``stale_s`` is shown as *stale* (its last known
position, greyed) and left out of the separations: a silent vehicle's old position says
nothing about how close it is now, and an alarm on it would be a false one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from apfd.core.beacon import Beacon, Status
from apfd.core.geo import GeoOrigin

__all__ = ["VehicleView", "PairView", "Picture", "picture", "flag_names"]

# Display order of the status flags (beacon byte 38).
_FLAG_ORDER = (Status.ARMED, Status.IN_AIR, Status.AVOIDING, Status.HOLDING, Status.GPS_OK,
               Status.LANDED, Status.PILOT)


def flag_names(flags: Status) -> tuple[str, ...]:
    return tuple(f.name for f in _FLAG_ORDER if flags & f and f.name)


@dataclass(frozen=True, slots=True)
class VehicleView:
    id: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    north_m: float
    east_m: float
    down_m: float
    vel_ned_m_s: tuple[float, float, float]
    flags: tuple[str, ...]
    age_s: float
    gps_error_m: float
    stale: bool

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.vel_ned_m_s[0], self.vel_ned_m_s[1])


@dataclass(frozen=True, slots=True)
class PairView:
    a: int
    b: int
    horizontal_m: float
    distance_3d_m: float
    closing_m_s: float  # > 0: the two are getting closer (horizontal)
    alarm: bool  # horizontal separation below separation_m


@dataclass(frozen=True, slots=True)
class Picture:
    t_s: float  # the monitor's clock when the picture was taken
    origin: tuple[float, float, float] | None  # lat, lon, alt of the NED frame
    separation_m: float
    vehicles: tuple[VehicleView, ...]  # by id
    pairs: tuple[PairView, ...]  # fresh vehicles only, closest first
    closest: PairView | None

    @property
    def alarm(self) -> bool:
        return self.closest is not None and self.closest.alarm

    def to_json(self) -> dict:
        return {
            "t_s": self.t_s,
            "origin": list(self.origin) if self.origin else None,
            "separation_m": self.separation_m,
            "alarm": self.alarm,
            "vehicles": [{"id": v.id, "lat_deg": v.lat_deg, "lon_deg": v.lon_deg, "alt_m": v.alt_m,
                          "north_m": v.north_m, "east_m": v.east_m, "down_m": v.down_m,
                          "vel_ned_m_s": list(v.vel_ned_m_s), "speed_m_s": v.speed_m_s,
                          "flags": list(v.flags), "age_s": v.age_s, "gps_error_m": v.gps_error_m,
                          "stale": v.stale} for v in self.vehicles],
            "pairs": [{"a": p.a, "b": p.b, "horizontal_m": p.horizontal_m, "distance_3d_m": p.distance_3d_m,
                       "closing_m_s": p.closing_m_s, "alarm": p.alarm} for p in self.pairs],
            "closest": None if self.closest is None else [self.closest.a, self.closest.b],
        }


def _view(b: Beacon, age_s: float, origin: GeoOrigin, stale_s: float) -> VehicleView:
    n, e, d = origin.to_ned(b.lat_deg, b.lon_deg, b.alt_m)
    return VehicleView(b.sender_id, b.lat_deg, b.lon_deg, b.alt_m, n, e, d, b.vel_ned_m_s,
                       flag_names(b.flags), age_s, b.gps_error_m, age_s > stale_s)


def _pair(a: VehicleView, b: VehicleView, separation_m: float) -> PairView:
    dn, de, dd = b.north_m - a.north_m, b.east_m - a.east_m, b.down_m - a.down_m
    h = math.hypot(dn, de)
    vn = b.vel_ned_m_s[0] - a.vel_ned_m_s[0]
    ve = b.vel_ned_m_s[1] - a.vel_ned_m_s[1]
    closing = -(dn * vn + de * ve) / h if h > 0 else math.hypot(vn, ve)
    return PairView(a.id, b.id, h, math.sqrt(h * h + dd * dd), closing, h < separation_m)


def picture(snapshot: tuple[tuple[Beacon, float], ...], origin: GeoOrigin | None, now_s: float,
            separation_m: float, stale_s: float) -> Picture:
    """The picture of ``snapshot`` (as ``NeighborTable.snapshot(now_s)`` gives it).

    ``origin`` None: the frame is put at the first vehicle of the snapshot (the caller keeps
    the returned ``Picture.origin`` and passes it back, so the frame never moves).
    """
    if origin is None and snapshot:
        first = snapshot[0][0]
        origin = GeoOrigin(first.lat_deg, first.lon_deg, first.alt_m)
    if origin is None:
        return Picture(now_s, None, separation_m, (), (), None)
    views = tuple(_view(b, age, origin, stale_s) for b, age in snapshot)
    fresh = [v for v in views if not v.stale]
    pairs = sorted((_pair(fresh[i], fresh[j], separation_m)
                    for i in range(len(fresh)) for j in range(i + 1, len(fresh))),
                   key=lambda p: (p.horizontal_m, p.a, p.b))
    return Picture(now_s, (origin.lat_deg, origin.lon_deg, origin.alt_m), separation_m, views,
                   tuple(pairs), pairs[0] if pairs else None)
