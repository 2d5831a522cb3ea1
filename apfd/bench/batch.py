"""The batch engine (apfd/sim/batch.py): big swarms, and Monte Carlo encounters in bulk.

* swarm: the circle swap of ``configs/scenarios/suite/circle.yaml`` at each size, as the fast
  engine's part measures it, flown by the batch engine; simulated seconds per wall second
  and per CPU second of this process (the machine is shared: CPU time is what one core
  gives this engine, wall time what it got);
* encounters: two-vehicle encounters of the Monte Carlo's model (``configs/mc/default.yaml``,
  preset safe) flown one by one on the fast engine and together by ``batch.run_many``, by CPU
  time per encounter; the first few are checked to give the same closest approach.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

from apfd.sim import batch, fast, metrics, scenario

REPO = Path(__file__).resolve().parents[2]
CIRCLE = REPO / "configs" / "scenarios" / "suite" / "circle.yaml"
MC_MODEL = REPO / "configs" / "mc" / "default.yaml"


def _timed(fn):
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def swarm(sizes: tuple[int, ...] = (16, 64, 256, 1000), limits: dict[int, float] | None = None,
          progress: Callable[[str], None] = lambda s: None) -> list[dict[str, Any]]:
    limits = limits or {}
    rows = []
    for n in sizes:
        over = [f"circle.n={n}"] + ([f"max_time_s={limits[n]}"] if n in limits else [])
        scen = scenario.load(CIRCLE, tuple(over))
        res, cpu, wall = _timed(lambda: batch.run(scen, 0, progress=progress))
        rep = metrics.evaluate(res, None, scen.separation_m)
        c = res.counters
        rows.append({
            "vehicles": n, "radius_m": scen.circle.effective_radius_m(), "sim_time_s": res.sim_time_s,
            "wall_time_s": wall, "cpu_time_s": cpu, "real_time_factor": res.sim_time_s / wall,
            "real_time_factor_cpu": res.sim_time_s / cpu, "time_limit_s": limits.get(n),
            "timed_out": bool(res.info.get("timed_out")), "ticks": c.get("ticks", 0),
            "neighbors_per_tick": c.get("neighbors_passed", 0) / max(1, c.get("ticks", 1)),
            "min_separation_m": rep.min_separation_m,
        })
        progress(f"  batch engine, {n} vehicles: {rows[-1]['real_time_factor_cpu']:.1f}x per CPU second, "
                 f"{rows[-1]['real_time_factor']:.1f}x wall ({res.sim_time_s:.0f} s simulated)")
    return rows


def _same_run(a, b) -> bool:
    """Bit for bit: every sample of every track, the landing times and the run's length."""
    fields = ("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "airborne", "wp_reached")
    return (a.sim_time_s == b.sim_time_s and a.tracks.keys() == b.tracks.keys()
            and all(getattr(a.tracks[v], f) == getattr(b.tracks[v], f) for v in a.tracks for f in fields)
            and all(a.tracks[v].t_landed_s == b.tracks[v].t_landed_s for v in a.tracks))


def _compare(label: str, scens: list, seeds: list, n_fast: int,
             progress: Callable[[str], None]) -> dict[str, Any]:
    """All of ``scens`` by one ``run_many``; every k-th of them (the same mix) one by one on the
    fast engine, every other one of those before the batch and the rest after it, so that the
    reference spans the batch's time on a machine whose load varies."""
    pick = list(range(0, len(scens), max(1, len(scens) // n_fast)))[:n_fast]
    before, after = pick[0::2], pick[1::2]
    ref_a, cpu_a, _ = _timed(lambda: [fast.run(scens[i], seeds[i]) for i in before])
    got, cpu_b, wall_b = _timed(lambda: batch.run_many(scens, seeds))
    ref_b, cpu_c, _ = _timed(lambda: [fast.run(scens[i], seeds[i]) for i in after])
    ref, pick, cpu_f = ref_a + ref_b, before + after, cpu_a + cpu_c
    same = all(_same_run(r, got[i]) for r, i in zip(ref, pick))
    sim_fast = sum(r.sim_time_s for r in ref)
    sim_batch = sum(r.sim_time_s for r in got)
    out = {"subset": label, "fast_encounters": len(pick), "batch_encounters": len(scens),
           "fast_cpu_s": cpu_f, "batch_cpu_s": cpu_b, "batch_wall_s": wall_b,
           "fast_cpu_ms_per_encounter": cpu_f / len(pick) * 1e3, "batch_cpu_ms_per_encounter": cpu_b / len(scens) * 1e3,
           "fast_sim_s_per_encounter": sim_fast / len(pick), "batch_sim_s_per_encounter": sim_batch / len(scens),
           "vehicles_per_encounter": sum(len(s.vehicles) for s in scens) / len(scens),
           "flown_by_fast": sum(1 for r in got if r.info.get("flown_by") == "fast"),
           "handed_over": sum(1 for r in got if r.info.get("flown_by") == "batch, then fast"),
           "same_tracks": same}
    # Per simulated second, so that a sample with a few more long runs compares fairly.
    out["speedup"] = (cpu_f / sim_fast) / (cpu_b / sim_batch)
    progress(f"  encounters, {label}: fast {out['fast_cpu_ms_per_encounter']:.1f} ms CPU each ({len(pick)}), "
             f"batch of {len(scens)} {out['batch_cpu_ms_per_encounter']:.1f} ms: {out['speedup']:.1f}x, "
             f"{'the same tracks' if same else 'TRACKS DIFFER'}")
    return out


def encounters(n: int | None = None, n_fast: int = 120, seed: int = 99,
               progress: Callable[[str], None] = lambda s: None) -> list[dict[str, Any]]:
    """The model's two-vehicle encounters (the issue's target), then all of them (its mix of sizes).

    ``n`` (default): as many runs as one ``apfd-mc --engine batch`` task flies in one run_many
    (its encounters times the default presets: the off runs and the presets share a batch), so
    that the batch's fixed cost per step is shared as in the Monte Carlo."""
    if n is None:
        from apfd.mc.runner import BATCH_ENGINE_TASK, DEFAULT_PRESETS
        n = BATCH_ENGINE_TASK * len(DEFAULT_PRESETS)
    from apfd.mc import model as mc_model
    from apfd.mc.runner import flown
    from apfd.mc.sampling import encounter

    m = mc_model.load(MC_MODEL)
    encs = [encounter(m, seed, i) for i in range(n)]
    scens = [flown(e.scenario, "safe") for e in encs]
    seeds = [e.seed for e in encs]
    two = [i for i, s in enumerate(scens) if len(s.vehicles) == 2]
    return [_compare("two vehicles", [scens[i] for i in two], [seeds[i] for i in two], n_fast, progress),
            _compare("the model's mix", scens, seeds, n_fast, progress)]


def measure(quick: bool = False, progress: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    if quick:
        return {"swarm": swarm((16,), {16: 20.0}, progress),
                "encounters": encounters(48, 4, progress=progress)}
    # 256: as the fast engine's part (200 s covers the crowd at the centre); 1000: the circle is
    # 6.4 km across, the vehicles meet after about 640 s: 800 s covers the approach and the crowd.
    return {"swarm": swarm((16, 64, 256, 1000), {256: 200.0, 1000: 800.0}, progress),
            "encounters": encounters(progress=progress)}


#: The issue's targets: real time per CPU second by swarm size (5b), and the two-vehicle
#: encounters' speed-up over the fast engine (5c).
SWARM_TARGETS = {256: 10.0, 1000: 1.0}
ENCOUNTER_TARGET = 10.0


def targets(p: dict[str, Any]) -> list[tuple[str, str, str, bool | None]]:
    out = []
    for n, want in SWARM_TARGETS.items():
        r = next((x for x in p["swarm"] if x["vehicles"] == n), None)
        if r:
            out.append((f"(5b) batch engine, {n} vehicles", f">= {want:g}x real time on one core",
                        f"{r['real_time_factor_cpu']:.1f}x per CPU second ({r['real_time_factor']:.1f}x wall)",
                        r["real_time_factor_cpu"] >= want))
    for e in _encounter_rows(p):
        two = e["subset"] == "two vehicles"
        out.append((f"(5c) batch engine, Monte Carlo encounters ({e['subset']})",
                    f">= {ENCOUNTER_TARGET:g}x the fast engine" if two else "(the safety case's runs)",
                    f"{e['speedup']:.1f}x ({e['batch_cpu_ms_per_encounter']:.1f} vs "
                    f"{e['fast_cpu_ms_per_encounter']:.1f} ms CPU per encounter)", e["speedup"] >= ENCOUNTER_TARGET if two else None))
    return out


def _encounter_rows(p: dict[str, Any]) -> list[dict[str, Any]]:
    e = p.get("encounters") or []
    return [dict(e, subset="the model's mix", same_tracks=e.get("same_min_separation"))] if isinstance(e, dict) else e


def tables(p: dict[str, Any]) -> list[tuple[str, list[str], list[list[str]]]]:
    rows = [[str(r["vehicles"]), f"{r['radius_m']:.0f}", f"{r['sim_time_s']:.0f}", f"{r['cpu_time_s']:.1f}",
             f"{r['wall_time_s']:.1f}", f"{r['real_time_factor_cpu']:.1f}x", f"{r['real_time_factor']:.1f}x",
             f"{r['neighbors_per_tick']:.1f}", "-" if r["min_separation_m"] is None else f"{r['min_separation_m']:.1f}",
             f"limited to {r['time_limit_s']:g} s" if r["time_limit_s"] else
             ("timed out" if r["timed_out"] else "complete")] for r in p["swarm"]]
    out = [("5b. Batch engine, circle swap (preset safe)",
            ["vehicles", "radius m", "simulated s", "CPU s", "wall s", "sim s / CPU s", "sim s / wall s",
             "neighbours / tick", "min sep m", "note"], rows)]
    rows = []
    for e in _encounter_rows(p):
        rows += [[e["subset"], "fast (one by one)", str(e["fast_encounters"]), f"{e['fast_cpu_s']:.1f}",
                  f"{e['fast_cpu_ms_per_encounter']:.1f}", f"{e['fast_sim_s_per_encounter']:.0f}", "1x", "-"],
                 [e["subset"], "batch (run_many)" + (f"; {e['handed_over']} finished by the fast engine"
                                                     if e.get("handed_over") else ""), str(e["batch_encounters"]), f"{e['batch_cpu_s']:.1f}",
                  f"{e['batch_cpu_ms_per_encounter']:.1f}", f"{e['batch_sim_s_per_encounter']:.0f}",
                  f"{e['speedup']:.1f}x", "yes" if e["same_tracks"] else "NO"]]
    if rows:
        out.append(("5c. Batch engine, Monte Carlo encounters (preset safe)",
                    ["encounters", "engine", "runs", "CPU s", "ms CPU per encounter", "simulated s per encounter",
                     "speed-up per simulated s", "same tracks, bit for bit"], rows))
    return out


NOTES = {
    "5b": ["The same scenarios as 5 on `apfd-sim --engine batch`, which gives the fast engine's tracks bit",
           "for bit (tests/test_batch_engine.py). 'Sim s / CPU s' divides by this process's CPU time: what",
           "one core gives the engine, whatever else the shared machine runs; 'sim s / wall s' is what it",
           "got. The targets are one core's, so they are judged on CPU time; the wall figure is beside it."],
    "5c": ["Encounters of the Monte Carlo's model (configs/mc/default.yaml) flown with the safe preset:",
           "as many as one `apfd-mc --engine batch` task flies at once (1000 encounters x 3 presets),",
           "all of them at once by `batch.run_many` (one group of arrays per encounter, groups of",
           "widths 2, 4, 8; the last runs handed over to the fast engine in mid-flight once at most",
           f"{batch.HAND_OFF_VEHICLES} vehicles are left flying in them), and",
           "every k-th of the same ones (the same mix) one by one on the fast engine, half of them before",
           "the batch and half after it (the shared machine's load drifts), both by CPU time of this",
           "process. The speed-up is per simulated second (a sample with a long run more or less compares",
           "fairly). 'Same tracks': every sample of every run both engines flew is identical."],
}


def bounds(p: dict[str, Any]) -> list[str]:
    out = []
    big = next((x for x in p["swarm"] if x["vehicles"] == 1000), None)
    if big and big.get("time_limit_s") and big["sim_time_s"] < 640:
        out.append(f"(5b) 1000 vehicles: the figure covers the first {big['sim_time_s']:.0f} s, the approach to the "
                   f"centre of a {big['radius_m']:.0f} m circle ({big['neighbors_per_tick']:.1f} neighbours per tick), "
                   f"not the crowd where all meet (after about {big['radius_m'] / 10:.0f} s).")
    mid = next((x for x in p["swarm"] if x["vehicles"] == 256), None)
    if mid and mid["real_time_factor_cpu"] < SWARM_TARGETS[256]:
        # The per-call figures are a section timer's at 845ea74 (not this run's).
        out.append(f"(5b) 256 vehicles: {mid['real_time_factor_cpu']:.1f}x per CPU second, "
                   f"{mid['neighbors_per_tick']:.0f} neighbours per tick in the crowd at the centre. A section "
                   f"timer at 845ea74 (load 3) puts a control tick of about 51 vehicles at about 1.0 ms in the "
                   f"controller (the guards' rounds 181 us, the exact hypot of the distances about 170 us, the "
                   f"tie-break 140 us, the four limits about 100 us) and 0.4 ms in the cutoff over the held "
                   f"pairs, beside 0.36 ms a physics step for send, deliver and the model: numpy calls on "
                   f"arrays of 50 to 5 000 elements, whose fixed cost dominates. The same code's figure varies "
                   f"by about 15 % between runs on this VM (CPU time too).")
    e = next((x for x in _encounter_rows(p) if x["subset"] == "two vehicles"), None)
    if e and e["speedup"] < ENCOUNTER_TARGET:
        # The profile's figures are a section timer's at the commit named (not this run's).
        out.append(f"(5c) two-vehicle encounters: {e['speedup']:.1f}x. A section timer on 2 495 runs at once (at "
                   f"a3241d5, load 2.1) put the batch's loop at about 0.54 ms a physics step fixed plus 0.37 us per "
                   f"live vehicle, 5.6 s of its 10.8 s in the control ticks (about 0.27 ms a tick fixed, whatever its "
                   f"size): numpy calls on arrays of a few thousand elements, whose fixed cost dominates. The same "
                   f"code's figure varies by about 8 % between runs on this VM (CPU time too).")
    for r in p["swarm"]:
        want = SWARM_TARGETS.get(r["vehicles"])
        if want and r["real_time_factor_cpu"] >= want > r["real_time_factor"]:
            # Two decimals: both figures sit on either side of the target, which one would round away.
            out.append(f"(5b) {r['vehicles']} vehicles: met on CPU time ({r['real_time_factor_cpu']:.2f}x) but not on "
                       f"the wall clock ({r['real_time_factor']:.2f}x): this process got "
                       f"{r['cpu_time_s'] / r['wall_time_s']:.1%} of a core on the shared machine.")
    return out
