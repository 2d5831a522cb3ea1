"""The monitor's state: the daemon's own receive path (codec, authentication, replay check,
neighbour table) fed with every datagram heard, the picture, a short history for the plots,
and the recording.

Nothing here reads a clock or a socket: the caller passes the times (``rx_time_s`` monotonic,
``wall_s`` Unix) and the bytes, so the tests drive it exactly as the listener does.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Callable

from apfd.core import beacon as beacon_codec
from apfd.core.beacon import Beacon, Status
from apfd.core.geo import GeoOrigin
from apfd.core.neighbors import NeighborTable, Verdict
from apfd.core.receive import BeaconReceiver
from apfd.monitor.picture import Picture, picture
from apfd.replay import tlogwriter

HISTORY_PERIOD_S = 0.5  # one history sample per this long (the plots need no more)
MAX_SENDERS = 256  # a ground view of a swarm: more than any daemon tracks


class _ObservedTable(NeighborTable):
    """The neighbour table, telling the monitor about every beacon it accepts."""

    def __init__(self, on_accept: Callable[[Beacon], None], **kw: Any) -> None:
        super().__init__(None, **kw)  # no own id: the monitor is nobody in the swarm
        self.on_accept = on_accept

    def offer(self, beacon: Beacon, rx_time_s: float, *, rx_clock_us: int | None = None) -> Verdict:
        verdict = super().offer(beacon, rx_time_s, rx_clock_us=rx_clock_us)
        if verdict is Verdict.ACCEPTED:
            self.on_accept(beacon)
        return verdict


class Recorder:
    """What the monitor saw, as a .tlog that ``apfd-replay`` (and Mission Planner) read.

    Each accepted beacon becomes a GLOBAL_POSITION_INT from system id = the sender id (plus
    a HEARTBEAT per vehicle and second, so ground stations list the vehicles), timestamped
    with the monitor's wall clock on reception. ``relative_alt`` is the height above where
    the monitor last saw that vehicle on the ground (a beacon without IN_AIR); a vehicle
    first heard in the air gets its first altitude less 2 m as ground, enough to count as
    airborne. Sender ids outside 1..254 cannot be MAVLink system ids: counted, not recorded.
    """

    def __init__(self, path: str) -> None:
        self.writer = tlogwriter.TlogWriter(path)
        self._ground_alt_m: dict[int, float] = {}
        self._last_heartbeat_s: dict[int, float] = {}
        self.unrecordable_ids: set[int] = set()

    def record(self, b: Beacon, wall_s: float) -> None:
        sid = b.sender_id
        if not 1 <= sid <= 254:
            self.unrecordable_ids.add(sid)
            return
        in_air = bool(b.flags & Status.IN_AIR)
        if not in_air:
            self._ground_alt_m[sid] = b.alt_m
        ground = self._ground_alt_m.setdefault(sid, b.alt_m - 2.0)
        if wall_s - self._last_heartbeat_s.get(sid, -math.inf) >= 1.0:
            self._last_heartbeat_s[sid] = wall_s
            self.writer.write("HEARTBEAT", tlogwriter.heartbeat_fields(b.flags), wall_s, sid)
        self.writer.write("GLOBAL_POSITION_INT", tlogwriter.beacon_position_fields(b, b.alt_m - ground), wall_s, sid)

    def close(self) -> None:
        self.writer.close()


class SwarmMonitor:
    def __init__(self, key: beacon_codec.KeyArg, separation_m: float = 15.0, stale_s: float = 3.0,
                 forget_s: float = 60.0, history_s: float = 300.0, recorder: Recorder | None = None) -> None:
        self.separation_m = separation_m
        self.stale_s = stale_s
        self.recorder = recorder
        self.table = _ObservedTable(self._accepted, timeout_s=forget_s, max_senders=MAX_SENDERS,
                                    remember_s=forget_s)
        self.receiver = BeaconReceiver(key, self.table)
        self.origin: GeoOrigin | None = None
        self.history: deque[dict[str, Any]] = deque(maxlen=max(1, int(history_s / HISTORY_PERIOD_S)))
        self.min_separation_m: float | None = None  # closest horizontal approach seen (fresh pairs)
        self.min_pair: tuple[int, int] | None = None
        self._wall_s = 0.0

    def _accepted(self, b: Beacon) -> None:
        if self.recorder is not None:
            self.recorder.record(b, self._wall_s)

    def datagram(self, data: bytes, rx_time_s: float, wall_s: float) -> str:
        """File one datagram; ``accepted`` or the reason it was dropped."""
        self._wall_s = wall_s
        return self.receiver.handle(data, rx_time_s)

    def refresh(self, now_s: float) -> Picture:
        self.table.expire(now_s)
        pic = picture(self.table.snapshot(now_s), self.origin, now_s, self.separation_m, self.stale_s)
        if self.origin is None and pic.origin is not None:
            self.origin = GeoOrigin(*pic.origin)
        if pic.closest is not None and (self.min_separation_m is None or
                                        pic.closest.horizontal_m < self.min_separation_m):
            self.min_separation_m = pic.closest.horizontal_m
            self.min_pair = (pic.closest.a, pic.closest.b)
        if pic.vehicles and (not self.history or now_s - self.history[-1]["t_s"] >= HISTORY_PERIOD_S):
            self.history.append({
                "t_s": now_s,
                "pos": {v.id: [round(v.north_m, 2), round(v.east_m, 2)] for v in pic.vehicles if not v.stale},
                "sep": {f"{p.a}-{p.b}": round(p.horizontal_m, 2) for p in pic.pairs},
            })
        return pic

    def counters(self) -> dict[str, int]:
        return {**self.receiver.counters, **{f"table_{k}": v for k, v in self.table.counters.items()}}

    def state(self, pic: Picture) -> dict[str, Any]:
        """What the web page gets: the picture, the recent history, counters, the minimum."""
        return {**pic.to_json(), "history": list(self.history), "counters": self.counters(),
                "min_separation_m": self.min_separation_m,
                "min_pair": list(self.min_pair) if self.min_pair else None}
