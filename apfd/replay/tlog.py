"""ArduPilot telemetry logs (``.tlog``) of vehicles flown without apfd: tracks, separations,
and what apfd would have commanded.

A tlog is what a ground station (Mission Planner, MAVProxy, QGroundControl) records: each
MAVLink packet it received, after an 8-byte big-endian timestamp (microseconds since the
Unix epoch, the ground station's clock). One tlog may hold several vehicles (one system id
each), or each vehicle has its own tlog; both are read the same way and merged by system
id (a packet seen in two tlogs counts once).

What is reconstructed, from ``GLOBAL_POSITION_INT`` only:

* each vehicle's track: the tlog timestamp, lat/lon, AMSL altitude (for geometry: the
  vehicles' homes may lie at different heights) and the altitude above home (only to tell
  whether it is airborne: above :data:`AIRBORNE_REL_ALT_M`), and the NED velocity;
  positions in NED about the first position in the logs;
* separations: per pair, the minimum 3-D and horizontal distance while both are airborne,
  between samples too (straight lines between samples, exact closest approach), and the
  distance over time; and per vehicle, to each apfd neighbour it reported as ADSB_VEHICLE
  (apfd's ICAO block: what ``apfd-replay LOG --export tlog`` writes, and what an apfd
  vehicle sends its ground station) while the reporter is airborne (``seen_by``);
* what apfd would have commanded, per vehicle, at ``rate_hz`` while it is airborne: its own
  state is its latest sample (as the daemon's telemetry cache holds it), its neighbours the
  other vehicles' latest samples with their ages (up to ``neighbor_timeout_s``, as the
  neighbour table would), as cooperative apfd vehicles: "as if every vehicle had run apfd".
  It is open loop: the vehicles flew what they flew. The mission target is ``none`` by
  default, so the command is the avoidance velocity alone (zero when apfd would not have
  reacted; the vertical part is 0); ``last`` gives each vehicle its final position as the
  waypoint, so the command is what apfd would have flown towards it.

Clocks: the ground station's timestamps put all vehicles on one clock. With several tlogs
from several ground stations, those clocks must agree (NTP), or separations are off by the
clock difference times the speed.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from apfd import config as config_mod
from apfd.core import adsb, tick
from apfd.core.apf import ApfParams, ControllerMemory, Target
from apfd.core.geo import GeoOrigin
from apfd.core.mission import Mission, Progress
from apfd.core.rounding import rounded as _r
from apfd.core.state import NeighborState, OwnState
from apfd.sim.tracks import Track

AIRBORNE_REL_ALT_M = 1.0  # above home: in the air
GAP_S = 2.0  # no sample for this long: the track has a hole, nothing is interpolated across
# The daemon's defaults: no fresh own position, no tick; neighbours forgotten after this.
TELEMETRY_TIMEOUT_S = config_mod.SafetyConfig().telemetry_timeout_s
NEIGHBOR_TIMEOUT_S = config_mod.BeaconConfig().neighbor_timeout_s
RATE_HZ = config_mod.ApfConfig().rate_hz
GCS_SYSIDS = frozenset({255})  # ground stations: never a vehicle


class TlogError(ValueError):
    """A tlog that cannot be used (missing, no positions, one vehicle only)."""


@dataclass
class Fixes:
    """One vehicle's GLOBAL_POSITION_INT samples as the tlog holds them, in time order:
    (tlog time in Unix seconds, lat, lon, AMSL alt m, alt above home m, NED velocity m/s)."""

    sysid: int
    rows: list[tuple[float, float, float, float, float, tuple[float, float, float]]] = field(default_factory=list)
    duplicates: int = 0

    def __len__(self) -> int:
        return len(self.rows)


def track_of(vehicle_id: int, rows: Sequence[tuple], origin: GeoOrigin) -> Track:
    """A :class:`apfd.sim.tracks.Track` (times: Unix seconds) from geodetic rows, NED about ``origin``;
    airborne above :data:`AIRBORNE_REL_ALT_M` over home."""
    tr = Track(vehicle_id, (0.0, 0.0), ())
    for t, lat, lon, alt, rel_alt, (vn, ve, vd) in rows:
        n, e, d = origin.to_ned(lat, lon, alt)
        tr.append(t, n, e, d, vn, ve, vd, rel_alt > AIRBORNE_REL_ALT_M, 0)
    if len(tr):
        tr.start = (tr.north_m[0], tr.east_m[0])
    return tr


def latest(tr: Track, t: float) -> int | None:
    """Index of the latest sample at or before ``t``."""
    k = bisect.bisect_right(tr.t_s, t) - 1
    return k if k >= 0 else None


def _mavutil():
    # pymavlink's MAVLink-1 parser skips MAVLink-2 packets; the MAVLink-2 one reads both.
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "1.0") != "2.0":
        mavutil.set_dialect("ardupilotmega")
    return mavutil


def _messages(path: str | Path, kind: str, on_message: Callable[[Any, float], None]) -> None:
    """Hand every ``kind`` message of one tlog to ``on_message`` (with the percent read). pymavlink's own failures
    on a file that is not a tlog (a 30-byte file: AttributeError deep inside it) become
    TlogError naming the file: past this line nothing about the file is trusted."""
    mavutil = _mavutil()
    try:
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
    except Exception as exc:  # noqa: BLE001 - a foreign parser on a hostile file
        raise TlogError(f"{path}: not a readable tlog ({type(exc).__name__}: {str(exc)[:80]})") from None
    try:
        while True:
            try:
                msg = conn.recv_match(type=kind, blocking=False)
            except Exception as exc:  # noqa: BLE001
                raise TlogError(f"{path}: not a readable tlog ({type(exc).__name__}: {str(exc)[:80]})") from None
            if msg is None:
                return
            on_message(msg, conn.percent)
    finally:
        conn.close()


MAX_GAP_S = 60.0  # a longer silence in a tlog is skipped (a reconnect days later, a bad clock)
KEPT_GAP_S = 1.0  # what a skipped gap shrinks to


def skip_time_gaps(fixes: dict[int, Fixes]) -> tuple[dict[int, Fixes], list[dict[str, float]], Callable[[float], float]]:
    """Every silence longer than :data:`MAX_GAP_S` across all vehicles shrunk to
    :data:`KEPT_GAP_S`: (fixes with shifted times, the gaps skipped, the time map).

    The separations and the counterfactual run on a grid over the tlog's time span: one
    packet stamped 20 years later would make that grid 6e9 samples (47 GiB). The vehicles'
    relative timing is kept; the summary notes each gap.
    """
    times = sorted({r[0] for f in fixes.values() for r in f.rows})
    gaps = [(a, b) for a, b in zip(times, times[1:]) if b - a > MAX_GAP_S]
    if not gaps:
        return fixes, [], lambda t: t
    cuts = [(b, b - a - KEPT_GAP_S) for a, b in gaps]

    def shift(t: float) -> float:
        return t - sum(skipped for at, skipped in cuts if t >= at)

    out = {sid: dataclasses.replace(f, rows=[(shift(r[0]), *r[1:]) for r in f.rows]) for sid, f in fixes.items()}
    return out, [{"after_unix_s": a, "skipped_s": b - a - KEPT_GAP_S} for a, b in gaps], shift


def read(paths: Sequence[str | Path], on_progress: Callable[[float, str], None] | None = None) -> dict[int, Fixes]:
    """Every vehicle's position fixes from one or more tlogs, merged by system id.

    A packet seen twice (the same vehicle in two ground stations' tlogs) is kept once. A
    torn end (the ground station killed mid-write) is simply the end.
    """
    tracks: dict[int, Fixes] = {}
    seen: set[tuple] = set()
    samples: dict[int, list[tuple]] = {}
    for i, path in enumerate(paths):
        p = Path(path)
        if not p.is_file():
            raise TlogError(f"{p}: no such file")
        counted = [0]

        def on_fix(msg: Any, percent: float, i: int = i, p: Path = p) -> None:
            counted[0] += 1
            if on_progress is not None and counted[0] % 500 == 0:
                on_progress((i + percent / 100.0) / len(paths), f"reading {p.name}")
            sysid = msg.get_srcSystem()
            if sysid in GCS_SYSIDS:
                return
            key = (sysid, msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.vx, msg.vy, msg.vz)
            if key in seen:
                tracks.setdefault(sysid, Fixes(sysid)).duplicates += 1
                return
            seen.add(key)
            tracks.setdefault(sysid, Fixes(sysid))
            samples.setdefault(sysid, []).append(
                (float(msg._timestamp), msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                 msg.relative_alt * 1e-3, (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)))

        _messages(p, "GLOBAL_POSITION_INT", on_fix)
    for sysid, rows in samples.items():
        rows.sort(key=lambda r: r[0])
        tracks[sysid].rows = [r for r in rows if -90.0 <= r[1] <= 90.0 and -180.0 <= r[2] <= 180.0
                              and not (r[1] == 0.0 and r[2] == 0.0)]  # no fix yet: ArduPilot sends zeros
    return {sid: tr for sid, tr in sorted(tracks.items()) if len(tr)}


def build(fixes: dict[int, Fixes]) -> tuple[GeoOrigin, dict[int, Track]]:
    """Each vehicle's track, NED about the first position of all (the origin)."""
    if not fixes:
        raise TlogError("no GLOBAL_POSITION_INT with a position fix in the tlog(s)")
    first = min(fixes.values(), key=lambda f: f.rows[0][0])
    origin = GeoOrigin(*first.rows[0][1:4])
    return origin, {sid: track_of(sid, f.rows, origin) for sid, f in fixes.items()}


# --------------------------------------------------------------------------------------
# Separations

@dataclass
class Grid:
    """All tracks on one time grid (numpy arrays vehicles x samples; NaN where absent)."""

    ids: list[int]
    t_s: Any  # absolute Unix seconds
    north: Any
    east: Any
    down: Any
    airborne: Any


def grid(tracks: dict[int, Track], rate_hz: float) -> Grid:
    import numpy as np

    ids = sorted(tracks)
    t0 = min(tr.t_s[0] for tr in tracks.values())
    t1 = max(tr.t_s[-1] for tr in tracks.values())
    n = int(math.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    t = t0 + np.arange(n) / rate_hz
    shape = (len(ids), n)
    north, east, down = np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan)
    air = np.zeros(shape, dtype=bool)
    for row, sid in enumerate(ids):
        tr = tracks[sid]
        ts = np.asarray(tr.t_s)
        flying = np.asarray(tr.airborne, dtype=bool)
        inside = (t >= ts[0]) & (t <= ts[-1])
        hi = np.clip(np.searchsorted(ts, t, side="left"), 0, len(ts) - 1)
        lo = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
        no_gap = (ts[hi] - ts[lo]) <= GAP_S
        ok = inside & no_gap
        for arr, xs in ((north, tr.north_m), (east, tr.east_m), (down, tr.down_m)):
            arr[row, ok] = np.interp(t[ok], ts, np.asarray(xs))
        air[row] = ok & flying[lo] & flying[hi]
    return Grid(ids, t, north, east, down, air)


def _closest(dn, de, dd):
    """Closest approach within each interval between samples (straight lines), per sample."""
    import numpy as np

    p0n, p0e, p0d = dn[:-1], de[:-1], dd[:-1]
    vn, ve, vd = dn[1:] - p0n, de[1:] - p0e, dd[1:] - p0d
    a = vn * vn + ve * ve + vd * vd
    b = p0n * vn + p0e * ve + p0d * vd
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.where(a > 0.0, np.clip(-b / a, 0.0, 1.0), 0.0)
    cn, ce, cd = p0n + tau * vn, p0e + tau * ve, p0d + tau * vd
    return np.sqrt(cn * cn + ce * ce + cd * cd), tau


@dataclass
class Pair:
    a: int
    b: int
    min_distance_m: float | None  # 3-D, both airborne
    t_min_s: float | None  # since the logs' first sample
    min_horizontal_m: float | None
    t_min_horizontal_s: float | None
    seen_by: int | None = None  # b is apfd traffic as vehicle a reported it (ADSB_VEHICLE), not b's own track


def pairs(g: Grid, t0: float) -> list[Pair]:
    """Per pair of vehicles: the closest approach while both were airborne."""
    import numpy as np

    out = []
    for i in range(len(g.ids)):
        for j in range(i + 1, len(g.ids)):
            both = g.airborne[i] & g.airborne[j]
            valid = both[:-1] & both[1:]
            res: list[float | None] = []
            for dd in (g.down[j] - g.down[i], np.zeros_like(g.down[i])):
                if not valid.any():
                    res += [None, None]
                    continue
                d, tau = _closest(g.north[j] - g.north[i], g.east[j] - g.east[i], dd)
                d = np.where(valid, d, np.inf)
                k = int(np.argmin(d))
                dt = g.t_s[k + 1] - g.t_s[k]
                res += [float(d[k]), float(g.t_s[k] + tau[k] * dt - t0)]
            out.append(Pair(g.ids[i], g.ids[j], res[0], res[1], res[2], res[3]))
    return out


def pair_series(g: Grid, i: int, j: int):
    """Sampled 3-D distance between rows i and j (NaN unless both airborne)."""
    import numpy as np

    d = np.sqrt((g.north[i] - g.north[j]) ** 2 + (g.east[i] - g.east[j]) ** 2 + (g.down[i] - g.down[j]) ** 2)
    return np.where(g.airborne[i] & g.airborne[j], d, np.nan)


# --------------------------------------------------------------------------------------
# What apfd would have commanded

@dataclass
class VehicleReplay:
    sysid: int
    ticks: int = 0
    avoiding_ticks: int = 0
    t_rel_s: list[float] = field(default_factory=list)
    command: list[tuple[float, float, float]] = field(default_factory=list)
    avoiding: list[bool] = field(default_factory=list)
    nearest: list[tuple[int | None, float]] = field(default_factory=list)  # (id, horizontal m)
    max_command_m_s: float = 0.0
    t_max_command_s: float | None = None
    max_repulsion_m_s: float = 0.0
    intervals: list[tuple[float, float, list[int], float]] = field(default_factory=list)
    # (start, end, neighbour ids gated in, closest horizontal distance in it)


def _own(tr: Track, k: int) -> OwnState:
    return OwnState(tr.north_m[k], tr.east_m[k], tr.down_m[k], tr.vn_m_s[k], tr.ve_m_s[k], tr.vd_m_s[k])


def _neighbor(tr: Track, k: int, t: float) -> NeighborState:
    return NeighborState(tr.vehicle_id, tr.north_m[k], tr.east_m[k], tr.down_m[k], tr.vn_m_s[k], tr.ve_m_s[k],
                         tr.vd_m_s[k], t - tr.t_s[k], "beacon")


def counterfactual(tracks: dict[int, Track], params: ApfParams, target: str = "none", rate_hz: float = RATE_HZ,
                   neighbor_timeout_s: float = NEIGHBOR_TIMEOUT_S, avoid: bool = True,
                   on_progress: Callable[[float, str], None] | None = None) -> dict[int, VehicleReplay]:
    """Run :func:`apfd.core.tick.step` for every vehicle at ``rate_hz`` while it is airborne.

    Each vehicle's controller memory and mission progress are carried from tick to tick, as
    the daemon does while it commands; the positions are the recorded ones (open loop).
    """
    t0 = min(tr.t_s[0] for tr in tracks.values())
    period = 1.0 / rate_hz
    out: dict[int, VehicleReplay] = {}
    for vi, (sid, tr) in enumerate(sorted(tracks.items())):
        vr = out[sid] = VehicleReplay(sid)
        if target == "last":
            plan = Mission((Target(tr.north_m[-1], tr.east_m[-1], tr.down_m[-1]),), 1.0)
        else:
            plan = Mission((), 1.0)
        memory, progress = ControllerMemory(), Progress()
        others = [o for o in tracks.values() if o.vehicle_id != sid]
        n_ticks = int(math.floor((tr.t_s[-1] - tr.t_s[0]) * rate_hz)) + 1
        open_iv: list[Any] | None = None
        for i in range(n_ticks):
            t = tr.t_s[0] + i * period
            if on_progress is not None and i % 2000 == 0:
                on_progress((vi + i / n_ticks) / len(tracks), f"apfd on vehicle {sid}")
            k = latest(tr, t)
            if k is None or t - tr.t_s[k] > TELEMETRY_TIMEOUT_S or not tr.airborne[k]:
                if open_iv is not None:
                    vr.intervals.append(tuple(open_iv))  # type: ignore[arg-type]
                    open_iv = None
                continue
            own = _own(tr, k)
            n, e = own.north_m, own.east_m
            neighbors = []
            for o in (others if avoid else ()):
                ko = latest(o, t)
                if ko is not None and t - o.t_s[ko] <= neighbor_timeout_s:
                    neighbors.append(_neighbor(o, ko, t))
            res = tick.step(tick.TickInput(t, own, tuple(neighbors), progress, memory), plan, params, sid)
            memory, progress = res.memory, res.progress
            c = res.command
            t_rel = t - t0
            vr.ticks += 1
            vr.t_rel_s.append(t_rel)
            vr.command.append((c.vn_m_s, c.ve_m_s, c.vd_m_s))
            diag = res.diagnostics
            av = diag.avoiding
            vr.avoiding.append(av)
            near = min(((x.sender_id, math.hypot(n - x.north_m, e - x.east_m)) for x in neighbors),
                       key=lambda p: p[1], default=(None, math.inf))
            vr.nearest.append(near)
            speed = math.hypot(c.vn_m_s, c.ve_m_s)
            if speed > vr.max_command_m_s:
                vr.max_command_m_s, vr.t_max_command_s = speed, t_rel
            vr.max_repulsion_m_s = max(vr.max_repulsion_m_s, math.hypot(*diag.repulsion_sum))
            if av:
                vr.avoiding_ticks += 1
                gated = [x.sender_id for x in diag.neighbors if x.gated_in]
                if open_iv is None:
                    open_iv = [t_rel, t_rel + period, sorted(gated), near[1]]
                else:
                    open_iv[1] = t_rel + period
                    open_iv[2] = sorted(set(open_iv[2]) | set(gated))
                    open_iv[3] = min(open_iv[3], near[1])
            elif open_iv is not None:
                vr.intervals.append(tuple(open_iv))  # type: ignore[arg-type]
                open_iv = None
        if open_iv is not None:
            vr.intervals.append(tuple(open_iv))  # type: ignore[arg-type]
    return out


# --------------------------------------------------------------------------------------
# Summary (the JSON form; tables and plots: apfd.replay.report, apfd.replay.plots)

def summary(paths: Sequence[str | Path], tracks: dict[int, Track], duplicates: dict[int, int], origin: GeoOrigin,
            prs: list[Pair], reps: dict[int, VehicleReplay], params: ApfParams, sets: Sequence[str], target: str,
            rate_hz: float) -> dict[str, Any]:
    t0 = min(tr.t_s[0] for tr in tracks.values())
    period = 1.0 / rate_hz
    vehicles = []
    for sid, tr in tracks.items():
        vr = reps[sid]
        airborne = [k for k in range(len(tr)) if tr.airborne[k]]
        speeds = [math.hypot(vn, ve) for vn, ve in zip(tr.vn_m_s, tr.ve_m_s)]
        first_av = next((t for t, a in zip(vr.t_rel_s, vr.avoiding) if a), None)
        vehicles.append({
            "sysid": sid, "samples": len(tr), "duplicates_dropped": duplicates.get(sid, 0),
            "first_t_s": _r(tr.t_s[0] - t0), "last_t_s": _r(tr.t_s[-1] - t0),
            "airborne_from_s": _r(tr.t_s[airborne[0]] - t0) if airborne else None,
            "airborne_to_s": _r(tr.t_s[airborne[-1]] - t0) if airborne else None,
            "max_speed_m_s": _r(max(speeds)),
            "apfd": {
                "ticks": vr.ticks, "avoiding_ticks": vr.avoiding_ticks,
                "avoiding_s": _r(vr.avoiding_ticks * period),
                "first_avoiding_t_s": _r(first_av),
                "avoiding_intervals": [{"from_s": _r(a), "to_s": _r(b), "neighbors": ids, "closest_m": _r(d)}
                                       for a, b, ids, d in vr.intervals],
                "max_command_m_s": _r(vr.max_command_m_s), "t_max_command_s": _r(vr.t_max_command_s),
                "max_repulsion_m_s": _r(vr.max_repulsion_m_s),
            },
        })
    dists = [p.min_distance_m for p in prs if p.min_distance_m is not None]
    return {
        "tool": "apfd-replay", "source": "tlog", "files": [str(p) for p in paths], "set": list(sets),
        "params": dataclasses.asdict(params), "target": target, "rate_hz": rate_hz,
        "origin": {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg, "alt_m": origin.alt_m},
        "start_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
        "vehicles": vehicles,
        "pairs": [{k: _r(v) for k, v in dataclasses.asdict(p).items()} for p in prs],
        "min_separation_m": _r(min(dists)) if dists else None,
    }



def read_traffic(paths: Sequence[str | Path], origin: GeoOrigin,
                 shift: Callable[[float], float] = lambda t: t) -> dict[tuple[int, int], Track]:
    """apfd's neighbours as each vehicle reported them: ADSB_VEHICLE in apfd's ICAO block
    (:mod:`apfd.core.adsb`), keyed (reporting system id, neighbour's sender id), NED about
    ``origin``. Other ADS-B traffic is not a vehicle of the swarm and is left out. What the
    flight-log export writes; a ground station's tlog of an apfd swarm holds it too."""
    rows: dict[tuple[int, int], list[tuple]] = {}

    def on_report(msg: Any, _percent: float) -> None:
        sender = adsb.sender_of(msg.ICAO_address)
        if sender is None or msg.get_srcSystem() in GCS_SYSIDS:
            return
        h = math.radians(msg.heading / 100.0)
        v = msg.hor_velocity / 100.0
        rows.setdefault((msg.get_srcSystem(), sender), []).append(
            (shift(float(msg._timestamp)), msg.lat * 1e-7, msg.lon * 1e-7, msg.altitude * 1e-3,
             (v * math.cos(h), v * math.sin(h), -msg.ver_velocity / 100.0)))

    for path in paths:
        _messages(path, "ADSB_VEHICLE", on_report)
    out = {}
    for key, samples in sorted(rows.items()):
        samples.sort(key=lambda r: r[0])
        # airborne as far as it is concerned (above home: inf): the reporter decides
        out[key] = track_of(key[1], [(t, lat, lon, alt, math.inf, vel) for t, lat, lon, alt, vel in samples], origin)
    return out


def traffic_pairs(tracks: dict[int, Track], traffic: dict[tuple[int, int], Track], rate_hz: float,
                  t0: float) -> list[Pair]:
    """Each reporter and each neighbour it reported: the closest approach while it was airborne."""
    out = []
    for (reporter, sender), tr in traffic.items():
        own = tracks.get(reporter)
        if own is None:
            continue  # a reporter with no position of its own in the logs
        (p,) = pairs(grid({0: own, 1: tr}, rate_hz), t0)
        out.append(dataclasses.replace(p, a=reporter, b=sender, seen_by=reporter))
    return out


def analyse(paths: Sequence[str | Path], params: ApfParams, sets: Sequence[str] = (), target: str = "none",
            rate_hz: float = RATE_HZ, avoid: bool = True, on_progress: Callable[[float, str], None] | None = None):
    """Read, reconstruct, compare: (summary dict, tracks, grid, per-vehicle replays)."""
    if target not in ("none", "last"):
        raise TlogError(f"target {target!r}: expected none or last")
    if not 1.0 <= rate_hz <= 100.0:
        raise TlogError(f"rate {rate_hz!r} Hz: expected 1..100")
    fixes = read(paths, on_progress)
    if not fixes:
        raise TlogError(f"{', '.join(map(str, paths))}: no GLOBAL_POSITION_INT with a position fix")
    fixes, gaps, shift = skip_time_gaps(fixes)
    origin, tracks = build(fixes)
    traffic = read_traffic(paths, origin, shift)
    if len(tracks) < 2 and not traffic:
        raise TlogError(f"only one vehicle (system id {', '.join(map(str, tracks))}) and no apfd traffic "
                        "in the tlog(s): separations need two or more")
    g = grid(tracks, rate_hz)
    prs = pairs(g, float(g.t_s[0])) + traffic_pairs(tracks, traffic, rate_hz, float(g.t_s[0]))
    reps = counterfactual(tracks, params, target, rate_hz, avoid=avoid, on_progress=on_progress)
    doc = summary(paths, tracks, {sid: f.duplicates for sid, f in fixes.items()}, origin, prs, reps, params, sets,
                  target, rate_hz)
    doc["time_gaps"] = gaps
    return doc, tracks, g, reps
