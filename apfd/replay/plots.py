"""PNG plots of replays (matplotlib, Agg): trajectories, speed and distances over time."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from apfd.replay.flights import RunReplay, Series
from apfd.replay.tlog import Grid, Track, VehicleReplay, pair_series


def plot_prefix(rep: RunReplay, reps: Sequence[RunReplay]) -> str:
    same = [r for r in reps if r.run.vehicle_id == rep.run.vehicle_id]
    return f"uav{rep.run.vehicle_id}" if len(same) == 1 else f"uav{rep.run.vehicle_id}-{rep.run.name}"


def _state_changes(ser: Series) -> list[tuple[float, str]]:
    """(time, state) at the first tick of each new supervisor state."""
    out = []
    for i, st in enumerate(ser.state):
        if i == 0 or st != ser.state[i - 1]:
            out.append((ser.t_rel_s[i], st))
    return out


def _mark_states(ax, ser: Series) -> None:
    for t, st in _state_changes(ser):
        ax.axvline(t, color="grey", lw=0.6, ls=":")
        ax.annotate(st, (t, 1.0), xycoords=("data", "axes fraction"), rotation=90, fontsize=6,
                    va="top", ha="right", color="grey")


def plot_run(rep: RunReplay, out_dir: Path, prefix: str) -> list[Path]:
    """Trajectory, speed and neighbour distance PNGs of one replayed run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    ser = rep.series
    cf = rep.counterfactual is not None
    title = f"vehicle {rep.run.vehicle_id} ({rep.run.name})"
    paths = []

    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    if ser.own:
        ax.plot([o[1] for o in ser.own], [o[0] for o in ser.own], lw=1.5, label=f"UAV {rep.run.vehicle_id} (own)")
        ax.plot(ser.own[0][1], ser.own[0][0], "o", color="C0")
    for k, (nid, samples) in enumerate(sorted(ser.neighbors.items())):
        ax.plot([s[2] for s in samples], [s[1] for s in samples], lw=1.0, color=f"C{k + 1}",
                label=f"neighbour {nid} (as received)")
    if rep.plan is not None:
        for w in rep.plan.waypoints:
            ax.plot(w.east_m, w.north_m, "x", color="C0", ms=8)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{title}\ntrajectory (o start, x waypoint)", fontsize=9)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    paths.append(out_dir / f"{prefix}-trajectory.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    t = ser.t_rel_s
    ax.plot(t, [math.hypot(o[3], o[4]) for o in ser.own], lw=1.3, label="measured")
    ax.plot(t, [math.hypot(c[0], c[1]) for c in ser.recorded], lw=1.0, ls="--", label="commanded (recorded)")
    if cf:
        ax.plot(t, [math.hypot(c[0], c[1]) for c in ser.counterfactual], lw=1.0, ls=":",
                label="commanded (counterfactual)")
    _mark_states(ax, ser)
    ax.set_xlabel("time since first tick (s)")
    ax.set_ylabel("horizontal speed (m/s)")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{title}: speed vs time", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / f"{prefix}-speed.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    for k, (nid, samples) in enumerate(sorted(ser.neighbors.items())):
        ax.plot([s[0] for s in samples], [s[3] for s in samples], lw=1.2, color=f"C{k + 1}", label=f"to {nid}")
    for a, b in rep.rec_avoiding_intervals:
        ax.axvspan(a, b, color="tab:red", alpha=0.12, lw=0)
    for a, b in rep.cf_avoiding_intervals:
        ax.axvspan(a, b, ymin=0.0, ymax=0.06, color="tab:purple", alpha=0.5, lw=0)
    ax.axhline(15.0, color="red", ls="--", lw=1.0, label="separation 15 m")
    _mark_states(ax, ser)
    ax.set_xlabel("time since first tick (s)")
    ax.set_ylabel("horizontal distance (m)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    shade = "shaded: avoiding (recorded)" + ("; bar: avoiding (counterfactual)" if cf else "")
    ax.set_title(f"{title}: distance to each neighbour\n{shade}", fontsize=9)
    if ser.neighbors:
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / f"{prefix}-distance.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def plot_tlog(g: Grid, tracks: dict[int, Track], reps: dict[int, VehicleReplay], out_dir: Path) -> list[Path]:
    """tlog-trajectory.png, tlog-speed.png, tlog-distance.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = g.t_s[0]
    paths = []
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    for k, (sid, tr) in enumerate(sorted(tracks.items())):
        ned = np.asarray(tr.ned)
        ax.plot(ned[:, 1], ned[:, 0], lw=1.3, color=f"C{k}", label=f"sysid {sid}")
        ax.plot(ned[0, 1], ned[0, 0], "o", color=f"C{k}")
        vr = reps[sid]
        av = [i for i, a in enumerate(vr.avoiding) if a]
        if av:
            at = [vr.t_rel_s[i] + t0 for i in av]
            ax.plot(np.interp(at, tr.t_s, ned[:, 1]), np.interp(at, tr.t_s, ned[:, 0]), ".", ms=2,
                    color="tab:red")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title("tlog trajectories (o first sample; red: apfd would have been avoiding)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "tlog-trajectory.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    for k, (sid, tr) in enumerate(sorted(tracks.items())):
        ax.plot(np.asarray(tr.t_s) - t0, [math.hypot(v[0], v[1]) for v in tr.vel], lw=1.2, color=f"C{k}",
                label=f"sysid {sid} measured")
        vr = reps[sid]
        if vr.ticks:
            ax.plot(vr.t_rel_s, [math.hypot(c[0], c[1]) for c in vr.command], lw=0.9, ls=":", color=f"C{k}",
                    label=f"sysid {sid} apfd command")
    ax.set_xlabel("time since first sample (s)")
    ax.set_ylabel("horizontal speed (m/s)")
    ax.grid(True, alpha=0.3)
    ax.set_title("speed vs time (dotted: what apfd would have commanded)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out_dir / "tlog-speed.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    for i in range(len(g.ids)):
        for j in range(i + 1, len(g.ids)):
            ax.plot(g.t_s - t0, pair_series(g, i, j), lw=1.2, label=f"{g.ids[i]} - {g.ids[j]}")
    for k, (sid, vr) in enumerate(sorted(reps.items())):
        for a, b, _, _ in vr.intervals:
            ax.axvspan(a, b, ymin=0.02 * k, ymax=0.02 * k + 0.04, color=f"C{k}", alpha=0.6, lw=0)
    ax.axhline(15.0, color="red", ls="--", lw=1.0, label="separation 15 m")
    ax.set_xlabel("time since first sample (s)")
    ax.set_ylabel("3-D distance (m)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.set_title("distance between each pair (bars: when apfd on each vehicle would have been avoiding)",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "tlog-distance.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
