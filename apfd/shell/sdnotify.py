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

:class:`apfd.core.liveness.WatchdogGate` (pure) decides from the control loop's tick history
whether a ping is deserved, so that a stalled or chronically late loop stops pinging and
systemd restarts the daemon. The receiving half, for tests, is ``tests/notify_listener.py``.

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

import os
import socket
from collections.abc import Mapping

__all__ = ["Notifier", "socket_address"]

# systemd reads at most this much of a notification (NOTIFY_BUFFER_MAX is PIPE_BUF).
MAX_DATAGRAM_BYTES = 4096
# STATUS= is shown by `systemctl status`; keep it one readable line.
STATUS_MAX_CHARS = 200


def socket_address(address: str) -> str | bytes | None:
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
        self._sockaddr = socket_address(address) if address else None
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

        Ping at least twice per interval (:meth:`apfd.core.liveness.WatchdogGate.for_loop` does).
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
            if len(payload) > MAX_DATAGRAM_BYTES:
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
