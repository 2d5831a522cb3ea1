"""The replays' reports: the printed tables and the per-tick CSVs (flight logs and tlogs).

The JSON forms are the replays' own summaries (:meth:`apfd.replay.flights.RunReplay.summary`,
:func:`apfd.replay.tlog.summary`).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Sequence

from apfd.replay.flights import RunReplay
from apfd.replay.tlog import VehicleReplay


def _f(x: Any, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _cmd_text(c: list[float] | None) -> str:
    return "-" if c is None else "(" + ", ".join(repr(float(v)) for v in c) + ")"


def format_run(rep: RunReplay) -> str:
    """The printed report of one run's replay."""
    s = rep.summary()
    lines = [f"vehicle {rep.run.vehicle_id}  run {rep.run.name}  ({len(rep.run.files)} file"
             f"{'s' if len(rep.run.files) != 1 else ''}, mode {s['mode']}, preset {rep.params.preset})"]
    extra = []
    if rep.counts.torn_lines:
        extra.append(f"{rep.counts.torn_lines} torn last line skipped")
    if rep.counts.garbled_lines:
        extra.append(f"{rep.counts.garbled_lines} garbled line(s) skipped")
    if s["params_missing_in_log"]:
        lines.append(f"  note: the log predates parameter(s) {', '.join(s['params_missing_in_log'])}: "
                     "replayed with their defaults")
    lines.append(f"  ticks {rep.ticks}  duration {_f(rep.duration_s, 1)} s  period {rep.period_s * 1000:.1f} ms"
                 f"  in control {_f(s['in_control_s'], 1)} s" + (f"  ({'; '.join(extra)})" if extra else ""))
    verdict = "yes" if rep.bit_exact else ("NO" if rep.ticks else "- (no ticks)")
    lines.append(f"  bit-exact: {verdict}  ({rep.divergent_ticks} divergent tick(s), {rep.chain_breaks} memory "
                 f"chain break(s); {_f(s['replay_ticks_per_s'], 0)} ticks/s)")
    d = rep.first_divergence
    if d is not None:
        lines.append(f"  first divergence: tick {d.tick} at t+{d.t_rel_s:.3f} s, {d.utc or '?'} "
                     f"({Path(d.file).name}:{d.line})")
        lines.append(f"    recorded {_cmd_text(d.recorded)}")
        lines.append(f"    replayed {_cmd_text(d.replayed)}")
        lines.append(f"    differs: {', '.join(d.differs)}")
    cf = s["counterfactual"]
    lines.append(f"  avoiding (in control): recorded {_f(s['avoiding_s'], 1)} s"
                 + (f", counterfactual {_f(cf['avoiding_s'], 1)} s" if cf else ""))
    if cf:
        changed = ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in cf["changed_params"].items())
        if not cf["avoid"]:
            changed = ", ".join(filter(None, [changed, "avoid false (neighbours ignored)"]))
        lines.append(f"  counterfactual ({' '.join(cf['set'])}): changed: {changed or 'nothing'}")
        lines.append(f"    commands changed on {cf['changed_ticks']}/{rep.ticks} ticks; max difference "
                     f"{_f(cf['max_command_diff_m_s'])} m/s at t+{_f(cf['t_max_command_diff_s'], 1)} s")
        fc = rep.cf_first_change
        if fc is not None:
            lines.append(f"    first change: tick {fc.tick} at t+{fc.t_rel_s:.3f} s: recorded "
                         f"{_cmd_text(fc.recorded)} -> {_cmd_text(fc.replayed)}")
        for label, iv in (("recorded", rep.rec_avoiding_intervals), ("counterfactual", rep.cf_avoiding_intervals)):
            if iv:
                text = ", ".join(f"{a:.1f}-{b:.1f}" for a, b in iv[:6]) + (" ..." if len(iv) > 6 else "")
                lines.append(f"    avoiding {label}: t+ {text} s")
    if rep.neighbors:
        lines.append(f"  {'neighbour':>9} {'kind':>6} {'ticks':>6} {'min_dist_m':>10} {'at_t+s':>7} "
                     f"{'state':>11} {'min_3d_m':>8} {'in_ctrl_m':>9}")
        for n in sorted(rep.neighbors.values(), key=lambda n: n.id):
            lines.append(f"  {n.id:>9} {n.kind:>6} {n.ticks:>6} {_f(n.min_distance_m):>10} {_f(n.t_min_s, 1):>7} "
                         f"{(n.state_at_min or '-'):>11} {_f(n.min_distance_3d_m):>8} "
                         f"{_f(n.min_distance_in_control_m):>9}")
    else:
        lines.append("  no neighbours in the log (nobody heard, or apf.avoid was false)")
    return "\n".join(lines)


CSV_COLUMNS = ["run", "vehicle_id", "tick", "t_rel_s", "state", "rec_n", "rec_e", "rec_d", "exact",
               "cf_n", "cf_e", "cf_d", "rec_avoiding", "cf_avoiding", "nearest_id", "nearest_m"]


def write_flightlog_csv(reps: Sequence[RunReplay], path: Path) -> None:
    """One row per tick: recorded and counterfactual command, avoiding flags, nearest."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for rep in reps:
            ser = rep.series
            nearest: dict[float, tuple[int, float]] = {}
            for nid, samples in ser.neighbors.items():
                for t, _, _, d in samples:
                    if t not in nearest or d < nearest[t][1]:
                        nearest[t] = (nid, d)
            for i, t in enumerate(ser.t_rel_s):
                near = nearest.get(t)
                w.writerow([rep.run.name, rep.run.vehicle_id, i, repr(t), ser.state[i], *map(repr, ser.recorded[i]),
                            int(ser.exact[i]), *map(repr, ser.counterfactual[i]), int(ser.rec_avoiding[i]),
                            int(ser.cf_avoiding[i]), "" if near is None else near[0],
                            "" if near is None else repr(near[1])])


def format_tlog(doc: dict[str, Any]) -> str:
    lines = [f"apfd-replay: {len(doc['vehicles'])} vehicles from {len(doc['files'])} tlog(s), start "
             f"{doc['start_utc']}; apfd preset {doc['params']['preset']}, target {doc['target']}"
             + (f", {' '.join(doc['set'])}" if doc["set"] else "")]
    lines.append(f"{'sysid':>5} {'samples':>7} {'airborne_s':>14} {'max_v':>6} {'ticks':>6} "
                 f"{'avoiding_s':>10} {'first_at_s':>10} {'max_cmd':>7}")
    for v in doc["vehicles"]:
        a = v["apfd"]
        air = f"{_f(v['airborne_from_s'], 0)}-{_f(v['airborne_to_s'], 0)}"
        lines.append(f"{v['sysid']:>5} {v['samples']:>7} {air:>14} {_f(v['max_speed_m_s'], 1):>6} {a['ticks']:>6} "
                     f"{_f(a['avoiding_s'], 1):>10} {_f(a['first_avoiding_t_s'], 1):>10} "
                     f"{_f(a['max_command_m_s'], 1):>7}")
        for iv in a["avoiding_intervals"][:8]:
            lines.append(f"      avoiding t+{_f(iv['from_s'], 1)}-{_f(iv['to_s'], 1)} s from {iv['neighbors']}, "
                         f"closest {_f(iv['closest_m'], 1)} m")
        if len(a["avoiding_intervals"]) > 8:
            lines.append(f"      ... {len(a['avoiding_intervals']) - 8} more")
    lines.append("pairs (both airborne):")
    for p in doc["pairs"]:
        seen = f"  (as {p['seen_by']} reported {p['b']}: ADSB_VEHICLE)" if p.get("seen_by") is not None else ""
        lines.append(f"  {p['a']:>3} - {p['b']:<3} min 3-D {_f(p['min_distance_m'])} m at t+{_f(p['t_min_s'], 1)} s, "
                     f"horizontal {_f(p['min_horizontal_m'])} m{seen}")
    lines.append(f"min separation {_f(doc['min_separation_m'])} m")
    return "\n".join(lines)


def write_tlog_csv(reps: dict[int, VehicleReplay], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["sysid", "t_rel_s", "cmd_n", "cmd_e", "cmd_d", "avoiding", "nearest_id", "nearest_m"])
        for sid, vr in sorted(reps.items()):
            for t, c, a, (nid, d) in zip(vr.t_rel_s, vr.command, vr.avoiding, vr.nearest):
                w.writerow([sid, repr(t), *map(repr, c), int(a), "" if nid is None else nid,
                            "" if not math.isfinite(d) else repr(d)])
