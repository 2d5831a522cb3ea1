"""The systemd notify protocol (``sd_notify(3)``), and a gate for watchdog pings.

systemd starts ``Type=notify`` services with ``NOTIFY_SOCKET`` set to an ``AF_UNIX``
datagram socket: a path (``/run/systemd/notify``) or an abstract name (``@name``). The
service reports newline-separated ``KEY=value`` fields to it: ``READY=1``, ``STATUS=...``,
``WATCHDOG=1``, ``STOPPING=1``. With ``WatchdogSec=`` set, systemd also passes
``WATCHDOG_USEC`` (and ``WATCHDOG_PID``) and kills the service when pings stop.

Own implementation (about a hundred lines) rather than a dependency: the protocol is one
datagram per call, and the daemon must be able to rely on two properties a general
library does not promise: a call never blocks (the socket is non-blocking; a full queue
is a failed send) and never raises into the control loop (failures are counted in
:attr:`Notifier.failed` with the reason in :attr:`Notifier.last_error`). Without
``NOTIFY_SOCKET`` (run by hand, in tests, in the demo) every call is a cheap no-op.

Watchdog semantics worth knowing: systemd arms the watchdog when start-up completes
(``READY=1``), but any ``WATCHDOG=1`` before that arms it too, so ping from the control
loop only, never from start-up code that may then wait a long time.

:class:`WatchdogGate` is pure (time is an argument): it decides from the control loop's
tick history whether a ping is deserved, so that a stalled or chronically late loop
stops pinging and systemd restarts the daemon. :class:`NotifyListener` is the receiving
half, for tests and for watching a daemon by hand.

Typical use in the daemon::

    notifier = Notifier.from_env()
    gate = WatchdogGate.for_loop(rate_hz=10, watchdog_s=notifier.watchdog_interval_s())
    ...
    notifier.ready("avoiding")              # connected and ready
    notifier.status(state.name)             # on every state change
    if gate.tick(now_s, lateness_s):        # every control tick
        notifier.watchdog()
    notifier.stopping("shutting down")      # first thing in the shutdown path
"""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

__all__ = ["NotifyListener", "NotifyMessage", "Notifier", "WatchdogGate"]

# systemd reads at most this much of a notification (NOTIFY_BUFFER_MAX is PIPE_BUF).
_MAX_DATAGRAM_BYTES = 4096
# STATUS= is shown by `systemctl status`; keep it one readable line.
STATUS_MAX_CHARS = 200


def _sockaddr(address: str) -> str | bytes | None:
    """``NOTIFY_SOCKET`` value -> a Python AF_UNIX address, or None if unsupported.

    Like libsystemd: an absolute path, or ``@name`` for the abstract namespace. Anything
    else (relative paths, ``vsock:`` addresses of systemd >= 254) is not for us.
    """
    if address.startswith("/"):
        return address
    if address.startswith("@") and len(address) > 1:
        return b"\0" + address[1:].encode()
    return None


def _one_line(text: str) -> str:
    # A newline would start a new KEY=value field: "idle\nREADY=1" must not be READY.
    cleaned = " ".join(str(text).split())
    return cleaned[:STATUS_MAX_CHARS]


class Notifier:
    """Sends sd_notify messages; never blocks, never raises.

    Build it with :meth:`from_env`. Each sending method returns True if the datagram went
    out, False if notification is off or the send failed (then :attr:`failed` counts it
    and :attr:`last_error` says why).
    """

    def __init__(
        self,
        address: str | None,
        *,
        watchdog_usec: int | None = None,
        error: str | None = None,
    ) -> None:
        """``address`` as in ``NOTIFY_SOCKET`` (None: off). Prefer :meth:`from_env`."""
        self.address = address
        self._sockaddr = _sockaddr(address) if address else None
        self._watchdog_usec = watchdog_usec
        self._sock: socket.socket | None = None
        self.sent = 0
        self.failed = 0
        self.last_error: str | None = error
        if address and self._sockaddr is None:
            self.last_error = f"unsupported NOTIFY_SOCKET address {address!r}"

    @classmethod
    def from_env(
        cls, environ: Mapping[str, str] | None = None, *, pid: int | None = None
    ) -> Notifier:
        """Read ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID``.

        ``environ`` defaults to :data:`os.environ` and ``pid`` to :func:`os.getpid`.
        The watchdog interval is taken only if ``WATCHDOG_USEC`` is a positive integer
        and ``WATCHDOG_PID`` is unset or names this process (systemd sets it so that a
        child which inherited the environment does not think the watchdog is its own).
        Bad values never raise: they disable that part and set :attr:`last_error`.
        """
        env = os.environ if environ is None else environ
        my_pid = os.getpid() if pid is None else pid
        address = env.get("NOTIFY_SOCKET") or None
        watchdog_usec: int | None = None
        error: str | None = None
        raw_usec = env.get("WATCHDOG_USEC")
        raw_pid = env.get("WATCHDOG_PID")
        if raw_usec:
            try:
                usec = int(raw_usec)
                owner = int(raw_pid) if raw_pid else my_pid
            except ValueError:
                error = f"bad WATCHDOG_USEC={raw_usec!r} / WATCHDOG_PID={raw_pid!r}"
            else:
                if usec > 0 and owner == my_pid:
                    watchdog_usec = usec
        return cls(address, watchdog_usec=watchdog_usec, error=error)

    @property
    def enabled(self) -> bool:
        """True when there is a usable notify socket address."""
        return self._sockaddr is not None

    def watchdog_interval_s(self) -> float | None:
        """The service's ``WatchdogSec`` in seconds, or None when no watchdog is ours.

        Ping at least twice per interval (:meth:`WatchdogGate.for_loop` does).
        """
        if self._watchdog_usec is None:
            return None
        return self._watchdog_usec / 1_000_000

    # --- the messages the daemon sends ---------------------------------------------

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``: start-up is complete (connected to the autopilot and ready)."""
        return self.send("READY=1", *self._status_field(status))

    def status(self, text: str) -> bool:
        """``STATUS=text``: one line shown by ``systemctl status`` (e.g. the state name)."""
        return self.send(*self._status_field(text))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: keep-alive; call only when the control loop is on time."""
        return self.send("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: the daemon has begun shutting down."""
        return self.send("STOPPING=1", *self._status_field(status))

    def extend_timeout(self, seconds: float) -> bool:
        """``EXTEND_TIMEOUT_USEC``: ask for more start-up/stop time (systemd >= 236)."""
        usec = max(0, int(seconds * 1_000_000))
        return self.send(f"EXTEND_TIMEOUT_USEC={usec}")

    def send(self, *fields: str) -> bool:
        """Send raw ``KEY=value`` fields in one datagram. No-op (False) when disabled."""
        if self._sockaddr is None or not fields:
            return False
        payload = "\n".join(fields).encode("utf-8", errors="replace")
        try:
            if len(payload) > _MAX_DATAGRAM_BYTES:
                raise ValueError(f"notification of {len(payload)} bytes is too long")
            if self._sock is None:
                self._sock = socket.socket(
                    socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
                )
            self._sock.sendto(payload, self._sockaddr)
        except (OSError, ValueError) as exc:
            # A full queue (EAGAIN), a vanished socket (ENOENT, ECONNREFUSED): the
            # daemon must go on flying; the count and reason are there to be logged.
            self.failed += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        """Release the socket (a later send opens a new one)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def counters(self) -> dict[str, int]:
        """``{"notify_sent": n, "notify_failed": m}`` for the daemon's counters/log."""
        return {"notify_sent": self.sent, "notify_failed": self.failed}

    @staticmethod
    def _status_field(text: str | None) -> tuple[str, ...]:
        return () if text is None else (f"STATUS={_one_line(text)}",)

    def __repr__(self) -> str:
        return (
            f"Notifier(address={self.address!r}, watchdog_s={self.watchdog_interval_s()}, "
            f"sent={self.sent}, failed={self.failed})"
        )


@dataclass
class WatchdogGate:
    """Decides whether the control loop deserves a watchdog ping. Pure: time passed in.

    A ping is deserved while the loop is on time: the last ``window`` ticks were each at
    most ``max_lateness_s`` late, and the newest tick is at most ``max_tick_age_s`` old at
    ``now_s``. Pings are spaced at least ``min_ping_interval_s`` apart (systemd only needs
    one per half interval; no need to wake PID 1 at the tick rate). Times are monotonic
    seconds (``time.monotonic()``); lateness is actual tick start minus scheduled start.
    A NaN lateness counts as late.
    """

    max_lateness_s: float
    max_tick_age_s: float
    window: int = 3
    min_ping_interval_s: float = 0.0
    _lateness: deque[float] = field(init=False, repr=False)
    _last_tick_s: float | None = field(default=None, init=False, repr=False)
    _last_ping_s: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"window must be >= 1, got {self.window}")
        for name in ("max_lateness_s", "max_tick_age_s", "min_ping_interval_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self._lateness = deque(maxlen=self.window)

    @classmethod
    def for_loop(cls, rate_hz: float, watchdog_s: float | None) -> WatchdogGate:
        """Defaults for a control loop at ``rate_hz`` under ``WatchdogSec=watchdog_s``.

        Late means more than 5 tick periods (0.5 s at 10 Hz) behind schedule, judged over
        the last 3 ticks; the newest tick may be 3 periods old; pings at most 4 per
        watchdog interval (0.5 s for 2 s). Without a watchdog, 1 s spacing.
        """
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        period_s = 1.0 / rate_hz
        spacing_s = watchdog_s / 4 if watchdog_s else 1.0
        return cls(
            max_lateness_s=5 * period_s,
            max_tick_age_s=3 * period_s,
            window=3,
            min_ping_interval_s=min(spacing_s, 1.0),
        )

    def record_tick(self, now_s: float, lateness_s: float) -> None:
        """Note one control tick that started at ``now_s``, ``lateness_s`` behind."""
        self._lateness.append(lateness_s)
        self._last_tick_s = now_s

    def on_time(self, now_s: float) -> bool:
        """True while the recent ticks were on time and the newest is fresh at ``now_s``."""
        if self._last_tick_s is None or len(self._lateness) < self.window:
            return False
        if now_s - self._last_tick_s > self.max_tick_age_s:
            return False
        # `<=` is False for NaN: a NaN lateness is late.
        return all(late <= self.max_lateness_s for late in self._lateness)

    def should_ping(self, now_s: float) -> bool:
        """True when on time and the previous ping is at least the spacing ago."""
        if not self.on_time(now_s):
            return False
        return self._last_ping_s is None or now_s - self._last_ping_s >= self.min_ping_interval_s

    def record_ping(self, now_s: float) -> None:
        """Note that a ping was sent at ``now_s``."""
        self._last_ping_s = now_s

    def tick(self, now_s: float, lateness_s: float) -> bool:
        """One call per control tick: record it; True means "send WATCHDOG=1 now"."""
        self.record_tick(now_s, lateness_s)
        if self.should_ping(now_s):
            self.record_ping(now_s)
            return True
        return False


@dataclass(frozen=True, slots=True)
class NotifyMessage:
    """One received notification: its fields and the sender's pid (from the kernel)."""

    fields: dict[str, str]
    pid: int | None

    @property
    def raw(self) -> str:
        """The fields as the sender wrote them, one per line."""
        return "\n".join(f"{k}={v}" for k, v in self.fields.items())


class NotifyListener:
    """The receiving end of ``NOTIFY_SOCKET``, for tests and for watching by hand.

    Binds an ``AF_UNIX`` datagram socket at ``address`` (a path, or ``@name`` for the
    abstract namespace) with ``SO_PASSCRED`` so each message carries its sender's pid, as
    systemd checks for ``NotifyAccess=main``. Give :meth:`env` to the process under test.
    """

    def __init__(self, address: str) -> None:
        sockaddr = _sockaddr(address)
        if sockaddr is None:
            raise ValueError(f"NOTIFY_SOCKET must be an absolute path or @name, got {address!r}")
        self.address = address
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self._sock.bind(sockaddr)

    def env(self) -> dict[str, str]:
        """``{"NOTIFY_SOCKET": address}`` to merge into a child's environment."""
        return {"NOTIFY_SOCKET": self.address}

    def receive(self, timeout_s: float) -> NotifyMessage | None:
        """The next message, or None if none arrives within ``timeout_s``."""
        readable, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        if not readable:
            return None
        ucred_size = struct.calcsize("3i")
        data, ancdata, _flags, _addr = self._sock.recvmsg(
            _MAX_DATAGRAM_BYTES, socket.CMSG_SPACE(ucred_size)
        )
        pid = None
        for level, kind, payload in ancdata:
            if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                pid = struct.unpack("3i", payload[:ucred_size])[0]
        fields: dict[str, str] = {}
        for line in data.decode("utf-8", errors="replace").split("\n"):
            key, sep, value = line.partition("=")
            if sep:
                fields[key] = value
        return NotifyMessage(fields=fields, pid=pid)

    def collect(self, duration_s: float) -> list[NotifyMessage]:
        """Every message that arrives within the next ``duration_s`` seconds."""
        deadline = time.monotonic() + duration_s
        messages = []
        while (left_s := deadline - time.monotonic()) > 0:
            message = self.receive(left_s)
            if message is not None:
                messages.append(message)
        return messages

    def wait_for(
        self, predicate: Callable[[NotifyMessage], bool], timeout_s: float
    ) -> tuple[NotifyMessage | None, list[NotifyMessage]]:
        """Read until a message satisfies ``predicate`` or ``timeout_s`` passes.

        Returns the matching message (None on timeout) and every message read,
        including it, e.g. ``listener.wait_for(lambda m: "READY" in m.fields, 30)``.
        """
        deadline = time.monotonic() + timeout_s
        seen: list[NotifyMessage] = []
        while (left_s := deadline - time.monotonic()) > 0:
            message = self.receive(left_s)
            if message is None:
                continue
            seen.append(message)
            if predicate(message):
                return message, seen
        return None, seen

    def close(self) -> None:
        """Close the socket and remove its path (abstract names vanish by themselves)."""
        self._sock.close()
        if self.address.startswith("/"):
            try:
                os.unlink(self.address)
            except FileNotFoundError:
                pass

    def __enter__(self) -> NotifyListener:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
