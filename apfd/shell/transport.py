"""The beacon edge: UDP sockets (broadcast or multicast) and the receive path.

Where to send (see README, "Beacons"):
- one machine (demo, tests, SITL): broadcast to ``127.255.255.255``; every daemon binds the
  same port with SO_REUSEPORT and each receives every beacon (unicast would reach only one);
- a LAN of drones: a multicast group (e.g. ``239.255.47.80``, joined on the Wi-Fi interface's
  address) or the subnet's broadcast address. Never ``255.255.255.255`` from a test.

:class:`BeaconReceiver` is the whole receive path minus the socket (decode, authenticate,
replay check, neighbour table), so the fuzz and flood tests drive exactly what the daemon runs.
"""

from __future__ import annotations

import asyncio
import ipaddress
import socket
from typing import Callable

from apfd.core import beacon as beacon_codec
from apfd.shell import logsetup
from apfd.core.beacon import BeaconError
from apfd.core.neighbors import NeighborTable, Verdict

log = logsetup.get("apfd.beacon")

LOG_EVERY_S = 10.0  # one event per drop reason per this long: a flood must not flood the log


class BeaconReceiver:
    """Decode, verify and file one datagram. Time is an argument; nothing here blocks."""

    def __init__(self, key: beacon_codec.KeyArg, table: NeighborTable) -> None:
        self.key = key
        self.table = table
        self.counters: dict[str, int] = {"datagrams": 0}
        self._last_logged: dict[str, float] = {}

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
            verdict = self.table.offer(decoded, rx_time_s, rx_clock_us=rx_clock_us)
            if verdict is Verdict.ACCEPTED:
                return "accepted"
            reason = verdict.value
            if verdict is Verdict.OWN_ID:
                return reason  # our own broadcast looping back: expected, not an error
        self.counters[reason] = self.counters.get(reason, 0) + 1
        last = self._last_logged.get(reason)
        if last is None or rx_time_s - last >= LOG_EVERY_S:
            self._last_logged[reason] = rx_time_s
            log.warning("beacon_dropped", reason=reason, total=self.counters[reason], size=len(data))
        return reason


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
