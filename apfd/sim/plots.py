"""PNG plots of a run, in the manner of the paper's figures 4-7 (matplotlib, Agg backend).

* ``trajectories.png``: north against east (a map, north up), start (o) and waypoints (x)
  marked, the planned legs dashed, the flown tracks solid.
* ``speed.png``: horizontal ground speed against time, one line per vehicle.
* ``distance.png``: 3-D distance against time for each pair (up to 28 pairs; beyond that
  each vehicle's distance to its nearest neighbour), with the separation threshold.
* :func:`sweep_plot`: minimum separation and excess time against a swept parameter.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from apfd import plotting
from apfd.sim.metrics import Resampled, pair_distance_series, resample
from apfd.sim.tracks import RunResult

__all__ = ["plot_run", "trajectories", "speeds", "distances", "sweep_plot"]

MAX_PAIRS = 28  # 8 vehicles
MAX_LEGEND = 10


def _title(result: RunResult, label: str) -> str:
    return f"{result.scenario}: {label}" if label else result.scenario


def trajectories(result: RunResult, path: Path, label: str = "") -> Path:
    many = len(result.tracks) > MAX_LEGEND
    title = _title(result, label) + "\ntrajectories (o start, x waypoint, -- planned)"
    with plotting.figure(path, title, "east (m)", "north (m)", size=plotting.MAP_SIZE, equal=True,
                         legend=None if many else 8) as ax:
        _trajectories(ax, result, many)
    return path


def _trajectories(ax, result: RunResult, many: bool) -> None:
    for vid, tr in sorted(result.tracks.items()):
        e = np.frombuffer(tr.east_m, dtype=np.float64)
        n = np.frombuffer(tr.north_m, dtype=np.float64)
        (line,) = ax.plot(e, n, lw=0.8 if many else 1.5, label=None if many else f"UAV {vid}")
        c = line.get_color()
        plan = [tr.start, *tr.waypoints]
        ax.plot([p[1] for p in plan], [p[0] for p in plan], ls="--", lw=0.6, color=c, alpha=0.6)
        ax.plot(tr.start[1], tr.start[0], "o", color=c, ms=3 if many else 6)
        for w in tr.waypoints:
            ax.plot(w[1], w[0], "x", color=c, ms=3 if many else 8)
        if tr.hover:
            ax.plot(tr.start[1], tr.start[0], "s", color=c, ms=10, mfc="none")


def speeds(result: RunResult, path: Path, label: str = "") -> Path:
    many = len(result.tracks) > MAX_LEGEND
    with plotting.figure(path, _title(result, label) + ": speed vs time", "time since airborne (s)",
                         "horizontal speed (m/s)", legend=None if many else 8) as ax:
        for vid, tr in sorted(result.tracks.items()):
            t = np.frombuffer(tr.t_s, dtype=np.float64)
            v = np.hypot(np.frombuffer(tr.vn_m_s, dtype=np.float64), np.frombuffer(tr.ve_m_s, dtype=np.float64))
            ax.plot(t, v, lw=0.7 if many else 1.3, label=None if many else f"UAV {vid}")
    return path


def distances(result: RunResult, path: Path, separation_m: float = 15.0, label: str = "",
              rs: Resampled | None = None) -> Path:
    rs = rs or resample(result.tracks)
    nv = len(rs.ids)
    pairs = [(a, b) for a in range(nv) for b in range(a + 1, nv)]
    what = ("distance between each pair" if len(pairs) <= MAX_PAIRS
            else "each vehicle's distance to its nearest neighbour")
    with plotting.figure(path, _title(result, label) + f": {what}", "time since airborne (s)", "3-D distance (m)",
                         ylim_bottom=0) as ax:
        _distances(ax, rs, pairs)
        ax.axhline(separation_m, color="red", ls="--", lw=1.0, label=f"separation {separation_m:g} m")
    return path


def _distances(ax, rs: Resampled, pairs: list[tuple[int, int]]) -> None:
    nv = len(rs.ids)
    if len(pairs) <= MAX_PAIRS:
        for a, b in pairs:
            ax.plot(rs.t_s, pair_distance_series(rs, a, b), lw=1.2,
                    label=f"UAV {rs.ids[a]} - UAV {rs.ids[b]}" if len(pairs) <= MAX_LEGEND else None)
    else:
        for a in range(nv):
            dn = rs.north - rs.north[a]
            de = rs.east - rs.east[a]
            dd = rs.down - rs.down[a]
            d = np.sqrt(dn * dn + de * de + dd * dd)
            both = rs.airborne & rs.airborne[a]
            d = np.where(both, d, np.inf)
            d[a] = np.inf
            near = d.min(axis=0)
            ax.plot(rs.t_s, np.where(np.isfinite(near), near, np.nan), lw=0.5, alpha=0.6)


def plot_run(result: RunResult, out_dir: Path, separation_m: float = 15.0, prefix: str = "",
             label: str = "") -> list[Path]:
    """All three figures of one run into ``out_dir`` (created); returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pre = f"{prefix}-" if prefix else ""
    return [
        trajectories(result, out_dir / f"{pre}trajectories.png", label),
        speeds(result, out_dir / f"{pre}speed.png", label),
        distances(result, out_dir / f"{pre}distance.png", separation_m, label),
    ]


def sweep_plot(key: str, values: Sequence[float], min_sep_m: Sequence[float | None],
               excess_worst_s: Sequence[float | None], excess_median_s: Sequence[float | None],
               path: Path, separation_m: float = 15.0, title: str = "") -> Path:
    """The trade-off: minimum separation (left axis) and excess time (right) against ``key``."""
    def arr(xs: Sequence[float | None]) -> np.ndarray:
        return np.array([np.nan if x is None else x for x in xs], dtype=float)

    with plotting.figure(path, title or f"sweep of {key}", key, size=(7.0, 4.0), legend=None) as ax:
        ax.plot(values, arr(min_sep_m), "o-", color="tab:blue", label="min separation")
        ax.axhline(separation_m, color="tab:blue", ls="--", lw=0.8, alpha=0.7)
        ax.set_ylabel("minimum separation (m)", color="tab:blue")
        ax.set_ylim(bottom=0)
        ax2 = ax.twinx()
        ax2.plot(values, arr(excess_worst_s), "s-", color="tab:red", label="excess time, worst")
        ax2.plot(values, arr(excess_median_s), "^:", color="tab:orange", label="excess time, median")
        ax2.set_ylabel("excess time (s)", color="tab:red")
        ax2.set_ylim(bottom=min(0.0, float(np.nanmin(arr(excess_median_s))) if any(
            x is not None for x in excess_median_s) else 0.0))
        lines = ax.get_legend_handles_labels()
        lines2 = ax2.get_legend_handles_labels()
        ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="best")
    return path
