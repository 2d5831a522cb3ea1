"""What apfd tells the ground station (STATUSTEXT), and when. Pure: values and times in,
messages out; the daemon hands what :meth:`Outbox.due` returns to MAVSDK's server_utility,
and the flight-log export writes the same texts into a .tlog.

The texts start with ``apfd:`` and fit STATUSTEXT's 50 characters (one packet, no chunking,
so every ground station shows them whole). Severities are MAVLink's ``MAV_SEVERITY`` as
ArduPilot uses them: INFO for the normal course of a flight, NOTICE for a change the pilot
should know of (holding, yielded, shadow or passive, stopped), WARNING when apfd starts an
avoidance manoeuvre or loses GPS or the link, ERROR for a beacon id conflict or a failed
stop, CRITICAL for a failsafe (the vehicle holds; the pilot should take over).

Flooding is ruled out by :class:`Outbox`: a token bucket (``rate_per_s``, ``burst``), a
bounded queue that sends the most severe first and drops the least severe when full, and
repeats collapsed: the same message again within ``repeat_window_s`` (the same text, or the
same event with other numbers: a manoeuvre against the same neighbour) is not sent but
counted, and once the window is over one line, the latest text with ``(+N)``, says how often.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Collection, Final, Sequence

from apfd.core.adsb import ADSB_ID_BASE
from apfd.core.state import NeighborState, OwnState

__all__ = ["Severity", "Message", "MAX_CHARS", "PREFIX", "state_change", "failsafe", "avoidance_start",
           "avoidance_end", "neighbor_name", "id_conflict", "mode_start", "stopped", "ManoeuvreTracker", "Outbox"]

MAX_CHARS: Final = 50  # STATUSTEXT.text is char[50]
PREFIX: Final = "apfd: "


class Severity(enum.IntEnum):
    """MAV_SEVERITY (lower is more severe)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True, slots=True)
class Message:
    severity: Severity
    text: str  # with the prefix, at most MAX_CHARS characters, ASCII
    topic: str = ""  # what repeats collapse by (the same event with other numbers); "" = the text

    def __post_init__(self) -> None:
        if not self.text.startswith(PREFIX) or len(self.text) > MAX_CHARS or not self.text.isascii():
            raise ValueError(f"STATUSTEXT {self.text!r}: expected ASCII, {PREFIX!r} first, <= {MAX_CHARS} chars")


def _msg(severity: Severity, body: str, topic: str = "") -> Message:
    text = PREFIX + body.encode("ascii", "replace").decode("ascii")
    return Message(severity, text if len(text) <= MAX_CHARS else text[: MAX_CHARS - 1] + "~", topic)


# Severity of entering each supervisor state (apfd.core.supervisor.State values).
STATE_SEVERITY: Final[dict[str, Severity]] = {
    "connecting": Severity.INFO, "waiting_for_gps": Severity.INFO, "ready": Severity.INFO,
    "taking_off": Severity.INFO, "avoiding": Severity.INFO, "landing": Severity.INFO, "landed": Severity.INFO,
    "holding": Severity.NOTICE, "yielded_to_pilot": Severity.NOTICE, "passive": Severity.NOTICE,
    "stopped": Severity.NOTICE, "holding_no_gps": Severity.WARNING, "link_lost": Severity.WARNING,
    "failsafe": Severity.CRITICAL,
}


def state_change(state: str, event: str) -> Message:
    """``apfd: holding_no_gps (gps_bad)``."""
    return _msg(STATE_SEVERITY.get(state, Severity.NOTICE), f"{state} ({event})")


def failsafe(reason: str) -> Message:
    return _msg(Severity.CRITICAL, f"FAILSAFE, holding: {reason}")


def neighbor_name(sender_id: int) -> str:
    """A beacon neighbour by its id, ADS-B traffic as ``ADSB`` and its ICAO address in hex."""
    if sender_id >= ADSB_ID_BASE:
        return f"ADSB{sender_id - ADSB_ID_BASE:06X}"
    return str(sender_id)


def avoidance_start(neighbor_id: int, distance_m: float, closing_m_s: float) -> Message:
    """``apfd: avoiding 3 at 23m closing 4.1m/s`` (fits 50 characters for any neighbour)."""
    return _msg(Severity.WARNING, f"avoiding {neighbor_name(neighbor_id)} at {distance_m:.0f}m "
                                  f"closing {closing_m_s:.1f}m/s", f"avoiding {neighbor_id}")


def avoidance_end(neighbor_id: int, closest_m: float) -> Message:
    return _msg(Severity.INFO, f"clear of {neighbor_name(neighbor_id)}, closest {closest_m:.1f}m",
                f"clear of {neighbor_id}")


def id_conflict(sender_id: int) -> Message:
    return _msg(Severity.ERROR, f"beacon id {sender_id} used by two senders")


def mode_start(mode: str) -> Message:
    """Shadow or passive mode: the pilot must know that apfd will not steer."""
    what = {"shadow": "computes, sends no commands", "passive": "beacons only, no commands"}.get(mode, "")
    return _msg(Severity.NOTICE, f"{mode} mode: {what}" if what else f"{mode} mode")


def stopped(exit_code: int) -> Message:
    return _msg(Severity.NOTICE if exit_code == 0 else Severity.ERROR, f"stopped (exit {exit_code})")


def _closing_m_s(own: OwnState, n: NeighborState) -> float:
    dn, de = n.north_m - own.north_m, n.east_m - own.east_m
    d = math.hypot(dn, de)
    if d == 0.0:
        return 0.0
    return -(dn * (n.vn_m_s - own.vn_m_s) + de * (n.ve_m_s - own.ve_m_s)) / d


@dataclass
class ManoeuvreTracker:
    """Start and end of avoidance manoeuvres, from each tick's diagnostics.

    A manoeuvre starts on the first tick with a neighbour gated in (named: the closest gated
    neighbour, its horizontal distance and closing speed) and ends once no neighbour has been gated in
    for ``end_after_s`` (so a gate that flickers for a tick or two is one manoeuvre), with
    the closest horizontal distance to any gated neighbour during it.
    """

    end_after_s: float = 1.0
    _active: bool = False
    _last_gated_s: float = -math.inf
    _closest_m: float = math.inf
    _closest_id: int = -1

    def update(self, now_s: float, own: OwnState, neighbors: Sequence[NeighborState],
               gated_ids: Collection[int]) -> list[Message]:
        """``gated_ids``: the neighbours gated in this tick (the controller's diagnostics)."""
        gated = [(n.sender_id, math.hypot(n.north_m - own.north_m, n.east_m - own.east_m), n)
                 for n in neighbors if n.sender_id in gated_ids]
        out: list[Message] = []
        if gated:
            first_id, first_m, first = min(gated, key=lambda g: g[1])
            if not self._active:
                self._active = True
                self._closest_m, self._closest_id = math.inf, first_id
                out.append(avoidance_start(first_id, first_m, _closing_m_s(own, first)))
            self._last_gated_s = now_s
            if first_m < self._closest_m:
                self._closest_m, self._closest_id = first_m, first_id
        elif self._active and now_s - self._last_gated_s >= self.end_after_s:
            self._active = False
            out.append(avoidance_end(self._closest_id, self._closest_m))
        return out


@dataclass
class Outbox:
    """Rate limit, priority and repeat collapsing for STATUSTEXT. Time is an argument."""

    rate_per_s: float = 2.0
    burst: int = 4
    repeat_window_s: float = 10.0
    max_queue: int = 16
    dropped: int = 0  # queued messages pushed out by more severe ones (queue full)
    collapsed: int = 0  # repeats not sent (counted into a "(+N)" line)
    _queue: list[tuple[int, int, Message]] = field(default_factory=list)  # (severity, order, message)
    _order: int = 0
    _recent: dict[str, list] = field(default_factory=dict)  # topic -> [window start, repeats, latest message]
    _tokens: float | None = None
    _tokens_t_s: float = 0.0

    def offer(self, message: Message, now_s: float) -> None:
        topic = message.topic or message.text
        seen = self._recent.get(topic)
        if seen is not None and now_s - seen[0] < self.repeat_window_s:
            seen[1] += 1
            seen[2] = message
            self.collapsed += 1
            return
        self._recent[topic] = [now_s, 0, message]
        self._enqueue(message)

    def _enqueue(self, message: Message) -> None:
        self._order += 1
        self._queue.append((int(message.severity), self._order, message))
        if len(self._queue) > self.max_queue:
            self._queue.remove(max(self._queue, key=lambda q: (q[0], -q[1])))  # least severe, oldest
            self.dropped += 1

    def due(self, now_s: float) -> list[Message]:
        """The messages to send now, most severe first."""
        for topic, (start_s, repeats, latest) in list(self._recent.items()):
            if now_s - start_s >= self.repeat_window_s:
                del self._recent[topic]
                if repeats:  # the latest of the repeats, and how many there were
                    suffix = f" (+{repeats})"
                    self._enqueue(Message(latest.severity, latest.text[: MAX_CHARS - len(suffix)] + suffix))
        if self._tokens is None:
            self._tokens = float(self.burst)
        else:
            self._tokens = min(float(self.burst), self._tokens + (now_s - self._tokens_t_s) * self.rate_per_s)
        self._tokens_t_s = now_s
        self._queue.sort()
        n = min(len(self._queue), int(self._tokens))
        out = [q[2] for q in self._queue[:n]]
        del self._queue[:n]
        self._tokens -= n
        return out

    def pending(self) -> int:
        return len(self._queue)
