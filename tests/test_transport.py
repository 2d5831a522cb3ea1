"""Beacon transport on loopback: broadcast and multicast both reach every daemon on the machine."""

import asyncio
import socket

import pytest
from fakeap_fixtures import free_udp_port

from apfd.shell.transport import BeaconTransport
from apfd.sim.stack import PICK_PORTS


async def _exchange(address: str, interface: str, n: int = 3) -> list[list[bytes]]:
    port = free_udp_port()
    inboxes: list[list[bytes]] = [[] for _ in range(n)]
    transports = [BeaconTransport(address, port, interface) for _ in range(n)]
    try:
        for t, box in zip(transports, inboxes):
            await t.start(lambda data, rx_s, rx_us, box=box: box.append(data))
        for i, t in enumerate(transports):
            t.send(f"beacon-{i}".encode())
        for _ in range(50):  # bounded: 1 s
            if all(len(box) >= n for box in inboxes):
                break
            await asyncio.sleep(0.02)
    finally:
        for t in transports:
            t.close()
    return inboxes


@pytest.mark.parametrize("address,interface", [("127.255.255.255", "0.0.0.0"), ("239.255.47.80", "127.0.0.1")])
async def test_every_daemon_hears_every_beacon(address, interface):
    inboxes = await _exchange(address, interface)
    expected = {f"beacon-{i}".encode() for i in range(3)}
    for box in inboxes:
        assert set(box) == expected  # each socket got all three, its own included


async def test_polled_transport_reads_on_poll_with_the_kernels_arrival_times():
    """Polled (the daemon's way): nothing is read until poll(); each datagram comes with when it
    arrived, not when it was read; a burst of HEAVY_PER_POLL or more arms the reader until a
    quiet poll."""
    import time

    from apfd.shell import transport as tr

    port = free_udp_port()
    rx = BeaconTransport("127.255.255.255", port, polled=True)
    tx = BeaconTransport("127.255.255.255", port)
    got: list[tuple[bytes, float, int]] = []
    try:
        await rx.start(lambda data, rx_s, rx_us: got.append((data, rx_s, rx_us)))
        assert rx.polled and rx.stamped
        sent_s, sent_us = time.monotonic(), time.time_ns() // 1000
        tx.send(b"one")
        await asyncio.sleep(0.2)
        assert got == []  # no reader: it waits for the tick
        rx.poll()
        ((data, rx_s, rx_us),) = got
        assert data == b"one"
        assert sent_s - 0.05 <= rx_s <= sent_s + 0.1  # its arrival, not the poll 0.2 s later
        assert sent_us - 50_000 <= rx_us <= sent_us + 100_000
        for i in range(tr.HEAVY_PER_POLL + 10):
            tx.send(b"x%d" % i)
        await asyncio.sleep(0.05)
        rx.poll()  # a burst (a flood): read on readiness from now on
        assert rx._reading
        await asyncio.sleep(0.05)
        assert len(got) == 1 + tr.HEAVY_PER_POLL + 10
        rx.poll()  # quiet again: back to polling
        assert not rx._reading
    finally:
        rx.close()
        tx.close()


def test_free_udp_ports_are_distinct_bindable_and_below_the_ephemeral_range(monkeypatch):
    ports = [free_udp_port() for _ in range(50)]
    assert len(set(ports)) == 50 and all(p in PICK_PORTS for p in ports)
    # Two test workers pick from blocks apart; a process outside pytest-xdist above them.
    blocks = []
    for worker in ("gw0", "gw1", None):
        if worker is None:
            monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
        else:
            monkeypatch.setenv("PYTEST_XDIST_WORKER", worker)
        blocks.append({free_udp_port() for _ in range(20)})
    assert not (blocks[0] & blocks[1]) and not (blocks[0] & blocks[2]) and not (blocks[1] & blocks[2])
    assert max(blocks[0]) < min(blocks[1]) and max(blocks[1]) < min(blocks[2])
    low = int(open("/proc/sys/net/ipv4/ip_local_port_range").read().split()[0])
    assert max(PICK_PORTS) < low  # no socket bound to port 0 is handed one of them
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", ports[-1]))  # free, as promised
