"""The beacon receive path minus the socket: decode, authenticate, replay check, neighbour table.

Pure (time is an argument, nothing blocks, nothing is logged here): the shell hands every
datagram to :meth:`BeaconReceiver.handle`, so the fuzz and flood tests drive exactly what
the daemon runs. Drops are counted per reason; at most one drop per reason every
``LOG_EVERY_S`` is passed to the ``report`` callback the shell gives (a flood must not
flood the log).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Callable

from apfd.core import beacon as beacon_codec
from apfd.core.beacon import BeaconError
from apfd.core.neighbors import NeighborTable, Verdict

LOG_EVERY_S = 10.0  # one report per drop reason per this long
OWN_ECHOES = 64  # our last datagrams recognised when they loop back (12.8 s at 5 Hz)

# report(reason, total of that reason so far, datagram size in bytes)
DropReport = Callable[[str, int, int], None]


class BeaconReceiver:
    """Decode, verify and file one datagram. Time is an argument; nothing here blocks."""

    def __init__(self, key: beacon_codec.KeyArg, table: NeighborTable,
                 report: DropReport | None = None, *, own_echoes: int = 0) -> None:
        self.key = key
        self.table = table
        self.report = report
        self.counters: dict[str, int] = {"datagrams": 0}
        self._last_reported_s: dict[str, float] = {}
        # With own_echoes > 0 (the daemon, which calls note_sent), a beacon carrying our id
        # that is not one of our own datagrams looping back is an id conflict: another
        # vehicle configured with our id, or a key holder impersonating us.
        self._sent: OrderedDict[bytes, None] | None = OrderedDict() if own_echoes > 0 else None
        self._own_echoes = own_echoes
        self.id_conflict_s: float | None = None  # rx time of the last own-id conflict
        self.id_conflict_beacon: beacon_codec.Beacon | None = None

    def note_sent(self, datagram: bytes) -> None:
        """Remember one of our own datagrams, so its echo is not taken for a conflict."""
        if self._sent is not None:
            self._sent[datagram] = None
            if len(self._sent) > self._own_echoes:
                self._sent.popitem(last=False)

    def id_conflict(self, now_s: float, window_s: float) -> bool:
        """Another sender used our id within the last ``window_s``."""
        return self.id_conflict_s is not None and now_s - self.id_conflict_s <= window_s

    def handle(self, data: bytes, rx_time_s: float, rx_clock_us: int | None = None) -> str:
        """File one datagram; returns ``accepted`` or the reason it was dropped.

        ``rx_clock_us``: our reading of the senders' timestamp clock (wall time, in µs), for
        the table's freshness window; needed only when the table has one.
        """
        self.counters["datagrams"] += 1
        try:
            decoded = beacon_codec.decode(data, self.key)
        except BeaconError as exc:
            # Counter names: bad_<codec reason> (bad_length, bad_unknown_key, bad_tag, ...).
            reason = exc.reason if exc.reason.startswith("bad_") else f"bad_{exc.reason}"
        else:
            if self._sent is not None and decoded.sender_id == self.table.own_id and data not in self._sent:
                self.id_conflict_s, self.id_conflict_beacon = rx_time_s, decoded
                reason = "id_conflict"
            else:
                verdict = self.table.offer(decoded, rx_time_s, rx_clock_us=rx_clock_us)
                if verdict is Verdict.ACCEPTED:
                    return "accepted"
                reason = verdict.value
                if verdict is Verdict.OWN_ID:
                    return reason  # our own broadcast looping back: expected, not an error
        total = self.counters[reason] = self.counters.get(reason, 0) + 1
        last_s = self._last_reported_s.get(reason)
        if last_s is None or rx_time_s - last_s >= LOG_EVERY_S:
            self._last_reported_s[reason] = rx_time_s
            if self.report is not None:
                self.report(reason, total, len(data))
        return reason
