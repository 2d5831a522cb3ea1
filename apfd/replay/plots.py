"""PNG plots of replays (drawn with :mod:`apfd.plotting`): trajectories, speed and distances over time."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from apfd import plotting
from apfd.replay.flights import RunReplay, Series
from apfd.replay.tlog import Grid, VehicleReplay, pair_series
from apfd.sim.tracks import Track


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
    ser = rep.series
    cf = rep.counterfactual is not None
    title = f"vehicle {rep.run.vehicle_id} ({rep.run.name})"
    paths = [out_dir / f"{prefix}-trajectory.png", out_dir / f"{prefix}-speed.png", out_dir / f"{prefix}-distance.png"]

    with plotting.figure(paths[0], f"{title}\ntrajectory (o start, x waypoint)", "east (m)", "north (m)",
                         size=plotting.MAP_SIZE, equal=True) as ax:
        if ser.own:
            ax.plot([o[1] for o in ser.own], [o[0] for o in ser.own], lw=1.5,
                    label=f"UAV {rep.run.vehicle_id} (own)")
            ax.plot(ser.own[0][1], ser.own[0][0], "o", color="C0")
        for k, (nid, samples) in enumerate(sorted(ser.neighbors.items())):
            ax.plot([s[2] for s in samples], [s[1] for s in samples], lw=1.0, color=f"C{k + 1}",
                    label=f"neighbour {nid} (as received)")
        if rep.plan is not None:
            for w in rep.plan.waypoints:
                ax.plot(w.east_m, w.north_m, "x", color="C0", ms=8)

    with plotting.figure(paths[1], f"{title}: speed vs time", "time since first tick (s)",
                         "horizontal speed (m/s)") as ax:
        t = ser.t_rel_s
        ax.plot(t, [math.hypot(o[3], o[4]) for o in ser.own], lw=1.3, label="measured")
        ax.plot(t, [math.hypot(c[0], c[1]) for c in ser.recorded], lw=1.0, ls="--", label="commanded (recorded)")
        if cf:
            ax.plot(t, [math.hypot(c[0], c[1]) for c in ser.counterfactual], lw=1.0, ls=":",
                    label="commanded (counterfactual)")
        _mark_states(ax, ser)

    shade = "shaded: avoiding (recorded)" + ("; bar: avoiding (counterfactual)" if cf else "")
    with plotting.figure(paths[2], f"{title}: distance to each neighbour\n{shade}", "time since first tick (s)",
                         "horizontal distance (m)", legend=8 if ser.neighbors else None, ylim_bottom=0) as ax:
        for k, (nid, samples) in enumerate(sorted(ser.neighbors.items())):
            ax.plot([s[0] for s in samples], [s[3] for s in samples], lw=1.2, color=f"C{k + 1}", label=f"to {nid}")
        for a, b in rep.rec_avoiding_intervals:
            ax.axvspan(a, b, color="tab:red", alpha=0.12, lw=0)
        for a, b in rep.cf_avoiding_intervals:
            ax.axvspan(a, b, ymin=0.0, ymax=0.06, color="tab:purple", alpha=0.5, lw=0)
        ax.axhline(15.0, color="red", ls="--", lw=1.0, label="separation 15 m")
        _mark_states(ax, ser)
    return paths


def plot_tlog(g: Grid, tracks: dict[int, Track], reps: dict[int, VehicleReplay], out_dir: Path) -> list[Path]:
    """tlog-trajectory.png, tlog-speed.png, tlog-distance.png."""
    import numpy as np

    t0 = g.t_s[0]
    paths = [out_dir / "tlog-trajectory.png", out_dir / "tlog-speed.png", out_dir / "tlog-distance.png"]
    with plotting.figure(paths[0], "tlog trajectories (o first sample; red: apfd would have been avoiding)",
                         "east (m)", "north (m)", size=plotting.MAP_SIZE, equal=True) as ax:
        for k, (sid, tr) in enumerate(sorted(tracks.items())):
            north, east = np.asarray(tr.north_m), np.asarray(tr.east_m)
            ax.plot(east, north, lw=1.3, color=f"C{k}", label=f"sysid {sid}")
            ax.plot(east[0], north[0], "o", color=f"C{k}")
            vr = reps[sid]
            av = [i for i, a in enumerate(vr.avoiding) if a]
            if av:
                at = [vr.t_rel_s[i] + t0 for i in av]
                ax.plot(np.interp(at, tr.t_s, east), np.interp(at, tr.t_s, north), ".", ms=2,
                        color="tab:red")

    with plotting.figure(paths[1], "speed vs time (dotted: what apfd would have commanded)",
                         "time since first sample (s)", "horizontal speed (m/s)", legend=7) as ax:
        for k, (sid, tr) in enumerate(sorted(tracks.items())):
            ax.plot(np.asarray(tr.t_s) - t0, np.hypot(tr.vn_m_s, tr.ve_m_s), lw=1.2, color=f"C{k}",
                    label=f"sysid {sid} measured")
            vr = reps[sid]
            if vr.ticks:
                ax.plot(vr.t_rel_s, [math.hypot(c[0], c[1]) for c in vr.command], lw=0.9, ls=":", color=f"C{k}",
                        label=f"sysid {sid} apfd command")

    with plotting.figure(paths[2], "distance between each pair (bars: when apfd on each vehicle would have been "
                         "avoiding)", "time since first sample (s)", "3-D distance (m)", ylim_bottom=0) as ax:
        for i in range(len(g.ids)):
            for j in range(i + 1, len(g.ids)):
                ax.plot(g.t_s - t0, pair_series(g, i, j), lw=1.2, label=f"{g.ids[i]} - {g.ids[j]}")
        for k, (sid, vr) in enumerate(sorted(reps.items())):
            for a, b, _, _ in vr.intervals:
                ax.axvspan(a, b, ymin=0.02 * k, ymax=0.02 * k + 0.04, color=f"C{k}", alpha=0.6, lw=0)
        ax.axhline(15.0, color="red", ls="--", lw=1.0, label="separation 15 m")
    return paths
