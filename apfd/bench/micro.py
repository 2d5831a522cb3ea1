"""Micro-benchmarks on one core: the control tick, the beacon codec, the receive path.

Each figure is the median over ``repeats`` timed batches of the per-call time (and the
fastest batch, which is what the code costs when nothing else competes for the core).
Inputs are seeded random values of realistic shape; nothing is cached between calls that
the daemon would not cache too (the controller memory is carried from tick to tick).
"""

from __future__ import annotations

import json
import math
import random
import statistics
import time
from typing import Callable

from apfd.core import beacon as bc
from apfd.core import tick
from apfd.core.apf import ControllerMemory, Target
from apfd.core.beacon import Beacon, Key, Keyring, Status
from apfd.core.geo import GeoOrigin
from apfd.core.mission import Mission, Progress
from apfd.core.neighbors import NeighborTable
from apfd.core.presets import make_params
from apfd.core.state import NeighborState, OwnState
from apfd.core.receive import BeaconReceiver
from apfd.shell import flightlog

TICK_PERIOD_S = 0.1  # the daemon's default apf.rate_hz = 10
ORIGIN = GeoOrigin(39.4816, -0.3462, 30.0)
SECRET = bytes(range(32))


def time_per_call(fn: Callable[[], object], *, budget_s: float = 0.5, repeats: int = 5) -> dict[str, float]:
    """Median and best per-call time of ``fn`` in microseconds over ``repeats`` batches."""
    # Calibrate: a batch should take about budget_s / repeats.
    loops = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(loops):
            fn()
        dt = time.perf_counter() - t0
        if dt >= 0.02 or loops >= 1 << 20:
            break
        loops *= 4
    per_batch = max(1, int(loops * (budget_s / repeats) / max(dt, 1e-9)))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(per_batch):
            fn()
        samples.append((time.perf_counter() - t0) / per_batch * 1e6)
    return {"median_us": statistics.median(samples), "best_us": min(samples), "calls": per_batch * repeats}


# --- 1. the controller -------------------------------------------------------------------

def random_neighbors(n: int, rng: random.Random, radius_m: float = 500.0) -> tuple[NeighborState, ...]:
    """``n`` neighbours uniform in a disc around the origin, flying in random directions."""
    out = []
    for i in range(n):
        r = radius_m * math.sqrt(rng.random())
        a = rng.uniform(0.0, 2.0 * math.pi)
        h = rng.uniform(0.0, 2.0 * math.pi)
        s = rng.uniform(0.0, 10.0)
        out.append(NeighborState(i + 2, r * math.cos(a), r * math.sin(a), -10.0 + rng.uniform(-3.0, 3.0),
                                 s * math.cos(h), s * math.sin(h), 0.0, rng.uniform(0.0, 0.2), "beacon"))
    out.sort(key=lambda nb: nb.sender_id)  # as NeighborTable.snapshot gives them
    return tuple(out)


def _controller_case(n: int, preset: str, seed: int) -> tuple[Callable[[], object], dict]:
    rng = random.Random(seed)
    params = make_params(preset)
    plan = Mission((Target(5000.0, 0.0, -10.0),), 1.0)
    own = OwnState(0.0, 0.0, -10.0, 8.0, 1.0, 0.0)
    neighbors = random_neighbors(n, rng)
    state = {"t": 0.0, "memory": ControllerMemory(), "progress": Progress()}

    def one() -> tick.TickOutput:
        state["t"] += TICK_PERIOD_S
        out = tick.step(tick.TickInput(state["t"], own, neighbors, state["progress"], state["memory"]),
                        plan, params, 1)
        state["memory"] = out.memory
        return out

    gated = sum(t.gated_in for t in one().diagnostics.neighbors)
    return one, {"gated_in": gated}


def controller(sizes: tuple[int, ...] = (1, 10, 100, 256), presets: tuple[str, ...] = ("paper", "safe"),
               budget_s: float = 0.5, seed: int = 1) -> dict:
    """``tick.step`` cost per tick by neighbour count and preset (µs, share of the tick)."""
    rows = []
    for preset in presets:
        for n in sizes:
            fn, extra = _controller_case(n, preset, seed)
            t = time_per_call(fn, budget_s=budget_s)
            rows.append({"preset": preset, "neighbors": n, **t, **extra,
                         "tick_share": t["median_us"] * 1e-6 / TICK_PERIOD_S})
    return {"tick_period_s": TICK_PERIOD_S, "neighbor_disc_m": 500.0, "rows": rows}


def daemon_tick_work(sizes: tuple[int, ...] = (10, 100), preset: str = "safe", budget_s: float = 0.5,
                     seed: int = 1, repeats: int = 5) -> dict:
    """What the daemon does per tick besides MAVSDK: the neighbour table's expire and
    snapshot, WGS84 -> NED for every neighbour, ``tick.step``, and the flight-log record
    (dicts + ``json.dumps``, as :class:`apfd.shell.flightlog.FlightLog` writes it).

    Ticks are 100 ms apart; before each (untimed) every neighbour's next beacon is filed,
    received 0-0.2 s before the tick, as the receive path would have done meanwhile.
    """
    rows = []
    for n in sizes:
        rng = random.Random(seed)
        params = make_params(preset)
        plan = Mission((Target(5000.0, 0.0, -10.0),), 1.0)
        own = OwnState(0.0, 0.0, -10.0, 8.0, 1.0, 0.0)
        table = NeighborTable(1, timeout_s=3.0, max_senders=256)
        senders = []
        for nb in random_neighbors(n, rng):
            lat, lon, alt = ORIGIN.to_geodetic(nb.north_m, nb.east_m, nb.down_m)
            senders.append((nb.sender_id, lat, lon, alt, (nb.vn_m_s, nb.ve_m_s, 0.0), rng.uniform(0.0, 0.2)))
        flags = Status.GPS_OK | Status.IN_AIR
        state = {"t": 0.0, "seq": 0, "memory": ControllerMemory(), "progress": Progress(), "bytes": 0}
        parts = dict.fromkeys(("table", "to_ned", "step", "record"), 0.0)
        mp_parts = {"record_msgpack": 0.0}
        pack = flightlog._packer()

        def one() -> None:
            t = state["t"] = state["t"] + TICK_PERIOD_S
            seq = state["seq"] = state["seq"] + 1
            for sid, lat, lon, alt, vel, age in senders:  # not timed: the receive path's work
                table.offer(Beacon(sid, 1, seq, 0, lat, lon, alt, vel, flags, 5.0), t - age)
            c0 = time.perf_counter()
            table.expire(t)
            snap = table.snapshot(t)
            c1 = time.perf_counter()
            neighbors = []
            for b, age in snap:
                nn, ne, nd = ORIGIN.to_ned(b.lat_deg, b.lon_deg, b.alt_m)
                vn, ve, vd = b.vel_ned_m_s
                neighbors.append(NeighborState(b.sender_id, nn, ne, nd, vn, ve, vd, age, "beacon"))
            c2 = time.perf_counter()
            inp = tick.TickInput(t, own, tuple(neighbors), state["progress"], state["memory"])
            out = tick.step(inp, plan, params, 1)
            state["memory"] = out.memory
            c3 = time.perf_counter()
            rec = {"kind": "tick", **tick.input_record(inp), "out": tick.output_record(out), "state": "avoiding",
                   "sent": True, "lateness_s": 0.001, "mode": "OFFBOARD", "geo": [39.0, -0.3, 40.0]}
            c3b = time.perf_counter()
            line = json.dumps(rec, separators=(",", ":"), allow_nan=True)
            c4 = time.perf_counter()
            frame = flightlog.encode_msgpack(rec, pack)  # the other encoding, timed apart
            c5 = time.perf_counter()
            mp_parts["record_msgpack"] += (c3b - c3) + (c5 - c4)  # the same dicts, packed instead
            state["bytes_msgpack"] = len(frame)
            parts["table"] += c1 - c0
            parts["to_ned"] += c2 - c1
            parts["step"] += c3 - c2
            parts["record"] += c4 - c3
            state["bytes"] = len(line)

        # Calibrate the batch to the budget, then time the parts only (not the filing).
        t0 = time.perf_counter()
        one()
        per_batch = max(1, int(budget_s / repeats / max(time.perf_counter() - t0, 1e-6)))
        samples = []
        samples_mp = []  # the same ticks with the msgpack record instead of the JSON one
        totals = dict.fromkeys(parts, 0.0)
        for _ in range(repeats):
            for k in parts:
                parts[k] = 0.0
            mp_parts["record_msgpack"] = 0.0
            for _ in range(per_batch):
                one()
            samples.append(sum(parts.values()) / per_batch * 1e6)
            samples_mp.append((sum(parts.values()) - parts["record"] + mp_parts["record_msgpack"]) / per_batch * 1e6)
            for k in parts:
                totals[k] += parts[k]
        med = statistics.median(samples)
        med_mp = statistics.median(samples_mp)
        whole = sum(totals.values())
        rows.append({"neighbors": n, "preset": preset, "median_us": med, "best_us": min(samples),
                     "median_us_msgpack": med_mp, "tick_share_msgpack": med_mp * 1e-6 / TICK_PERIOD_S,
                     "record_bytes_msgpack": state["bytes_msgpack"],
                     "calls": per_batch * repeats, "tick_share": med * 1e-6 / TICK_PERIOD_S,
                     "parts_share": {k: v / whole for k, v in totals.items()}, "record_bytes": state["bytes"],
                     "neighbors_in_record": len(snap_ids(table, state["t"]))})
    return {"rows": rows}


def snap_ids(table: NeighborTable, t: float) -> list[int]:
    return [b.sender_id for b, _ in table.snapshot(t)]


# --- 2. beacons --------------------------------------------------------------------------

def _beacon(rng: random.Random, sender: int, seq: int) -> Beacon:
    return Beacon(sender, 1, seq, 1_700_000_000_000_000 + seq * 200_000,
                  39.4816 + rng.uniform(-0.01, 0.01), -0.3462 + rng.uniform(-0.01, 0.01),
                  40.0 + rng.uniform(-3, 3), (rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-1, 1)),
                  Status.ARMED | Status.IN_AIR | Status.GPS_OK, 5.0)


def beacons(budget_s: float = 0.5, senders: int = 100, stream_len: int = 20_000, seed: int = 2) -> dict:
    """Encode+sign and decode+verify (one core), and the receive path
    (:meth:`BeaconReceiver.handle`: decode, verify, replay check, table) for valid beacons
    from ``senders`` vehicles and for spoofed ones (right shape, wrong tag: the costliest
    packet to reject, as it needs the HMAC)."""
    rng = random.Random(seed)
    keyring = Keyring(Key(1, SECRET))
    b = _beacon(rng, 7, 1)
    pkt = bc.encode(b, keyring)
    enc = time_per_call(lambda: bc.encode(b, keyring), budget_s=budget_s)
    dec = time_per_call(lambda: bc.decode(pkt, keyring), budget_s=budget_s)
    enc_plain = time_per_call(lambda: bc.encode(b, None), budget_s=budget_s / 2)
    plain = bc.encode(b, None)
    dec_plain = time_per_call(lambda: bc.decode(plain, None), budget_s=budget_s / 2)

    # The receive path: a stream in which every sender's seq increases (all accepted).
    stream = [bc.encode(_beacon(rng, 2 + i % senders, 1 + i // senders), keyring) for i in range(stream_len)]
    spoofed = []
    for i in range(4096):
        p = bytearray(bc.encode(_beacon(rng, rng.randrange(2, 65535), rng.randrange(1, 1 << 31)), keyring))
        p[40:48] = rng.randbytes(8)  # no key: the tag is a guess
        spoofed.append(bytes(p))

    def receive(packets: list[bytes]) -> dict[str, float]:
        receiver = BeaconReceiver(keyring, NeighborTable(1, timeout_s=3.0, max_senders=256))
        it = iter(range(1 << 62))
        n = len(packets)

        def one() -> str:
            i = next(it)
            # valid stream: never replay (a repeat is a stale_seq drop, a cheaper path)
            if i >= n and packets is stream:
                raise _StreamEnd
            return receiver.handle(packets[i % n], i * 1e-4)

        return _time_stream(one, n if packets is stream else None, budget_s)

    rx_valid = receive(stream)
    rx_spoof = receive(spoofed)
    rows = [
        {"op": "encode+sign (HMAC-SHA256)", **enc},
        {"op": "decode+verify (HMAC-SHA256)", **dec},
        {"op": "encode (auth off)", **enc_plain},
        {"op": "decode (auth off)", **dec_plain},
        {"op": f"receive path, valid ({senders} senders)", **rx_valid},
        {"op": "receive path, spoofed (bad tag)", **rx_spoof},
    ]
    for r in rows:
        r["per_s"] = 1e6 / r["median_us"]
    return {"rows": rows, "packet_bytes": len(pkt)}


class _StreamEnd(Exception):
    pass


def _time_stream(one: Callable[[], object], length: int | None, budget_s: float, repeats: int = 5) -> dict:
    """Per-call time over a finite stream (each item used once) or an endless one."""
    if length is None:
        return time_per_call(one, budget_s=budget_s, repeats=repeats)
    per_batch = max(1, length // repeats)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        done = 0
        try:
            for _ in range(per_batch):
                one()
                done += 1
        except _StreamEnd:
            pass
        if done:
            samples.append((time.perf_counter() - t0) / done * 1e6)
    return {"median_us": statistics.median(samples), "best_us": min(samples), "calls": per_batch * repeats}


# --- the vehicle model (what bounds the fast engine besides the controller) ----------------

def model_step(budget_s: float = 0.5) -> dict:
    """Cost of one 50 Hz physics step of :mod:`apfd.sim.model` for a vehicle in GUIDED flight."""
    from apfd.sim import model

    s = model.arm(model.initial_state(0.0, 0.0, mode=model.Mode.GUIDED)).state
    s = model.takeoff(s, 10.0).state
    for _ in range(50 * 60):
        if not s.taking_off:
            break
        s = model.step(s, model.DEFAULT_PARAMS, 0.02)
    s = model.set_velocity_setpoint(s, 8.0, 1.0, 0.0).state
    box = {"s": s}

    def one() -> None:
        box["s"] = model.step(box["s"], model.DEFAULT_PARAMS, 0.02)

    return time_per_call(one, budget_s=budget_s)
