"""Hostile input through the daemon's whole receive path (decode, verify, replay, table)."""

import random

from apfd.core import beacon as bc
from apfd.core.beacon import Beacon, Key, Keyring, Status
from apfd.core.neighbors import NeighborTable
from apfd.core.receive import BeaconReceiver

KEY = Keyring(Key(2, b"k" * 32), Key(1, b"o" * 32))


def good(sender=7, seq=1, epoch=1, key=KEY, t_s=None):
    t_us = 1_000_000 * (seq if t_s is None else t_s)  # sent at t_s (default: seq seconds)
    b = Beacon(sender, epoch, seq, t_us, 39.48, -0.34, 60.0, (1.0, -2.0, 0.0), Status.IN_AIR, 5.0)
    return bc.encode(b, key)


def receiver(own_id=1, max_senders=16):
    return BeaconReceiver(KEY, NeighborTable(own_id, timeout_s=3.0, max_senders=max_senders))


def test_fuzz_100k_mutated_and_random_packets_never_raise_and_are_counted():
    rx = receiver()
    rng = random.Random(1234)
    seeds = [good(sender=s, seq=q) for s in range(2, 6) for q in range(1, 5)]
    genuine = set(seeds)
    forged_accepted = 0
    for i in range(100_000):
        kind = i % 4
        if kind == 0:
            data = rng.randbytes(rng.randrange(0, 80))
        elif kind == 1:  # bit flips of a valid packet
            p = bytearray(rng.choice(seeds))
            for _ in range(rng.randrange(1, 4)):
                p[rng.randrange(len(p))] ^= 1 << rng.randrange(8)
            data = bytes(p)
        elif kind == 2:  # truncation / extension
            p = rng.choice(seeds)
            data = p[: rng.randrange(len(p))] if rng.random() < 0.5 else p + rng.randbytes(rng.randrange(1, 9))
        else:  # valid header, random body, random tag
            data = b"AP\x01\x02" + rng.randbytes(44)
        if rx.handle(data, i * 1e-4) == "accepted" and data not in genuine:
            forged_accepted += 1
    dropped = sum(v for k, v in rx.counters.items() if k != "datagrams")
    assert rx.counters["datagrams"] == 100_000
    # Only byte-identical genuine packets (an even number of flips on one bit) ever get in.
    assert forged_accepted == 0
    assert rx.table.counters["accepted"] <= len(genuine)
    assert dropped >= 99_000


def test_replayed_and_unauthenticated_beacons_are_dropped_and_counted():
    rx = receiver()
    p = good(seq=5)
    assert rx.handle(p, 0.0) == "accepted"
    assert rx.handle(p, 0.1) == "stale_seq"  # replayed
    assert rx.handle(good(seq=4), 0.2) == "stale_seq"  # older
    assert rx.handle(good(seq=6, key=None), 0.3) == "bad_unauthenticated"
    assert rx.handle(good(seq=7, key=Key(9, b"x" * 32)), 0.4) == "bad_unknown_key"
    assert rx.handle(good(seq=8, key=Keyring(Key(1, b"o" * 32))), 0.5) == "accepted"  # previous key: rotation
    assert rx.counters["stale_seq"] == 2 and rx.counters["bad_unauthenticated"] == 1


def test_sender_restart_with_new_epoch_is_accepted():
    rx = receiver()
    assert rx.handle(good(seq=100, epoch=3), 0.0) == "accepted"
    assert rx.handle(good(seq=1, epoch=4, t_s=101), 0.1) == "accepted"
    assert rx.handle(good(seq=99, epoch=3), 0.2) == "old_epoch"  # a beacon from before the restart, again
    # Sent after the restart under the old epoch: a second live sender with this id, not a replay.
    assert rx.handle(good(seq=101, epoch=3, t_s=102), 0.3) == "stream_conflict"


def test_spoofed_sender_flood_is_bounded_by_the_cap():
    rx = receiver(max_senders=16)
    for i in range(20_000):
        rx.handle(good(sender=100 + i % 5000, seq=1 + i // 5000), i * 5e-5)
    assert len(rx.table) == 16
    assert rx.counters["table_full"] > 0


def test_own_beacon_looping_back_is_ignored_quietly():
    rx = receiver(own_id=7)
    assert rx.handle(good(sender=7), 0.0) == "own_id"
    assert "own_id" not in rx.counters  # expected traffic, not a drop


def test_drops_are_reported_at_most_once_per_reason_per_window():
    reports = []
    rx = BeaconReceiver(KEY, NeighborTable(1, timeout_s=3.0), report=lambda *r: reports.append(r))
    for i in range(1000):  # a flood of junk over 20 s
        rx.handle(b"junk", i * 0.02)
    rx.handle(good(seq=1, key=None), 20.0)
    assert rx.counters["bad_length"] == 1000
    assert [r[0] for r in reports] == ["bad_length", "bad_length", "bad_unauthenticated"]
    assert reports[1][1] == 501 and reports[0][2] == 4  # the running total, the datagram size
