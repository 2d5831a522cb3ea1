"""The receiving end of ``NOTIFY_SOCKET`` (what systemd is to the daemon), for tests.

Import from tests: ``from notify_listener import NotifyListener``.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

from apfd.shell.sdnotify import MAX_DATAGRAM_BYTES, socket_address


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
        sockaddr = socket_address(address)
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
            MAX_DATAGRAM_BYTES, socket.CMSG_SPACE(ucred_size)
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
