"""The beacon edge: UDP sockets (broadcast or multicast), sending and draining them.

Where to send (see README, "Beacons"):
- one machine (demo, tests, SITL): broadcast to ``127.255.255.255``; every daemon binds the
  same port with SO_REUSEPORT and each receives every beacon (unicast would reach only one);
- a LAN of drones: a multicast group (e.g. ``239.255.47.80``, joined on the Wi-Fi interface's
  address) or the subnet's broadcast address. Never ``255.255.255.255`` from a test.

:class:`apfd.core.receive.BeaconReceiver` (pure) is the receive path behind the socket; its
drop reports come here (:func:`log_drop`).
"""

from __future__ import annotations

import asyncio
import ipaddress
import socket
from typing import Callable

from apfd.shell import logsetup

log = logsetup.get("apfd.beacon")


def log_drop(reason: str, total: int, size: int) -> None:
    """The receive path's drop report (:class:`apfd.core.receive.BeaconReceiver`), as a log event."""
    log.warning("beacon_dropped", reason=reason, total=total, size=size)


def _is_multicast(address: str) -> bool:
    try:
        return ipaddress.IPv4Address(address).is_multicast
    except ValueError:
        return False


def open_socket(address: str, port: int, interface: str = "0.0.0.0") -> socket.socket:
    """One UDP socket that both sends to ``address:port`` and receives on ``port``."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if hasattr(socket, "SO_REUSEPORT"):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    if _is_multicast(address):
        sock.bind(("", port))
        ifaddr = socket.inet_aton(interface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(address) + ifaddr)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, ifaddr)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    else:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        sock.bind(("", port) if interface == "0.0.0.0" else (interface, port))
    sock.setblocking(False)
    return sock


MAX_DATAGRAMS_PER_WAKE = 256  # bounded work per wake-up: a flood cannot starve the tick


class BeaconTransport:
    """Send encoded beacons, hand every received datagram to ``on_datagram``.

    Reads with ``loop.add_reader`` and drains up to ``MAX_DATAGRAMS_PER_WAKE`` datagrams per
    wake-up (asyncio's datagram transport reads one per loop iteration, which under a flood
    of 20 000 packets/s costs more in loop overhead than the decoding itself). Whatever the
    kernel cannot buffer (1 MiB) it drops; ``received`` counts what we read.
    """

    def __init__(self, address: str, port: int, interface: str = "0.0.0.0",
                 send_port: int | None = None) -> None:
        self.destination = (address, send_port or port)
        self._sock = open_socket(address, port, interface)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._on_datagram: Callable[[bytes], None] | None = None
        self.sent = 0
        self.send_failures = 0
        self.received = 0
        self.receive_errors = 0

    async def start(self, on_datagram: Callable[[bytes], None]) -> None:
        self._loop = asyncio.get_running_loop()
        self._on_datagram = on_datagram
        self._loop.add_reader(self._sock.fileno(), self._drain)

    def _drain(self) -> None:
        recv = self._sock.recv
        handle = self._on_datagram
        for _ in range(MAX_DATAGRAMS_PER_WAKE):
            try:
                data = recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error queued for an earlier send
                self.receive_errors += 1
                continue
            self.received += 1
            try:
                handle(data)
            except Exception as exc:  # the receive path never raises; if it did, count, go on
                self.receive_errors += 1
                log.error("receive_path_error", error=repr(exc))

    def send(self, packet: bytes) -> None:
        try:
            self._sock.sendto(packet, self.destination)
            self.sent += 1
        except OSError:  # buffer full, no route: UDP may drop, we count it
            self.send_failures += 1

    def close(self) -> None:
        if self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.remove_reader(self._sock.fileno())
            except (ValueError, OSError):
                pass
        self._sock.close()
