"""Beacon traffic for the daemon benchmark, as separate processes (no GIL shared with the
bench): ``neighbors`` simulates N authenticated vehicles beaconing; ``flood`` sends spoofed
packets as fast as asked. Both send only to loopback broadcast (127.255.255.255).

    python -m apfd.bench.traffic neighbors --port P --key-file K --home LAT,LON,ALT \\
        --count 100 --rate-hz 5 --duration-s 60 [--centre-north M]
    python -m apfd.bench.traffic flood --port P --rate 20000 --duration-s 20
    python -m apfd.bench.traffic stalls --duration-s 30    # when this machine does not run us

The senders print one JSON line when done (or on SIGTERM): ``{"sent": n, "duration_s": s,
"rate_per_s": r, "send_errors": e}``; ``stalls`` prints the gaps it saw.

The simulated vehicles fly as a loose swarm: offsets uniform in a disc of ``--radius-m``
(at least 50 m) around a centre that starts at ``--centre-north`` and moves north at
``--speed-m-s``; each drifts by up to 1 m/s about it. Their altitude is the mission's
(10 m above home, +-3 m), so none is ignored by a vertical margin.

The flood is the costliest packet to reject: right length, magic, version and key id, a
random sender id and a random 8-byte tag, so the receiver must compute the HMAC before it
can drop it (``bad_tag``).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import signal
import socket
import sys
import time

from apfd.core import beacon as bc
from apfd.shell import keys
from apfd.core.beacon import Beacon, Key, Status
from apfd.core.geo import GeoOrigin

BROADCAST = "127.255.255.255"


class _Stopped(Exception):
    pass


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    return s


def _on_term(*_: object) -> None:
    raise _Stopped()


def neighbors(args: argparse.Namespace) -> dict:
    lat0, lon0, alt0 = (float(x) for x in args.home.split(",")[:3])
    origin = GeoOrigin(lat0, lon0, alt0)
    key = keys.read_key(args.key_file, args.key_id) if args.key_file else None
    rng = random.Random(args.seed)
    swarm = []
    for i in range(args.count):
        r = math.sqrt(rng.uniform((50.0 / args.radius_m) ** 2, 1.0)) * args.radius_m
        a = rng.uniform(0, 2 * math.pi)
        swarm.append((args.first_id + i, r * math.cos(a), r * math.sin(a), rng.uniform(-3, 3),
                      rng.uniform(-1, 1), rng.uniform(-1, 1)))
    sock = _socket()
    dest = (BROADCAST, args.port)
    period = 1.0 / (args.rate_hz * max(1, args.count))  # beacons evenly spread, as unsynchronised senders
    t0 = time.monotonic()
    end = t0 + args.duration_s
    k = sent = errors = 0
    flags = Status.ARMED | Status.IN_AIR | Status.GPS_OK
    try:
        while True:
            due = t0 + k * period
            now = time.monotonic()
            if due >= end:
                break
            if due > now:
                time.sleep(due - now)
            sid, n0, e0, dd, wn, we = swarm[k % args.count]
            seq = 1 + k // args.count
            t = due - t0
            n = args.centre_north + args.speed_m_s * t + n0 + wn * t
            e = e0 + we * t
            lat, lon, alt = origin.to_geodetic(n, e, -(10.0 + dd))
            pkt = bc.encode(Beacon(sid, args.epoch, seq, time.time_ns() // 1000, lat, lon, alt,
                                   (args.speed_m_s + wn, we, 0.0), flags, 5.0), key)
            try:
                sock.sendto(pkt, dest)
                sent += 1
            except OSError:
                errors += 1
            k += 1
    except _Stopped:
        pass
    dur = time.monotonic() - t0
    return {"sent": sent, "duration_s": dur, "rate_per_s": sent / dur if dur > 0 else 0.0, "send_errors": errors}


def spoofed_packets(count: int, seed: int, key_id: int = 1) -> list[bytes]:
    """Well-formed beacons with random sender ids and a random tag (no key)."""
    rng = random.Random(seed)
    dummy = Key(key_id, bytes(32))  # only to produce the right layout; the tag is replaced
    out = []
    for _ in range(count):
        b = Beacon(rng.randrange(0, 65536), rng.randrange(0, 65536), rng.randrange(1, 1 << 32),
                   rng.randrange(0, 1 << 63), rng.uniform(-89, 89), rng.uniform(-179, 179),
                   rng.uniform(0, 500), (rng.uniform(-20, 20), rng.uniform(-20, 20), 0.0), Status.IN_AIR, 5.0)
        p = bytearray(bc.encode(b, dummy))
        p[bc.BODY_SIZE:] = rng.randbytes(bc.TAG_SIZE)
        out.append(bytes(p))
    return out


def flood(args: argparse.Namespace) -> dict:
    packets = spoofed_packets(4096, args.seed, args.key_id)
    sock = _socket()
    send = sock.sendto
    dest = (BROADCAST, args.port)
    batch = max(1, int(args.rate / 1000))  # one batch per millisecond
    t0 = time.monotonic()
    end = t0 + args.duration_s
    sent = errors = i = 0
    n = len(packets)
    try:
        while True:
            now = time.monotonic()
            if now >= end:
                break
            due = t0 + sent / args.rate
            if due > now:
                time.sleep(due - now)
            for _ in range(batch):
                try:
                    send(packets[i % n], dest)
                    sent += 1
                except OSError:  # the socket buffer is full: count and go on
                    errors += 1
                i += 1
    except _Stopped:
        pass
    dur = time.monotonic() - t0
    return {"sent": sent, "duration_s": dur, "rate_per_s": sent / dur if dur > 0 else 0.0, "send_errors": errors}


def stalls(args: argparse.Namespace) -> dict:
    """Sleep ``--sleep-ms`` at a time and record every wake-up later than ``--gap-ms``: the
    moments this process (and, if it is not the busy one, the whole machine) was not run.

    Returns the gaps as ``[start, end]`` on the shared monotonic clock, so that a daemon's
    late ticks can be matched against them, and a summary.
    """
    sleep_s = args.sleep_ms / 1000.0
    gap_s = args.gap_ms / 1000.0
    gaps: list[list[float]] = []
    t0 = last = time.monotonic()
    end = t0 + args.duration_s
    try:
        while last < end:
            time.sleep(sleep_s)
            now = time.monotonic()
            if now - last > gap_s:
                gaps.append([last, now])
            last = now
    except _Stopped:
        pass
    dur = max(1e-9, last - t0)
    lengths = sorted(b - a for a, b in gaps)
    # Phase of the gaps within a half second: a periodic stall (e.g. a 2 Hz kernel scan)
    # shows as most gaps in one 0.1 s bin.
    bins = [0] * 5
    for a, _ in gaps:
        bins[int((a % 0.5) / 0.1) % 5] += 1
    return {"duration_s": dur, "gaps": len(gaps), "gaps_per_s": len(gaps) / dur,
            "max_gap_s": lengths[-1] if lengths else 0.0,
            "gaps_over_10ms": sum(x > 0.01 for x in lengths), "stalled_share": sum(lengths) / dur,
            "half_second_phase_peak_share": max(bins) / len(gaps) if gaps else 0.0, "intervals": gaps}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    nb = sub.add_parser("neighbors")
    nb.add_argument("--port", type=int, required=True)
    nb.add_argument("--key-file")
    nb.add_argument("--key-id", type=int, default=1)
    nb.add_argument("--home", required=True, help="LAT,LON,ALT of the daemon's origin (home)")
    nb.add_argument("--count", type=int, default=100)
    nb.add_argument("--first-id", type=int, default=100)
    nb.add_argument("--rate-hz", type=float, default=5.0)
    nb.add_argument("--duration-s", type=float, default=30.0)
    nb.add_argument("--centre-north", type=float, default=0.0)
    nb.add_argument("--speed-m-s", type=float, default=8.0)
    nb.add_argument("--radius-m", type=float, default=600.0)
    nb.add_argument("--seed", type=int, default=3)
    nb.add_argument("--epoch", type=int, default=1, help="boot counter (a restarted sender raises it)")
    fl = sub.add_parser("flood")
    fl.add_argument("--port", type=int, required=True)
    fl.add_argument("--rate", type=float, default=20_000.0)
    fl.add_argument("--duration-s", type=float, default=20.0)
    fl.add_argument("--key-id", type=int, default=1)
    fl.add_argument("--seed", type=int, default=4)
    st = sub.add_parser("stalls")
    st.add_argument("--duration-s", type=float, default=10.0)
    st.add_argument("--sleep-ms", type=float, default=2.0)
    st.add_argument("--gap-ms", type=float, default=6.0)
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, _on_term)
    out = {"neighbors": neighbors, "flood": flood, "stalls": stalls}[args.what](args)
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
