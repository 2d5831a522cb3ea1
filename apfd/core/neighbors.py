"""The neighbour table: the latest beacon per sender, with replay and flood protection.

Pure in the sense that matters: it never reads a clock, a socket or a file. Every time is
an argument (``rx_time_s``: the receiver's monotonic clock in seconds; ``rx_clock_us``:
the receiver's reading of the clock senders stamp beacons with, only for the optional
freshness window), so the same inputs always give the same verdicts, and the replay tool
and the simulator can drive it exactly.

Why a mutable object and not a new table per packet: under a flood of 20 000 packets/s a
persistent (copy-on-write) table would copy up to ``max_senders`` entries for every packet;
updating one dict slot in place costs about a microsecond. The object stays easy to reason
about because it is a plain state machine: ``offer`` and ``expire`` are the only mutators,
each is deterministic in its arguments, and readers get immutable snapshots.

Public API
----------
``Verdict``
    :class:`enum.StrEnum` returned by ``offer``: ``ACCEPTED`` or a rejection reason,
    ``OWN_ID`` (our own beacon echoed back), ``STALE_SEQ`` (same epoch, sequence not newer
    than the last accepted: a duplicate, a reordered or a replayed packet), ``OLD_EPOCH``
    (epoch lower than the known one: a replay from before the sender's restart),
    ``TABLE_FULL`` (a new sender while ``max_senders`` fresh senders are tracked),
    ``TOO_OLD`` (freshness window exceeded; only when ``max_age_s`` is set),
    ``STREAM_CONFLICT`` (a second live stream under a known id: outranked by the held
    epoch/sequence but *newer* than the held beacon, so not a replay; two vehicles share
    the id, or a key holder impersonates it; see ``conflicts()``).
``NeighborTable(own_id, *, timeout_s=3.0, max_senders=64, max_age_s=None, remember_s=0.0)``
    ``offer(beacon, rx_time_s, *, rx_clock_us=None) -> Verdict``;
    ``expire(now_s) -> list[int]`` (ids dropped, ascending);
    ``expire_entries(now_s) -> list[tuple[Beacon, float]]`` (the same, with each dropped
    sender's last beacon and its rx time, so the caller can keep a silent neighbour in mind);
    ``snapshot(now_s) -> tuple[tuple[Beacon, float], ...]`` ((beacon, age_s) by sender id);
    ``get(sender_id) -> tuple[Beacon, float] | None`` ((beacon, rx_time_s));
    ``conflicts(now_s) -> tuple[int, ...]`` (ids with a stream conflict within ``timeout_s``);
    ``counters`` (read-only mapping: every ``Verdict`` value plus ``"expired"`` and
    ``"evicted"``, all present from the start); ``len()`` and ``in``.

Rules
-----
- Within one epoch a sender's ``seq`` must strictly increase. A higher epoch means the
  sender restarted: it is accepted and its sequence window starts over. A lower epoch is
  rejected. (Epoch wrap-around at 65 536 restarts is not handled.)
- A beacon the epoch/sequence rule rejects but whose ``timestamp_us`` is newer than the held
  (or remembered) beacon's is no replay (a replay repeats an older beacon): it is a second
  live stream. While the outranking stream is heard (within ``timeout_s``) it is rejected as
  ``STREAM_CONFLICT``; once the outranking stream has been silent for ``timeout_s`` it is
  accepted and takes over (counted ``"taken_over"``). So one forged beacon with epoch 65535
  locks the real sender out for at most ``timeout_s``, not for as long as marks are
  remembered. Senders' clocks must agree within a beacon period for a second stream to be
  recognised; with worse clocks it is counted as ``STALE_SEQ`` / ``OLD_EPOCH`` (still dropped).
- A sender is forgotten once ``now_s - rx_time_s > timeout_s`` when ``expire`` runs. With
  ``remember_s`` = 0 its sequence window goes with it, and replays of its old beacons are
  then caught only by the freshness window (``max_age_s``, off by default because it needs
  the vehicles' clocks to agree within the window). With ``remember_s`` > 0 (the daemon's
  choice) the table keeps the forgotten (or evicted) sender's high-water mark ``(epoch,
  seq)`` for that long, at most ``max_remembered`` of them (oldest dropped first), and a
  returning sender must beat it: a replay after expiry is ``STALE_SEQ`` / ``OLD_EPOCH``.
- When the table is full, a known sender still updates; a new one is rejected
  (``TABLE_FULL``) unless the least recently heard entry is already past ``timeout_s``, in
  which case that entry is evicted (counted as ``"evicted"``, not returned by ``expire``)
  and the new sender takes its place. A fresh entry is never pushed out by a newcomer.
  With authentication off, a flood of spoofed ids can still fill the table: run with keys.
- ``rx_time_s`` should be non-decreasing (a monotonic clock). If it is not, nothing breaks;
  only the choice of eviction candidate (least recently *updated*) may be imperfect.
- ``snapshot`` reports what is held, including entries past the timeout if ``expire`` has
  not run yet: call ``expire(now_s)`` first on every tick.
"""

from __future__ import annotations

import enum
import math
from collections import OrderedDict
from collections.abc import Mapping
from types import MappingProxyType

from apfd.core.beacon import Beacon

__all__ = ["Verdict", "NeighborTable", "COUNTER_NAMES"]


class Verdict(enum.StrEnum):
    """Outcome of ``NeighborTable.offer``; the value is the counter name."""

    ACCEPTED = "accepted"
    OWN_ID = "own_id"
    STALE_SEQ = "stale_seq"
    OLD_EPOCH = "old_epoch"
    TABLE_FULL = "table_full"
    TOO_OLD = "too_old"
    STREAM_CONFLICT = "stream_conflict"


COUNTER_NAMES: tuple[str, ...] = (*(v.value for v in Verdict), "expired", "evicted", "taken_over")

# Module-level aliases: the hot path avoids enum attribute lookups.
_ACCEPTED = Verdict.ACCEPTED
_OWN_ID = Verdict.OWN_ID
_STALE_SEQ = Verdict.STALE_SEQ
_OLD_EPOCH = Verdict.OLD_EPOCH
_TABLE_FULL = Verdict.TABLE_FULL
_TOO_OLD = Verdict.TOO_OLD
_STREAM_CONFLICT = Verdict.STREAM_CONFLICT


class NeighborTable:
    """Latest beacon per sender with its local receive time. See the module docstring."""

    __slots__ = ("own_id", "timeout_s", "max_senders", "max_age_s", "_max_age_us", "_entries", "_counts",
                 "remember_s", "max_remembered", "_forgotten", "_conflict_at")

    def __init__(
        self,
        own_id: int | None,
        *,
        timeout_s: float = 3.0,
        max_senders: int = 64,
        max_age_s: float | None = None,
        remember_s: float = 0.0,
        max_remembered: int = 4096,
    ) -> None:
        if own_id is not None and (type(own_id) is not int or not 0 <= own_id <= 0xFFFF):
            raise ValueError(f"own_id must be None or an integer 0..65535, got {own_id!r}")
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be a positive number, got {timeout_s!r}")
        if type(max_senders) is not int or max_senders < 1:
            raise ValueError(f"max_senders must be an integer >= 1, got {max_senders!r}")
        if max_age_s is not None and not (
            isinstance(max_age_s, (int, float)) and math.isfinite(max_age_s) and max_age_s > 0
        ):
            raise ValueError(f"max_age_s must be None or a positive number, got {max_age_s!r}")
        if not (isinstance(remember_s, (int, float)) and math.isfinite(remember_s) and remember_s >= 0):
            raise ValueError(f"remember_s must be a number >= 0, got {remember_s!r}")
        if type(max_remembered) is not int or max_remembered < 1:
            raise ValueError(f"max_remembered must be an integer >= 1, got {max_remembered!r}")
        self.own_id = own_id
        self.timeout_s = float(timeout_s)
        self.max_senders = max_senders
        self.max_age_s = None if max_age_s is None else float(max_age_s)
        self._max_age_us = None if max_age_s is None else round(max_age_s * 1_000_000)
        # Ordered least recently updated first, so the eviction candidate is O(1).
        self._entries: OrderedDict[int, tuple[Beacon, float]] = OrderedDict()
        self._counts: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self.remember_s = float(remember_s)
        self.max_remembered = max_remembered
        # Forgotten senders' high-water marks: id -> (epoch, seq, forgotten at, timestamp_us),
        # oldest first.
        self._forgotten: OrderedDict[int, tuple[int, int, float, int]] = OrderedDict()
        self._conflict_at: dict[int, float] = {}  # id -> rx time of its last stream conflict

    @property
    def counters(self) -> Mapping[str, int]:
        """Live read-only view: counter name -> count (see ``COUNTER_NAMES``)."""
        return MappingProxyType(self._counts)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, sender_id: object) -> bool:
        return sender_id in self._entries

    def get(self, sender_id: int) -> tuple[Beacon, float] | None:
        """``(beacon, rx_time_s)`` of the latest accepted beacon from this sender, or None."""
        return self._entries.get(sender_id)

    def offer(self, beacon: Beacon, rx_time_s: float, *, rx_clock_us: int | None = None) -> Verdict:
        """Consider one decoded, authenticated beacon received at ``rx_time_s``.

        ``rx_clock_us`` is required when ``max_age_s`` is set: the receiver's reading, at
        reception, of the clock that senders put in ``timestamp_us``.
        """
        counts = self._counts
        sender = beacon.sender_id
        if sender == self.own_id:
            counts["own_id"] += 1
            return _OWN_ID
        if self._max_age_us is not None:
            if rx_clock_us is None:
                raise ValueError("max_age_s is set: offer() needs rx_clock_us")
            if rx_clock_us - beacon.timestamp_us > self._max_age_us:
                counts["too_old"] += 1
                return _TOO_OLD
        entries = self._entries
        known = entries.get(sender)
        if known is not None:
            last = known[0]
            if beacon.epoch < last.epoch or (beacon.epoch == last.epoch and beacon.seq <= last.seq):
                if beacon.timestamp_us <= last.timestamp_us:  # an older beacon again: a replay
                    reason = "old_epoch" if beacon.epoch < last.epoch else "stale_seq"
                    counts[reason] += 1
                    return _OLD_EPOCH if beacon.epoch < last.epoch else _STALE_SEQ
                if rx_time_s - known[1] <= self.timeout_s:  # two live streams under one id
                    counts["stream_conflict"] += 1
                    self._conflict_at[sender] = rx_time_s
                    return _STREAM_CONFLICT
                counts["taken_over"] += 1  # the outranking stream fell silent: this one is live
            entries[sender] = (beacon, rx_time_s)
            entries.move_to_end(sender)
        else:
            mark = self._forgotten.get(sender) if self._forgotten else None
            if mark is not None:
                if rx_time_s - mark[2] > self.remember_s:
                    del self._forgotten[sender]
                elif beacon.timestamp_us > mark[3]:
                    # Newer than the remembered beacon (silent for timeout_s by now): a live
                    # stream, whatever its epoch (bounds a forged epoch's lock-out).
                    if beacon.epoch < mark[0] or (beacon.epoch == mark[0] and beacon.seq <= mark[1]):
                        counts["taken_over"] += 1
                elif beacon.epoch < mark[0]:
                    counts["old_epoch"] += 1
                    return _OLD_EPOCH
                elif beacon.epoch == mark[0] and beacon.seq <= mark[1]:
                    counts["stale_seq"] += 1
                    return _STALE_SEQ
            if len(entries) >= self.max_senders:
                oldest_id = next(iter(entries))
                if entries[oldest_id][1] < rx_time_s - self.timeout_s:  # same test as expire()
                    self._remember(oldest_id, entries.pop(oldest_id)[0], rx_time_s)
                    counts["evicted"] += 1
                else:
                    counts["table_full"] += 1
                    return _TABLE_FULL
            entries[sender] = (beacon, rx_time_s)
            if mark is not None:
                self._forgotten.pop(sender, None)
        counts["accepted"] += 1
        return _ACCEPTED

    def _remember(self, sender: int, last: Beacon, now_s: float) -> None:
        if self.remember_s <= 0.0:
            return
        forgotten = self._forgotten
        forgotten[sender] = (last.epoch, last.seq, now_s, last.timestamp_us)
        forgotten.move_to_end(sender)
        while len(forgotten) > self.max_remembered:
            forgotten.popitem(last=False)
        while forgotten:  # drop marks past their time (oldest first)
            first = next(iter(forgotten.values()))
            if now_s - first[2] <= self.remember_s:
                break
            forgotten.popitem(last=False)

    def remembered(self) -> int:
        """How many forgotten senders' high-water marks are held (bounded by ``max_remembered``)."""
        return len(self._forgotten)

    def expire_entries(self, now_s: float) -> list[tuple[Beacon, float]]:
        """Forget every sender not heard for more than ``timeout_s``: their last beacons
        with rx times, by ascending id."""
        limit = now_s - self.timeout_s
        gone = sorted((sid for sid, (_, rx) in self._entries.items() if rx < limit))
        out = []
        for sid in gone:
            entry = self._entries.pop(sid)
            self._remember(sid, entry[0], now_s)
            out.append(entry)
        self._counts["expired"] += len(gone)
        if self._conflict_at:
            for sid in [sid for sid, t in self._conflict_at.items() if t < limit]:
                del self._conflict_at[sid]
        return out

    def conflicts(self, now_s: float) -> tuple[int, ...]:
        """Ids heard from two live streams within the last ``timeout_s`` (ascending)."""
        return tuple(sorted(sid for sid, t in self._conflict_at.items() if now_s - t <= self.timeout_s))

    def expire(self, now_s: float) -> list[int]:
        """Forget every sender not heard for more than ``timeout_s``; their ids, ascending."""
        return [b.sender_id for b, _ in self.expire_entries(now_s)]

    def snapshot(self, now_s: float) -> tuple[tuple[Beacon, float], ...]:
        """``(beacon, age_s)`` for every tracked sender, sorted by sender id.

        ``age_s = now_s - rx_time_s`` (never negative). Call ``expire(now_s)`` first.
        """
        return tuple(
            (b, max(0.0, now_s - rx)) for _, (b, rx) in sorted(self._entries.items(), key=lambda kv: kv[0])
        )
