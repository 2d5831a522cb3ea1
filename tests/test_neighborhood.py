"""Assembling the controller's neighbours (apfd.core.neighborhood): table, silent, ADS-B."""

from __future__ import annotations

import math
from dataclasses import dataclass

from apfd.core.beacon import Beacon, Status
from apfd.core.geo import GeoOrigin
from apfd.core.neighborhood import (ADSB_ID_BASE, ADSB_TIMEOUT_S, SilentNeighbors, assemble, beacon_state,
                                    neighbor_kind)
from apfd.core.neighbors import NeighborTable
from apfd.core.state import NeighborState

ORIGIN = GeoOrigin(39.48, -0.34, 50.0)


def beacon(sender: int, seq: int = 1, flags: Status = Status.IN_AIR, north_m: float = 0.0) -> Beacon:
    lat, lon, alt = ORIGIN.to_geodetic(north_m, 0.0, -10.0)
    return Beacon(sender, 1, seq, seq * 200_000, lat, lon, alt, (1.0, -2.0, 0.5), flags, 5.0)


@dataclass
class Adsb:
    lat_deg: float
    lon_deg: float
    alt_m: float
    heading_deg: float
    horizontal_speed_m_s: float
    vertical_speed_m_s: float
    rx_s: float


def test_kind_rule():
    assert neighbor_kind(not_avoiding=False) == "beacon"
    assert neighbor_kind(not_avoiding=True) == "noncoop"
    assert neighbor_kind(not_avoiding=False, silent=True) == "noncoop"


def test_a_beacon_in_our_frame_keeps_every_number():
    b = beacon(7, north_m=25.0)
    n, e, d = ORIGIN.to_ned(b.lat_deg, b.lon_deg, b.alt_m)
    assert beacon_state(b, ORIGIN, 0.3, "beacon") == NeighborState(7, n, e, d, 1.0, -2.0, 0.5, 0.3, "beacon")


def test_assemble_orders_table_then_silent_then_adsb_and_drops_old_adsb():
    table = NeighborTable(1, timeout_s=3.0)
    for sid, flags in ((9, Status.IN_AIR), (4, Status.IN_AIR | Status.PILOT)):
        table.offer(beacon(sid, flags=flags), 10.0)
    silent = SilentNeighbors(memory_s=30.0)
    silent.update([(beacon(6), 5.0)], table, 10.0)
    adsb = {0xABC: Adsb(39.481, -0.34, 80.0, 90.0, 20.0, 1.0, 9.0),
            0xDEF: Adsb(39.481, -0.34, 80.0, 0.0, 20.0, 0.0, 10.5 - ADSB_TIMEOUT_S - 0.1)}
    neighbors, stale = assemble(table.snapshot(10.5), silent, adsb, ORIGIN, 10.5)
    assert [(n.sender_id, n.kind) for n in neighbors] == [(4, "noncoop"), (9, "beacon"), (6, "noncoop"),
                                                          (ADSB_ID_BASE + 0xABC, "adsb")]
    assert [n.age_s for n in neighbors[:3]] == [0.5, 0.5, 5.5]
    a = neighbors[3]
    assert math.isclose(a.ve_m_s, 20.0) and abs(a.vn_m_s) < 1e-9 and a.vd_m_s == -1.0
    assert a.age_s == 1.5
    assert stale == [0xDEF]


def test_silent_memory_keeps_only_vehicles_lost_in_the_air_and_forgets_them():
    silent = SilentNeighbors(memory_s=30.0)
    new = silent.update([(beacon(2), 0.0), (beacon(3, flags=Status.LANDED), 0.0), (beacon(5, flags=Status(0)), 0.0)],
                        (), 3.0)
    assert [b.sender_id for b, _ in new] == [2] and silent.ids() == [2]
    assert silent.update([], (), 29.0) == [] and silent.ids() == [2]
    silent.update([], (2,), 29.5)  # heard again: the table has it
    assert not silent
    silent.update([(beacon(2), 0.0)], (), 3.0)
    silent.update([], (), 30.1)  # silent longer than the memory
    assert not silent


def test_silent_memory_off():
    silent = SilentNeighbors(memory_s=30.0, enabled=False)
    assert silent.update([(beacon(2), 0.0)], (), 3.0) == [] and not silent
