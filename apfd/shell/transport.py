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
import struct
import time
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
HEAVY_PER_POLL = MAX_DATAGRAMS_PER_WAKE  # this many between two polls: read on readiness until it calms
SO_TIMESTAMPNS = 35  # Linux (asm-generic and x86): the kernel stamps each datagram's arrival
_TIMESPEC = struct.Struct("@qq")
MAX_QUEUED_S = 5.0  # a stamp older than this (or in the future: a clock step) is not believed

# (datagram, arrival on the monotonic clock in s, arrival on the wall clock in us)
OnDatagram = Callable[[bytes, float, int], None]


class BeaconTransport:
    """Send encoded beacons, hand every received datagram to ``on_datagram`` with its arrival
    time (monotonic seconds, wall-clock microseconds).

    Two ways to read. By default on readiness (``loop.add_reader``), up to
    ``MAX_DATAGRAMS_PER_WAKE`` per wake-up (asyncio's datagram transport reads one per loop
    iteration, which under a flood of 20 000 packets/s costs more in loop overhead than the
    decoding itself). ``polled=True``: the owner calls :meth:`poll` every tick and the loop
    does not wake for each beacon (on a busy swarm 5 a second per neighbour, each wake-up
    costing more than the beacon's decoding); the kernel's arrival stamp (SO_TIMESTAMPNS) keeps
    every beacon's age exact. While traffic is heavy (``HEAVY_PER_POLL`` or more between two
    polls: a flood) it reads on readiness as well, so that the socket buffer (1 MiB) does not
    overflow and drop the good beacons among the bad. Without kernel stamps it never polls.
    Whatever the kernel cannot buffer it drops; ``received`` counts what we read.
    """

    def __init__(self, address: str, port: int, interface: str = "0.0.0.0",
                 send_port: int | None = None, polled: bool = False) -> None:
        self.destination = (address, send_port or port)
        self._sock = open_socket(address, port, interface)
        self.stamped = True
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            self.stamped = False
        self.polled = polled and self.stamped
        self._loop: asyncio.AbstractEventLoop | None = None
        self._on_datagram: OnDatagram | None = None
        self._reading = False  # the reader is armed
        self._since_poll = 0  # datagrams read since the last poll
        self.sent = 0
        self.send_failures = 0
        self.received = 0
        self.receive_errors = 0

    async def start(self, on_datagram: OnDatagram) -> None:
        self._loop = asyncio.get_running_loop()
        self._on_datagram = on_datagram
        if not self.polled:
            self._arm(True)

    def poll(self) -> None:
        """Read what has arrived (the owner's tick); arm the reader while traffic is heavy."""
        if self._on_datagram is None:
            return
        self._drain()
        if self.polled:
            self._arm(self._since_poll >= HEAVY_PER_POLL)
        self._since_poll = 0

    def _arm(self, on: bool) -> None:
        if on != self._reading and self._loop is not None:
            if on:
                self._loop.add_reader(self._sock.fileno(), self._drain)
            else:
                self._loop.remove_reader(self._sock.fileno())
            self._reading = on

    def _drain(self) -> None:
        handle = self._on_datagram
        mono_s, wall_ns = time.monotonic(), time.time_ns()
        # Read as they come (the reader armed): the drain's time is their arrival, and recv costs
        # a third of recvmsg with its stamp (1.3 us a datagram: 3 % of a core in a 20 000/s flood).
        stamped = not self._reading
        for _ in range(MAX_DATAGRAMS_PER_WAKE):
            try:
                if stamped:
                    data, anc, _, _ = self._sock.recvmsg(2048, 64)
                else:
                    data, anc = self._sock.recv(2048), ()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error queued for an earlier send
                self.receive_errors += 1
                continue
            self.received += 1
            self._since_poll += 1
            rx_s, rx_us = arrival(anc, mono_s, wall_ns)
            try:
                handle(data, rx_s, rx_us)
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


def arrival(ancillary: list, mono_s: float, wall_ns: int) -> tuple[float, int]:
    """A datagram's arrival (monotonic s, wall us) from its kernel stamp (wall clock), read
    against the clocks at the drain; without a believable stamp, the drain's own time."""
    for level, kind, raw in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(raw)
            queued_s = (wall_ns - (sec * 1_000_000_000 + nsec)) * 1e-9
            if 0.0 <= queued_s <= MAX_QUEUED_S:
                return mono_s - queued_s, (sec * 1_000_000_000 + nsec) // 1000
    return mono_s, wall_ns // 1000
