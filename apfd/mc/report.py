"""docs/safety-case.md from a results directory: tables, plots, the worst encounters as files.

Everything here is computed from ``results.jsonl`` (streamed: a few numbers per encounter
stay in memory), ``run.json`` and ``runs.jsonl``; :mod:`apfd.mc.stats` gives the bounds.
Only encounters with a row for every preset count (paired). The worst encounters of one
preset are regenerated from (model, seed, index) and written as scenario files that
``apfd-sim FILE --seed S`` flies exactly as the Monte Carlo did.
"""

from __future__ import annotations

import heapq
import json
import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from apfd import plotting
from apfd.mc import stats
from apfd.mc.model import EncounterModel
from apfd.mc.sampling import encounter
from apfd.mc.store import read_rows

__all__ = ["FACTORS", "Collected", "collect", "plots", "write_worst", "markdown", "targets"]

# factor -> (row key, bin edges, axis label); the last edge is inclusive
FACTORS: dict[str, tuple[str, list[float], str]] = {
    "miss-distance": ("miss_distance_m", [0, 5, 10, 15, 20, 25, 30, 35, 40], "horizontal miss distance at the unmitigated CPA (m)"),
    "crossing-angle": ("crossing_angle_deg", list(range(0, 181, 15)), "crossing angle (deg; 0 = same course, 180 = head-on)"),
    "speed-ratio": ("speed_ratio", [0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0], "fastest intruder's v_max / own v_max"),
    "noncooperative-share": ("noncooperative_share", [0.0, 0.001, 0.34, 0.51, 1.0], "share of intruders not avoiding (non-cooperative or hovering)"),
    "beacon-loss": ("beacon_loss", [0.0, 0.001, 0.1, 0.2, 0.3, 0.4, 0.5], "beacon loss probability"),
    "gps-error": ("gps_error_m", [0.0, 0.001, 1, 2, 3, 4, 5], "GPS error radius (m)"),
    "vehicles": ("n_vehicles", [2, 3, 4, 5, 6, 8, 9], "vehicles in the encounter"),
    "noncooperative-speed-ratio": ("noncooperative_speed_ratio", [0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0],
                                   "non-cooperative intruder's v_max / slowest avoiding v_max (non-cooperative encounters)"),
}


def _bin(edges: Sequence[float], x: float | None) -> int | None:
    if x is None or x < edges[0] or x > edges[-1]:
        return None
    for k in range(len(edges) - 1):
        if x < edges[k + 1]:
            return k
    return len(edges) - 2


@dataclass
class Collected:
    presets: list[str]
    encounters: int
    bins: dict[str, dict[str, list[list[int]]]]  # factor -> preset -> [[n, los] per bin]
    excess: dict[str, np.ndarray]  # preset -> per-vehicle excess times
    worst: list[dict]  # rows of the worst preset, closest first
    deadlocked: list[dict]  # rows of the worst preset that deadlocked, largest excess first
    min_sep_off: dict[int, float] = field(default_factory=dict)  # for the worst ones: the unmitigated min sep
    cpu_s: dict[str, list[float]] = field(default_factory=dict)  # preset -> [runs that recorded CPU, CPU s]


def collect(path: Path, presets: Sequence[str], worst_preset: str, n_worst: int = 20,
            n_deadlocked: int = 5) -> Collected:
    complete = stats.complete_encounters(path, presets)
    bins = {f: {p: [[0, 0] for _ in range(len(edges) - 1)] for p in presets} for f, (_, edges, _) in FACTORS.items()}
    excess = {p: array("d") for p in presets}
    closest: list[tuple[float, int, dict]] = []  # max-heap by -min_sep of the n_worst closest
    stuck: list[tuple[float, int, dict]] = []
    cpu_s: dict[str, list[float]] = {}
    for r in read_rows(path):
        i, p = r["i"], r["preset"]
        if p not in excess or i >= len(complete) or not complete[i]:
            continue
        for f, (key, edges, _) in FACTORS.items():
            k = _bin(edges, r.get(key))
            if k is not None:
                cell = bins[f][p][k]
                cell[0] += 1
                cell[1] += bool(r["los"])
        excess[p].extend(x for x in r["excess_s"] if x is not None)
        if r.get("cpu_s") is not None:
            cpu = cpu_s.setdefault(p, [0, 0.0])
            cpu[0] += 1
            cpu[1] += r["cpu_s"]
        if p == worst_preset:
            slim = {k: v for k, v in r.items() if k != "ref_times_s"}
            sep = r["min_sep_m"] if r["min_sep_m"] is not None else math.inf
            heapq.heappush(closest, (-sep, -i, slim))
            if len(closest) > n_worst:
                heapq.heappop(closest)
            if r["deadlock"]:
                worst_ex = max(r["excess_s"], default=0.0) or 0.0
                heapq.heappush(stuck, (worst_ex, -i, slim))
                if len(stuck) > n_deadlocked:
                    heapq.heappop(stuck)
    worst = [r for _, _, r in sorted(closest, key=lambda t: (-t[0], -t[1]))]
    deadlocked = [r for _, _, r in sorted(stuck, key=lambda t: (-t[0], -t[1]))]
    out = Collected(list(presets), sum(complete), bins,
                    {p: np.frombuffer(a, dtype=np.float64).copy() for p, a in excess.items()}, worst, deadlocked,
                    cpu_s=cpu_s)
    wanted = {r["i"] for r in worst + deadlocked}
    if "off" in presets and wanted:
        for r in read_rows(path):
            if r["preset"] == "off" and r["i"] in wanted:
                out.min_sep_off[r["i"]] = r["min_sep_m"]
    return out


# --------------------------------------------------------------------------------------
# Plots

_COLOURS = {"off": "#888888", "paper": "#1f77b4", "safe": "#d62728"}


def _legend(ax) -> None:
    if ax.get_legend_handles_labels()[0]:  # a preset with no bins draws nothing
        ax.legend(fontsize=8)


def plots(c: Collected, img_dir: Path, prefix: str = "mc") -> dict[str, Path]:
    """One PNG per factor (LoS rate per bin with 95 % Clopper-Pearson bars), and the excess
    time distribution. Returns {name: path}."""
    img_dir.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {}
    for f, (key, edges, label) in FACTORS.items():
        path = img_dir / f"{prefix}-los-vs-{f}.png"
        with plotting.figure(path, f"loss of separation against {label}", label, "P(loss of separation)",
                             ylim_bottom=0, legend=None) as ax:
            width = (edges[-1] - edges[0]) / (len(edges) - 1)
            for k, p in enumerate(c.presets):
                xs, ys, lo, hi = [], [], [], []
                for b, (n, los) in enumerate(c.bins[f][p]):
                    if n == 0:
                        continue
                    a, z = stats.clopper_pearson(los, n)
                    x = 0.5 * (edges[b] + edges[b + 1]) + (k - 1) * 0.08 * width
                    xs.append(x)
                    ys.append(los / n)
                    lo.append(los / n - a)
                    hi.append(z - los / n)
                if xs:
                    ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o-", ms=4, capsize=3, label=p,
                                color=_COLOURS.get(p), lw=1.2)
            _legend(ax)
        out[f] = path
    path = img_dir / f"{prefix}-excess-time.png"
    xlabel = "excess time over the same vehicle without avoidance (s)"
    with plotting.figure(path, "excess time, cumulative", xlabel, "share of avoiding vehicles", legend=None) as ax:
        for p in c.presets:
            ex = np.sort(c.excess[p])
            if len(ex):
                ax.plot(ex, np.arange(1, len(ex) + 1) / len(ex), label=f"{p} ({len(ex)} vehicles)",
                        color=_COLOURS.get(p))
        ax.set_xscale("symlog", linthresh=1.0)
        _legend(ax)
    out["excess-time"] = path
    return out


# --------------------------------------------------------------------------------------
# The worst encounters as scenario files

def write_worst(c: Collected, model: EncounterModel, seed: int, preset: str, out_dir: Path,
                shown_dir: str | None = None) -> list[dict]:
    """Scenario files of the worst encounters (``NN-eINDEX.yaml``) and ``index.json``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.yaml"):
        old.unlink()
    entries = []
    ranked = [("closest", r) for r in c.worst] + [("deadlock", r) for r in c.deadlocked
                                                    if r["i"] not in {w["i"] for w in c.worst}]
    for rank, (why, r) in enumerate(ranked, 1):
        enc = encounter(model, seed, r["i"])
        doc = dict(enc.document)
        doc["apf"] = {"preset": preset}
        name = f"{rank:02d}-e{r['i']}"
        path = out_dir / f"{name}.yaml"
        header = (f"# Encounter {r['i']} of model {model.name}, seed {seed}: {why} with `{preset}` in the Monte Carlo\n"
                  f"# (generated by tools/safety_case). Re-run exactly: apfd-sim {shown_dir or out_dir.as_posix()}/{path.name} "
                  f"--seed {enc.seed}\n"
                  f"# Measured: min separation {r['min_sep_m']} m in a pair with an avoiding vehicle "
                  f"({r.get('min_sep_all_m')} m over every pair, which apfd-sim reports), "
                  f"loss of separation {r['los']}, "
                  f"deadlock {r['deadlock']}, excess {r['excess_s']} s.\n")
        path.write_text(header + yaml.safe_dump(doc, sort_keys=False))
        entries.append({"file": path.name, "encounter": r["i"], "seed": enc.seed, "preset": preset, "why": why,
                        "min_sep_m": r["min_sep_m"], "los": r["los"], "deadlock": r["deadlock"],
                        "excess_s": r["excess_s"], "off_min_sep_m": c.min_sep_off.get(r["i"]),
                        "min_sep_all_m": r.get("min_sep_all_m"),
                        **{k: r.get(k) for k in ("n_vehicles", "cooperative", "crossing_angle_deg", "miss_distance_m",
                                                 "speed_ratio", "noncooperative_speed_ratio",
                                                 "neighbouring_destination", "beacon_loss", "gps_error_m")}})
    (out_dir / "index.json").write_text(json.dumps({"model": model.name, "model_document": model.raw, "seed": seed,
                                                    "preset": preset, "encounters": entries},
                                                   indent=1, default=str) + "\n")
    return entries


def verify(path: Path, model: EncounterModel, seed: int, presets: Sequence[str], k: int) -> dict[str, Any]:
    """Fly ``k`` encounters again (spread over the complete ones) with this code and compare every
    preset's row with the stored one, timing fields aside: did the code that renders the report,
    and every invocation that flew parts of the run, fly the same encounters the same way?"""
    from apfd.mc.runner import run_encounter
    from apfd.mc.store import TIMING_FIELDS
    complete = [i for i, f in enumerate(stats.complete_encounters(path, presets)) if f]
    picked = sorted({complete[int(j * len(complete) / k)] for j in range(k)}) if complete and k > 0 else []
    stored = {(r["i"], r["preset"]): r for r in read_rows(path) if r["i"] in set(picked) and r["preset"] in presets}
    differing = []
    for i in picked:
        for r in run_encounter(model, seed, i, presets):
            old = stored[(i, r["preset"])]
            keys = sorted(key for key in set(r) | set(old) if key not in TIMING_FIELDS and r.get(key) != old.get(key))
            if keys:
                differing.append({"encounter": i, "preset": r["preset"], "fields": keys})
    return {"encounters": len(picked), "rows": len(picked) * len(presets), "differing": differing}


# --------------------------------------------------------------------------------------
# Targets and markdown

def targets(summary: dict[str, Any], preset: str = "safe", against: str = "paper") -> list[dict[str, Any]]:
    """Issue 15's targets for ``preset``: (what, wanted, measured, met)."""
    s = summary["presets"].get(preset)
    if s is None:
        return []
    out = []

    def add(what, wanted, measured, met):
        out.append({"target": what, "wanted": wanted, "measured": measured, "met": met})

    co = s["cooperative"]
    add("cooperative encounters: LoS", "0, upper 95 % bound < 1.5e-4",
        f"{co['los']} of {co['encounters']}, upper bound {_e(co['p_los_upper95'])}",
        co["los"] == 0 and (co["p_los_upper95"] or 1) < 1.5e-4)
    add("cooperative encounters: deadlocks", "0", str(co["deadlocks"]), co["deadlocks"] == 0)
    slow = s["noncooperative_slow"]
    add(f"non-cooperative, intruder <= {stats.SLOW_INTRUDER_RATIO:g}x own v_max: P(LoS) upper 95 % bound", "< 1 %",
        f"{slow['los']} of {slow['encounters']}, upper bound {_p(slow['p_los_upper95'])}",
        (slow["p_los_upper95"] or 1) < 0.01 if slow["encounters"] else None)
    rr = summary["risk_ratio"].get(preset)
    if rr and rr["value"] is not None:
        add("risk ratio against off, overall", "< 0.02",
            f"{rr['value']:.4f} [{rr['lower95']:.4f}, {rr['upper95']:.4f}]", rr["value"] < 0.02)
    ref = summary["presets"].get(against)
    if ref:
        a, b = s["excess_time_s"], ref["excess_time_s"]
        if a["median"] is not None and b["median"] is not None:
            add(f"excess time median vs {against}", f"<= {against}'s", f"{a['median']:.1f} s vs {b['median']:.1f} s",
                a["median"] <= b["median"])
            add(f"excess time p99 vs {against}", f"<= 1.25 x {against}'s", f"{a['p99']:.1f} s vs {b['p99']:.1f} s",
                a["p99"] <= 1.25 * b["p99"])
    return out


def _e(x: float | None) -> str:
    return "-" if x is None else f"{x:.2e}"


def _p(x: float | None, nd: int = 2) -> str:
    return "-" if x is None else f"{100 * x:.{nd}f} %"


def _n(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def markdown(*, summary: dict, collected: Collected, model: EncounterModel, model_path: str, seed: int,
             runs: list[dict], images: dict[str, Path], worst: list[dict], worst_dir: str, doc_dir: Path,
             sitl: dict | None, command: str, generated_utc: str, commit: str | None,
             verified: dict | None = None) -> str:
    c = collected
    P = summary["presets"]
    names = c.presets
    lines = ["# Safety case: Monte Carlo encounters", "",
             f"<!-- GENERATED by {command}: do not edit by hand; re-run it. -->", "",
             f"**Generated by `{command}`** on {generated_utc} (commit `{commit or '?'}`) from "
             f"`{model_path}`, seed {seed}: **{c.encounters} encounters** flown with every preset "
             f"({', '.join(f'`{p}`' for p in names)}), paired: the same encounter and engine seed for each preset, "
             "on the fast engine, measured from truth. `off` is no avoidance (every vehicle flies its route "
             "ignoring the others) and the reference for excess times. A loss of separation (LoS) is a true 3-D "
             f"distance below {model.separation_m:g} m between two airborne vehicles of which at least one is "
             "equipped (avoids, in the encounter: the own vehicle and the cooperative intruders; the same pairs for "
             "every preset, `off` included): two non-avoiding intruders that meet each other are no measure of the "
             "avoidance (the rows keep every pair's minimum too, `min_sep_all_m`). A deadlock is a vehicle not "
             "landed within 3x its time without avoidance.", ""]
    lines += model_lines(model, model_path)
    lines += ["## P(LoS) per encounter", ""]
    rows = []
    for p in names:
        s = P[p]
        rr = summary["risk_ratio"].get(p)
        rows.append([f"`{p}`", str(s["encounters"]), str(s["los"]), _e(s["p_los"]),
                     f"[{_e(s['p_los_lower95'])}, {_e(s['p_los_upper95_two_sided'])}]", _e(s["p_los_upper95"]),
                     "-" if not rr or rr["value"] is None else
                     f"{rr['value']:.4f} [{rr['lower95']:.4f}, {rr['upper95']:.4f}]",
                     f"{s['deadlocks']} ({_p(s['deadlock_rate'])})", _n(s["min_separation_m"], 2)])
    lines += _table(["preset", "encounters", "LoS", "P(LoS)", "95 % CI (Clopper-Pearson)", "upper 95 % (one-sided)",
                     "risk ratio vs off [95 % CI]", "deadlocks", "closest (m)"], rows)
    lines += ["", "By kind of encounter (cooperative: every vehicle avoids; non-cooperative: at least one intruder "
              f"beacons but does not avoid, or hovers; slow: that intruder no faster than "
              f"{stats.SLOW_INTRUDER_RATIO:g}x the slowest avoiding vehicle):", ""]
    rows = []
    for p in names:
        s = P[p]
        for g, label in (("cooperative", "cooperative"), ("noncooperative", "non-cooperative"),
                         ("noncooperative_slow", "non-cooperative, slow intruder")):
            x = s[g]
            rows.append([f"`{p}`", label, str(x["encounters"]), str(x["los"]), _e(x["p_los"]),
                         f"[{_e(x['p_los_lower95'])}, {_e(x['p_los_upper95_two_sided'])}]", _e(x["p_los_upper95"])])
    lines += _table(["preset", "encounters", "n", "LoS", "P(LoS)", "95 % CI", "upper 95 %"], rows)
    lines += ["", "The interval is the exact binomial (Clopper-Pearson) one; the one-sided upper bound is the "
              "figure to compare with a target (for 0 of n it is 1 - 0.05^(1/n), about 3/n). The risk ratio is "
              "P(LoS | preset) / P(LoS | off) on the same encounters, with the log-scale interval for paired "
              "proportions (see `apfd/mc/stats.py`).", ""]
    t = targets(summary)
    if t:
        lines += ["## Issue 15's targets for `safe`", ""]
        lines += _table(["target", "wanted", "measured", "verdict"],
                        [[x["target"], x["wanted"], x["measured"] or "-",
                          {True: "met", False: "**missed**", None: "-"}[x["met"]]] for x in t])
        lines += [""]
    lines += ["## Deadlocks and excess time", ""]
    rows = []
    for p in names:
        s = P[p]
        e = s["excess_time_s"]
        rows.append([f"`{p}`", f"{s['deadlocks']}", _p(s["deadlock_rate"], 3),
                     f"[{_p(s['deadlock_rate_lower95'], 3)}, {_p(s['deadlock_rate_upper95'], 3)}]",
                     str(e["vehicles"]), _n(e["median"]), _n(e["p90"]), _n(e["p99"]), _n(e["max"])])
    lines += _table(["preset", "deadlocks", "rate", "95 % CI", "avoiding vehicles", "excess median (s)", "p90 (s)",
                     "p99 (s)", "max (s)"], rows)
    lines += ["", "Excess time: each avoiding vehicle's time from the start to touchdown, minus the same vehicle's "
              "in `off` (so the difference between two presets is the difference of their flight times). A vehicle "
              "that never landed has none: it is counted under deadlocks instead."]
    if "excess-time" in images:
        lines += ["", f"![excess time]({_rel(images['excess-time'], doc_dir)})", ""]
    lines += ["## LoS rate against each factor of the model", "",
              "Each point is the share of encounters in that bin with a loss of separation, with its 95 % "
              "Clopper-Pearson interval; encounters are binned by the factor as drawn (the nominal geometry; "
              "what `off` then flew is its own row).", ""]
    for f, (key, edges, label) in FACTORS.items():
        if f in images:
            lines += [f"### {label[0].upper() + label[1:]}", "", f"![LoS vs {f}]({_rel(images[f], doc_dir)})", ""]
            rows = []
            for b in range(len(edges) - 1):
                cells = [f"{edges[b]:g} - {edges[b + 1]:g}"]
                for p in names:
                    n, los = c.bins[f][p][b]
                    cells.append(f"{los}/{n}" + (f" ({_p(los / n, 1)})" if n else ""))
                rows.append(cells)
            lines += _table(["bin", *[f"`{p}` LoS" for p in names]], rows) + [""]
    lines += boundary_lines(c, names)
    lines += [f"## The {len(worst)} worst encounters of `{worst[0]['preset'] if worst else 'safe'}`", "",
              f"Written as scenario files to `{worst_dir}/` (with `index.json`); each one re-runs exactly with "
              "`apfd-sim FILE --seed SEED` (the seed is in the file's first lines), which is how a field failure "
              "becomes a regression test: `tests/test_mc_worst.py` flies every one and fails if it no longer "
              "re-runs exactly or if the preset now does worse on it. (apfd-sim measures excess time against "
              "the preset's own run with avoidance off, the Monte Carlo against `off`: the tracks and "
              "separations are the same, excess times may differ by a fraction of a second.)", ""]
    rows = [[f"`{w['file']}`", w["why"], str(w["n_vehicles"]), "yes" if w["cooperative"] else "no",
             _n(w["crossing_angle_deg"], 0), _n(w["miss_distance_m"]), _n(w["speed_ratio"], 2),
             _n(w["off_min_sep_m"], 2), _n(w["min_sep_m"], 2), "yes" if w["deadlock"] else "no",
             ", ".join(_n(x) for x in w["excess_s"]) or "-"] for w in worst]
    lines += _table(["file", "why", "veh.", "coop.", "angle", "miss (m)", "speed ratio", "off min sep (m)",
                     "min sep (m)", "deadlock", "excess (s)"], rows) + [""]
    if sitl:
        lines += sitl_lines(sitl)
    lines += run_lines(runs, c)
    if verified is not None:
        bad = verified["differing"]
        lines += [f"Re-flown when this report was made (code `{commit or '?'}`): {verified['encounters']} encounters "
                  f"spread over the run, every preset: " + ("all {0} rows identical to the stored ones (timing "
                                                             "aside).".format(verified["rows"]) if not bad else
                  f"**{len(bad)} of {verified['rows']} rows differ** ("
                  + "; ".join(f"encounter {d['encounter']} {d['preset']}: {', '.join(d['fields'])}" for d in bad[:5])
                  + ")."), ""]
    lines += ["## Reproduce", "",
              f"`make safety-case` (= `{command} --encounters {c.encounters}`: flies into `out/mc/safety-case/`, resumable, then "
              f"renders); `{command} --results DIR --no-run` renders an existing run. Any one encounter: "
              f"`apfd-mc {model_path} --seed {seed} ...` or a file of `{worst_dir}/`; how it all works: "
              "[monte-carlo.md](monte-carlo.md).", ""]
    return "\n".join(lines)


def _dist_text(d) -> str:
    inner = f"{d.lo:g}" if d.lo == d.hi else f"uniform {d.lo:g} .. {d.hi:g}"
    return inner if d.p >= 1.0 else f"{inner} with probability {d.p:g}, else {d.otherwise:g}"


def model_lines(model: EncounterModel, model_path: str) -> list[str]:
    """The model as flown (from the results directory, not today's file)."""
    counts = ", ".join(f"{n}: {w:.0%}" for n, w in model.vehicle_count)
    rows = [["vehicles per encounter", counts]]
    rows += [[key, _dist_text(d)] for key, d in model.factors.items()]
    rows += [[k, f"{getattr(model, k):g}"] for k in ("separation_m", "min_start_separation_m", "max_time_to_cpa_s",
                                                     "leg_after_cpa_m", "min_destination_separation_m")]
    return ["## The encounter model", "",
            f"`{model_path}` as flown ({model.description}); every key is explained in the file itself, the "
            "geometry in `apfd/mc/sampling.py`. Vehicle 0 is the own vehicle and always avoids; the others are "
            "intruders, each non-cooperative (beacons, does not avoid) or hovering with the probabilities below.", ""] \
        + _table(["factor", "distribution"], rows) + [""]


def boundary_lines(c: Collected, names: Sequence[str]) -> list[str]:
    """Where physics wins: non-cooperative LoS against the intruder's speed ratio."""
    f = "noncooperative-speed-ratio"
    _, edges, _ = FACTORS[f]
    out = ["## Where avoidance cannot win: a faster non-cooperative intruder", ""]
    for p in names:
        if p == "off":
            continue
        cells = c.bins[f][p]
        first_bad = next((edges[b] for b, (n, los) in enumerate(cells) if n and stats.clopper_pearson(los, n)[0] > 0.01),
                         None)
        out.append(f"- `{p}`: " + ("no speed-ratio bin has a LoS rate whose lower 95 % bound exceeds 1 %."
                                   if first_bad is None else
                                   f"from an intruder/own speed ratio of {first_bad:g} on, the LoS rate's lower 95 % "
                                   "bound exceeds 1 %" + (": the losses start with intruders no faster than the own "
                                                          "vehicle, so speed alone does not explain them."
                                                          if first_bad < 1 else
                                                          ": a non-avoiding intruder that much faster overtakes or "
                                                          "meets a vehicle that cannot get out of its way in time.")))
    return out + ["", f"(See the plot of LoS against the non-cooperative speed ratio above.)", ""]


def sitl_lines(doc: dict) -> list[str]:
    v = doc.get("arducopter", {})
    out = ["## Fidelity against real ArduCopter SITL", "",
           f"From `docs/sitl-fidelity.json` (tools/sitl_fidelity, {doc.get('date')}, "
           f"{v.get('version') or 'ArduCopter, version unknown'}, apfd `{doc.get('apfd_commit') or '?'}`): "
           "a sample of encounters flown through the real `apfd --sitl` on "
           "SITL and on the fast engine; see docs/sitl-fidelity.md for every vehicle.", ""]
    rows = []
    for r in doc.get("encounters", []):
        rows.append([r["name"], r["preset"], _n(r["sitl"]["min_separation_m"], 2), _n(r["fast"]["min_separation_m"], 2),
                     _n(r["sitl"]["excess_time_s"]), _n(r["fast"]["excess_time_s"]),
                     "yes" if r["agree"]["all"] else "**no**"])
    out += _table(["encounter", "preset", "min sep SITL (m)", "min sep fast (m)", "excess SITL (s)",
                   "excess fast (s)", "fast predicts SITL"], rows)
    s = doc.get("summary", {})
    return out + ["", f"{s.get('agree', '?')} of {s.get('encounters', '?')} predicted.", ""]


def run_lines(runs: list[dict], c: Collected) -> list[str]:
    out = ["## The run", "",
           "Every invocation of `apfd-mc` on the results directory (from its `runs.jsonl`): rows are "
           "appended as batches finish, and `--resume` flies only the missing (encounter, preset) rows, so "
           "a run can be split (for instance `off,paper` first, a later preset added) with the same rows as one go.", ""]
    rows = []
    for r in runs:
        n, fly, cpu = r.get("flown_rows") or 0, r.get("flying_wall_s") or 0.0, r.get("run_cpu_s") or 0.0
        rows.append([r.get("started_utc", "-"), r.get("status", "-"), ",".join(r.get("presets", [])), str(n),
                     str(r.get("workers", "-")), f"{(r.get('wall_s') or 0) / 60:.1f}",
                     f"{n / fly:.2f}" if fly and n else "-", f"{n / cpu:.1f}" if cpu and n else "-",
                     f"{(r.get('load_average') or [float('nan')])[0]:.1f}", f"`{r.get('apfd_commit') or '?'}`"])
    out += _table(["started (UTC)", "status", "presets", "rows flown", "workers", "wall (min)", "runs per s (wall)",
                   "runs per CPU-s", "load at end", "code"], rows)
    # A run record may carry a note (e.g. a screen whose rows of one preset were set aside and flown again).
    notes = [f"- {r.get('started_utc', '-')}: {r['note']}" for r in runs if r.get("note")]
    out += [""] + notes if notes else []
    total_rows = sum(r.get("flown_rows") or 0 for r in runs)
    total_wall = sum(r.get("wall_s") or 0.0 for r in runs)
    out += ["", f"In all: {total_rows} encounter-runs in {total_wall / 60:.1f} min of wall time over {len(runs)} "
            "invocation(s), on this 2-core machine shared with other developers' work (the load average is "
            "the machine's, 2 = both cores busy)."]
    if c.cpu_s:
        per = {p: cpu / n for p, (n, cpu) in c.cpu_s.items() if n}
        whole = sum(per.get(p, 0.0) for p in c.presets) * c.encounters
        out += ["", "The engine's CPU per run, from the rows (each worker's own thread time): "
                + ", ".join(f"`{p}` {1000 * v:.0f} ms" for p, v in per.items())
                + f". These {c.encounters} encounters x {len(c.presets)} presets are {whole / 3600:.2f} core-hours: "
                f"{whole / 2 / 60:.0f} min on 2 free cores."]
    return out + [""]


def _rel(path: Path, doc_dir: Path) -> str:
    try:
        return path.resolve().relative_to(doc_dir.resolve()).as_posix()
    except ValueError:
        return path.as_posix()
