"""Beacon transport on loopback: broadcast and multicast both reach every daemon on the machine."""

import asyncio

import pytest
from fakeap_fixtures import free_udp_port

from apfd.shell.transport import BeaconTransport


async def _exchange(address: str, interface: str, n: int = 3) -> list[list[bytes]]:
    port = free_udp_port()
    inboxes: list[list[bytes]] = [[] for _ in range(n)]
    transports = [BeaconTransport(address, port, interface) for _ in range(n)]
    try:
        for t, box in zip(transports, inboxes):
            await t.start(box.append)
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
