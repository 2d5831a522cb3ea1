"""``apfd-replay LOG --export FORMAT``: a flight log in the tools people already use.

Formats (:data:`EXPORTERS`; one ``--export`` option, one entry per format):

``tlog``
    A MAVLink telemetry log that Mission Planner, MAVExplorer and QGC's replay open, and that
    :mod:`apfd.replay.tlog` reads back. Per tick, from system id = the vehicle id (component
    191, a companion computer): GLOBAL_POSITION_INT (own position and velocity, from the
    tick's NED about the flight's origin; ``relative_alt`` is the height above the origin),
    ADSB_VEHICLE for every neighbour the tick saw (beacon neighbours in apfd's ICAO block,
    :mod:`apfd.core.adsb`; ADS-B traffic with its own ICAO), NAMED_VALUE_FLOAT ``APFD_VN``,
    ``APFD_VE``, ``APFD_VD`` (the command, m/s) and ``APFD_DMIN`` (horizontal distance to the
    closest neighbour, m), and a HEARTBEAT a second; STATUSTEXT for every state change and
    every avoidance manoeuvre's start and end, the texts the daemon sends
    (:mod:`apfd.core.statustext`). Times are the flight's wall clock (the start record's
    ``wall_time_s`` plus the monotonic time since).
``jsonl``
    Every record as one JSON line: what a ``log.flight_format: msgpack`` log holds, for jq.
``csv``
    One row per tick: time (UTC, seconds since the run's first tick), state, own position
    (lat, lon, alt and NED), velocity, the command, whether apfd commanded, the number of
    neighbours, the closest one and its horizontal distance. For spreadsheets and pandas.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

from apfd.core import adsb, statustext, tick
from apfd.core.geo import GeoOrigin
from apfd.core.state import NeighborState, OwnState
from apfd.replay import tlogwriter
from apfd.replay.flights import ReadCounts, ReplayError, RunLog, iter_records

__all__ = ["EXPORTERS", "export", "default_path", "ExportResult"]


@dataclass
class ExportResult:
    path: Path
    ticks: int
    rows: int  # frames (tlog) or rows (csv)


@dataclass
class _Tick:
    t_s: float
    wall_s: float
    state: str
    sent: bool
    own: OwnState
    neighbors: list[NeighborState]
    command: list[float]
    gated: set[int]  # neighbours gated in (diagnostics)
    origin: GeoOrigin


def _wall(start: dict) -> Callable[[float], float]:
    wall0, mono0 = start.get("wall_time_s"), start.get("t_s")
    if not isinstance(wall0, (int, float)) or not isinstance(mono0, (int, float)):
        raise ReplayError("start record has no wall_time_s / t_s: the export needs the flight's clock")
    return lambda t_s: wall0 + (t_s - mono0)


def _events(run: RunLog) -> Iterator[tuple[str, object]]:
    """("state", record) and ("tick", _Tick) in log order."""
    wall = _wall(run.start)
    origin: GeoOrigin | None = None
    for rec, path, lineno in iter_records(run, ReadCounts()):
        kind = rec.get("kind")
        try:
            if kind == "origin":
                origin = GeoOrigin(rec["lat_deg"], rec["lon_deg"], rec["alt_m"])
            elif kind == "state":
                yield "state", rec
            elif kind == "tick":
                if origin is None:
                    raise ReplayError(f"{path}:{lineno}: tick before the origin record")
                inp = tick.input_from_record(rec)  # the replay's reading (old logs' keys too)
                diag = rec["out"].get("diag") or {}
                yield "tick", _Tick(
                    inp.t_s, wall(inp.t_s), rec.get("state", ""), bool(rec.get("sent")), inp.own,
                    list(inp.neighbors), list(rec["out"]["command"]),
                    {t["id"] for t in diag.get("neighbors") or () if t.get("gated_in")},
                    origin)
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ReplayError):
                raise
            raise ReplayError(f"{path}:{lineno}: not a valid {kind} record ({exc!r})") from None


def _closest(t: _Tick) -> tuple[int | None, float]:
    return min(((n.sender_id, math.hypot(n.north_m - t.own.north_m, n.east_m - t.own.east_m)) for n in t.neighbors),
               key=lambda p: p[1], default=(None, math.inf))


def _neighbor_adsb(n: NeighborState, origin: GeoOrigin) -> dict:
    lat, lon, alt = origin.to_geodetic(n.north_m, n.east_m, n.down_m)
    if n.kind == "adsb":  # traffic the autopilot reported: keep its own ICAO address
        icao = n.sender_id - adsb.ADSB_ID_BASE
        callsign = f"{icao:06X}"
    else:
        icao, callsign = adsb.icao_of(n.sender_id), adsb.callsign_of(n.sender_id)
    return adsb.adsb_fields(icao, callsign, lat, lon, alt, (n.vn_m_s, n.ve_m_s, n.vd_m_s), n.age_s)


def export_tlog(run: RunLog, path: Path) -> ExportResult:
    sysid = run.vehicle_id
    if not 1 <= sysid <= 254:
        raise ReplayError(f"vehicle id {sysid} is not a MAVLink system id (1..254): a .tlog cannot name it")
    wall = _wall(run.start)
    mono0 = run.start["t_s"]
    manoeuvres = statustext.ManoeuvreTracker()
    ticks = 0
    last_heartbeat_s = -math.inf
    with tlogwriter.TlogWriter(path) as w:
        def text(m: statustext.Message, wall_s: float) -> None:
            w.write("STATUSTEXT", {"severity": int(m.severity), "text": m.text, "id": 0, "chunk_seq": 0}, wall_s, sysid)

        for kind, ev in _events(run):
            if kind == "state":
                t_s = ev.get("t_s", mono0)
                text(statustext.state_change(ev["state"], ev.get("event", "?")), wall(t_s))
                continue
            t: _Tick = ev  # type: ignore[assignment]
            ticks += 1
            boot_ms = max(0, round((t.t_s - mono0) * 1000))
            if t.wall_s - last_heartbeat_s >= 1.0:
                last_heartbeat_s = t.wall_s
                w.write("HEARTBEAT", tlogwriter.heartbeat_fields(), t.wall_s, sysid)
            lat, lon, alt = t.origin.to_geodetic(t.own.north_m, t.own.east_m, t.own.down_m)
            w.write("GLOBAL_POSITION_INT", tlogwriter.global_position_int_fields(
                boot_ms, lat, lon, alt, -t.own.down_m, (t.own.vn_m_s, t.own.ve_m_s, t.own.vd_m_s)), t.wall_s, sysid)
            for n in t.neighbors:
                w.write("ADSB_VEHICLE", _neighbor_adsb(n, t.origin), t.wall_s, sysid)
            for name, value in zip(("APFD_VN", "APFD_VE", "APFD_VD"), t.command):
                w.write("NAMED_VALUE_FLOAT", {"time_boot_ms": boot_ms, "name": name, "value": float(value)},
                        t.wall_s, sysid)
            _, dmin = _closest(t)
            if math.isfinite(dmin):
                w.write("NAMED_VALUE_FLOAT", {"time_boot_ms": boot_ms, "name": "APFD_DMIN", "value": dmin},
                        t.wall_s, sysid)
            for m in manoeuvres.update(t.t_s, t.own, t.neighbors, t.gated):
                text(m, t.wall_s)
        frames = w.frames
    return ExportResult(path, ticks, frames)


CSV_COLUMNS = ["utc", "t_rel_s", "vehicle_id", "state", "commanding", "lat_deg", "lon_deg", "alt_m",
               "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "cmd_vn_m_s", "cmd_ve_m_s",
               "cmd_vd_m_s", "neighbors", "closest_id", "closest_m", "avoiding"]


def export_csv(run: RunLog, path: Path) -> ExportResult:
    ticks = 0
    t0: float | None = None
    with open(path, "w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow(CSV_COLUMNS)
        for kind, ev in _events(run):
            if kind != "tick":
                continue
            t: _Tick = ev  # type: ignore[assignment]
            ticks += 1
            t0 = t.t_s if t0 is None else t0
            lat, lon, alt = t.origin.to_geodetic(t.own.north_m, t.own.east_m, t.own.down_m)
            cid, dmin = _closest(t)
            utc = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t.wall_s)) + f".{int(t.wall_s % 1 * 1000):03d}Z"
            o = t.own
            out.writerow([utc, repr(t.t_s - t0), run.vehicle_id, t.state, int(t.sent), repr(lat), repr(lon),
                          repr(alt), repr(o.north_m), repr(o.east_m), repr(o.down_m), repr(o.vn_m_s), repr(o.ve_m_s),
                          repr(o.vd_m_s), *map(repr, t.command), len(t.neighbors), "" if cid is None else cid,
                          "" if cid is None else repr(dmin), int(bool(t.gated))])
    return ExportResult(path, ticks, ticks)


def export_jsonl(run: RunLog, path: Path) -> ExportResult:
    """Every record of the run as JSON lines, the daemon's ``jsonl`` encoding (a msgpack log
    for people and jq; the same floats: NaN stays NaN)."""
    ticks = rows = 0
    with open(path, "w", encoding="utf-8") as f:
        for rec, _, _ in iter_records(run, ReadCounts()):
            f.write(json.dumps(rec, separators=(",", ":"), allow_nan=True) + "\n")
            rows += 1
            ticks += rec.get("kind") == "tick"
    return ExportResult(path, ticks, rows)


EXPORTERS: dict[str, Callable[[RunLog, Path], ExportResult]] = {"tlog": export_tlog, "csv": export_csv,
                                                               "jsonl": export_jsonl}


def default_path(run: RunLog, fmt: str, out_dir: Path | None = None) -> Path:
    """``<run name>.<fmt>`` in ``out_dir`` (default: the current directory)."""
    return (out_dir or Path.cwd()) / f"{run.name}.{fmt}"


def export(runs: list[RunLog], fmt: str, output: str | None) -> list[ExportResult]:
    """Export each run; ``output`` is a file (one run) or a directory (several), else the cwd."""
    if fmt not in EXPORTERS:
        raise ReplayError(f"--export {fmt!r}: expected one of {', '.join(sorted(EXPORTERS))}")
    target = Path(output) if output else None
    if target is not None and len(runs) > 1 and not target.is_dir():
        raise ReplayError(f"--output {output!r}: {len(runs)} runs need an existing directory")
    results = []
    for run in runs:
        if target is None or target.is_dir():
            path = default_path(run, fmt, target)
        else:
            path = target
        if not path.parent.is_dir():
            raise ReplayError(f"--output {str(path)!r}: directory {str(path.parent)!r} does not exist")
        try:
            results.append(EXPORTERS[fmt](run, path))
        except OSError as exc:
            raise ReplayError(f"{path}: cannot write: {exc.strerror or exc}") from None
    return results
