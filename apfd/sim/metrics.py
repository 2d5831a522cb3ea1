"""Metrics from ground-truth tracks, the same for every engine.

Definitions (what the table and ``--json`` report):

* ``total_time_s``: airborne at the mission start -> touched down and disarmed (the paper's
  "from the moment UAVs are airborne until they have landed"). None if it never landed.
* ``reference_time_s``: the same vehicle's total time in the reference run (the same
  scenario with avoidance off for everyone); ``excess_time_s`` = total - reference.
* ``min_distance_m``: the smallest *true 3-D distance* (horizontal and vertical together)
  to any other vehicle, while both are in the air. Between samples the two vehicles are
  taken to move in straight lines and the exact closest approach of each interval is used,
  so a pass between two samples is not missed (with 10 Hz samples and accelerations of a
  few m/s^2 the error is millimetres). Vehicles on the ground are not counted: a landed
  vehicle is no airspace conflict.
* ``completed``: every waypoint reached (by the vehicle's own mission sequencer) and landed.
* ``deadlock``: a vehicle that is not done (landed) within 3x its reference time.
* ``min_separation_m``: the smallest min_distance_m; ``loss_of_separation`` when it is below
  the scenario's ``separation_m`` (15 m by default).

Hovering vehicles (``hover: true``) have no times and cannot deadlock; they count as
other vehicles for everyone's distances.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

import numpy as np

from apfd.core.rounding import rounded as _r
from apfd.sim.tracks import RunResult, Track

__all__ = ["VehicleMetrics", "Report", "evaluate", "resample", "min_distances", "pair_distance_series",
           "DEADLOCK_FACTOR", "GRID_HZ", "format_table"]

DEADLOCK_FACTOR = 3.0
GRID_HZ = 10  # common time grid the tracks are put on
GRID_DT_S = 1.0 / GRID_HZ


@dataclass
class VehicleMetrics:
    id: int
    total_time_s: float | None
    reference_time_s: float | None
    excess_time_s: float | None
    min_distance_m: float | None
    completed: bool | None
    closest_id: int | None = None
    t_min_distance_s: float | None = None
    deadlock: bool | None = None
    avoid: bool = True
    hover: bool = False


@dataclass
class Report:
    scenario: str
    engine: str
    seed: int
    params: dict[str, Any]
    vehicles: list[VehicleMetrics]
    min_separation_m: float | None
    loss_of_separation: bool
    separation_m: float = 15.0
    deadlock: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The issue's JSON shape (its keys first), with extra keys after."""
        out: dict[str, Any] = {
            "scenario": self.scenario, "engine": self.engine, "seed": self.seed, "params": self.params,
            "vehicles": [_round_dict(asdict(v)) for v in self.vehicles],
            "min_separation_m": _r(self.min_separation_m),
            "loss_of_separation": self.loss_of_separation,
            "separation_m": self.separation_m,
            "deadlock": self.deadlock,
        }
        out.update(self.extra)
        return out

    @property
    def excess_times(self) -> list[float]:
        return [v.excess_time_s for v in self.vehicles if v.excess_time_s is not None]


def _round_dict(d: dict) -> dict:
    return {k: _r(v) for k, v in d.items()}


# --------------------------------------------------------------------------------------
# Resampling and distances

@dataclass
class Resampled:
    """Tracks on one time grid: arrays (vehicles x samples); positions NaN where absent."""

    ids: list[int]
    t_s: np.ndarray
    north: np.ndarray
    east: np.ndarray
    down: np.ndarray
    airborne: np.ndarray  # bool


def resample(tracks: dict[int, Track], rate_hz: int = GRID_HZ) -> Resampled:
    """Put every track on one grid (i / rate_hz from 0), linear in between."""
    ids = sorted(tracks)
    t_end = max((tr.t_s[-1] for tr in tracks.values() if len(tr)), default=0.0)
    n = int(math.floor(t_end * rate_hz + 1e-9)) + 1
    grid = np.arange(n) / float(rate_hz)  # i / 10: the very floats the fast engine samples at
    shape = (len(ids), n)
    north, east, down = np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan)
    air = np.zeros(shape, dtype=bool)
    for row, vid in enumerate(ids):
        tr = tracks[vid]
        if len(tr) == 0:
            continue
        t = np.frombuffer(tr.t_s, dtype=np.float64)
        inside = (grid >= t[0]) & (grid <= t[-1])
        for arr, src in ((north, tr.north_m), (east, tr.east_m), (down, tr.down_m)):
            arr[row, inside] = np.interp(grid[inside], t, np.frombuffer(src, dtype=np.float64))
        a = np.frombuffer(tr.airborne, dtype=np.int8).astype(bool)
        # Airborne at a grid time when both samples around it are (touchdown ends the flight).
        idx_hi = np.clip(np.searchsorted(t, grid[inside], side="left"), 0, len(t) - 1)
        idx_lo = np.clip(np.searchsorted(t, grid[inside], side="right") - 1, 0, len(t) - 1)
        air[row, inside] = a[idx_lo] & a[idx_hi]
    return Resampled(ids, grid, north, east, down, air)


def _closest_per_segment(dn: np.ndarray, de: np.ndarray, dd: np.ndarray) -> np.ndarray:
    """Closest approach within each interval of relative positions (rows x samples)."""
    p0n, p0e, p0d = dn[..., :-1], de[..., :-1], dd[..., :-1]
    vn, ve, vd = dn[..., 1:] - p0n, de[..., 1:] - p0e, dd[..., 1:] - p0d
    a = vn * vn + ve * ve + vd * vd
    b = p0n * vn + p0e * ve + p0d * vd
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.where(a > 0.0, np.clip(-b / a, 0.0, 1.0), 0.0)
    cn, ce, cd = p0n + tau * vn, p0e + tau * ve, p0d + tau * vd
    return np.sqrt(cn * cn + ce * ce + cd * cd)


def min_distances(rs: Resampled) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per vehicle: min distance to any other (both airborne), the other's row, the time;
    and the (vehicles x vehicles) matrix of pair minima (inf where never both airborne)."""
    nv, ns = rs.north.shape
    pair = np.full((nv, nv), np.inf)
    pair_t = np.full((nv, nv), np.nan)
    if ns >= 2:
        seg_t = rs.t_s[:-1]
        for i in range(nv - 1):
            j = slice(i + 1, nv)
            both = rs.airborne[i] & rs.airborne[j]
            valid = both[:, :-1] & both[:, 1:]
            if not valid.any():
                continue
            d = _closest_per_segment(rs.north[j] - rs.north[i], rs.east[j] - rs.east[i], rs.down[j] - rs.down[i])
            d = np.where(valid, d, np.inf)
            k = np.argmin(d, axis=1)
            best = d[np.arange(d.shape[0]), k]
            pair[i, i + 1:] = best
            pair[i + 1:, i] = best
            tk = np.where(np.isfinite(best), seg_t[k], np.nan)
            pair_t[i, i + 1:] = tk
            pair_t[i + 1:, i] = tk
    elif ns == 1:
        pass
    if nv == 0:
        return np.zeros(0), np.zeros(0, dtype=int), np.zeros(0), pair
    other = np.argmin(pair, axis=1)
    best = pair[np.arange(nv), other]
    t_best = pair_t[np.arange(nv), other]
    return best, other, t_best, pair


def pair_distance_series(rs: Resampled, a: int, b: int) -> np.ndarray:
    """Sampled 3-D distance between rows a and b over the grid (NaN unless both airborne)."""
    d = np.sqrt((rs.north[a] - rs.north[b]) ** 2 + (rs.east[a] - rs.east[b]) ** 2 + (rs.down[a] - rs.down[b]) ** 2)
    return np.where(rs.airborne[a] & rs.airborne[b], d, np.nan)


# --------------------------------------------------------------------------------------
# The report

def evaluate(result: RunResult, reference: RunResult | None, separation_m: float = 15.0,
             params: dict[str, Any] | None = None, extra: dict[str, Any] | None = None) -> Report:
    """Metrics of one run against its reference run (None: no reference times)."""
    rs = resample(result.tracks)
    best, other, t_best, _ = min_distances(rs)
    vehicles: list[VehicleMetrics] = []
    for row, vid in enumerate(rs.ids):
        tr = result.tracks[vid]
        total = tr.total_time_s
        ref = None
        if reference is not None and vid in reference.tracks and not tr.hover:
            ref = reference.tracks[vid].total_time_s
        excess = total - ref if (total is not None and ref is not None) else None
        dmin = float(best[row]) if row < len(best) and math.isfinite(best[row]) else None
        deadlock = None
        if not tr.hover and ref is not None:
            deadlock = total is None or total > DEADLOCK_FACTOR * ref
        vehicles.append(VehicleMetrics(
            id=vid, total_time_s=None if tr.hover else total, reference_time_s=ref, excess_time_s=excess,
            min_distance_m=dmin, completed=None if tr.hover else tr.completed,
            closest_id=rs.ids[int(other[row])] if dmin is not None else None,
            t_min_distance_s=float(t_best[row]) if dmin is not None else None,
            deadlock=deadlock, avoid=tr.avoid, hover=tr.hover))
    dists = [v.min_distance_m for v in vehicles if v.min_distance_m is not None]
    min_sep = min(dists) if dists else None
    return Report(
        scenario=result.scenario, engine=result.engine, seed=result.seed, params=dict(params or {}),
        vehicles=vehicles, min_separation_m=min_sep,
        loss_of_separation=min_sep is not None and min_sep < separation_m,
        separation_m=separation_m, deadlock=any(v.deadlock for v in vehicles if v.deadlock is not None),
        extra=dict(extra or {}))


def _fmt(x: float | None, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def format_table(report: Report, max_rows: int = 40) -> str:
    """A plain-text table: one row per vehicle, then the scenario verdict."""
    lines = [f"{'id':>5} {'total_s':>9} {'ref_s':>9} {'excess_s':>9} {'min_dist_m':>10} {'closest':>7} "
             f"{'completed':>9} {'deadlock':>8}"]
    rows = report.vehicles
    shown = rows if len(rows) <= max_rows else sorted(
        rows, key=lambda v: (v.min_distance_m if v.min_distance_m is not None else math.inf))[:max_rows]
    for v in shown:
        flags = "" if v.avoid else " (avoid off)"
        if v.hover:
            flags = " (hover)"
        lines.append(
            f"{v.id:>5} {_fmt(v.total_time_s):>9} {_fmt(v.reference_time_s):>9} {_fmt(v.excess_time_s):>9} "
            f"{_fmt(v.min_distance_m):>10} {('-' if v.closest_id is None else v.closest_id):>7} "
            f"{('-' if v.completed is None else ('yes' if v.completed else 'NO')):>9} "
            f"{('-' if v.deadlock is None else ('YES' if v.deadlock else 'no')):>8}{flags}")
    if len(rows) > max_rows:
        lines.append(f"  ... {len(rows) - max_rows} more vehicles (the {max_rows} closest shown)")
    ex = report.excess_times
    verdict = "LOSS OF SEPARATION" if report.loss_of_separation else "ok"
    lines.append(f"min separation {_fmt(report.min_separation_m)} m (threshold {report.separation_m:g} m: {verdict}); "
                 f"deadlock: {'YES' if report.deadlock else 'no'}"
                 + (f"; excess time median {_median(ex):.2f} s, worst {max(ex):.2f} s" if ex else ""))
    return "\n".join(lines)


def _median(xs: Sequence[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])
