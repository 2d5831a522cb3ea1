"""Fly one encounter with every preset, paired, and measure it from truth: one row per preset.

``off`` is no avoidance at all: every vehicle flies its route ignoring the others, on eq. 1's
attraction alone with the paper's parameters (``Scenario.reference()`` of the scenario with
preset ``paper``: nothing of any preset's own features, so ``off`` does not change when a
preset is tuned). It is flown first for every encounter because it is also the one reference
that every preset's excess times and deadlocks are measured against (so the difference of
two presets' excess times is the difference of their flight times); the other presets fly
the same scenario and the same engine seed (paired encounters). apfd-sim measures a run
against that preset's own reference instead: the tracks and separations are the same, its
excess times may differ by a fraction of a second (``safe``'s rate limit).

A row holds the encounter's factors and what was measured. Rows are plain JSON values
(floats rounded to the millimetre / millisecond), so that a results file is the same bytes
whoever computed it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Sequence

from apfd.mc.model import EncounterModel
from apfd.mc.sampling import Encounter, encounter
from apfd.sim import fast, metrics
from apfd.sim.scenario import Scenario
from apfd.sim.tracks import RunResult, Track

__all__ = ["OFF", "run_encounter", "run_batch", "flown"]

OFF = "off"
DEFAULT_PRESETS = (OFF, "paper", "safe")  # apfd-mc's --presets
BATCH_ENGINE_TASK = 1000  # encounters per task on the batch engine (its cost per run falls with the batch's size)


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else float(round(x, nd))


def flown(scen: Scenario, preset: str) -> Scenario:
    """The scenario as flown with ``preset`` (``off``: avoidance off for everyone)."""
    if preset == OFF:
        return dataclasses.replace(scen, apf={**scen.apf, "preset": "paper"}).reference()
    return dataclasses.replace(scen, apf={**scen.apf, "preset": preset})


def equipped_min_separation(rep: metrics.Report, equipped: set[int]) -> float | None:
    """The closest approach in which at least one vehicle of ``equipped`` took part.

    Two intruders that neither avoids can meet each other whatever the preset does: that pair
    is no measure of the avoidance system (the ACAS convention: encounters of the equipped
    aircraft). Each vehicle's min distance is over every other vehicle, so the smallest of the
    equipped vehicles' is the smallest over the pairs that include one of them."""
    d = [v.min_distance_m for v in rep.vehicles if v.id in equipped and v.min_distance_m is not None]
    return min(d) if d else None


def _row(enc: Encounter, preset: str, rep: metrics.Report, result, wall_s: float, cpu_s: float) -> dict[str, Any]:
    avoiding = [v for v in rep.vehicles if not v.hover and v.avoid]  # off: nobody
    excess = [_r(v.excess_time_s) for v in avoiding if v.excess_time_s is not None] if preset != OFF else []
    # Equipage is the encounter's (who would avoid), the same for every preset, off included.
    equipped = {v.id for v in enc.scenario.vehicles if v.avoid and not v.hover}
    sep = equipped_min_separation(rep, equipped)
    return {
        "i": enc.index, "preset": preset, "seed": enc.seed,
        "min_sep_m": _r(sep),  # pairs with an equipped vehicle (see equipped_min_separation)
        "los": sep is not None and sep < enc.scenario.separation_m,
        "min_sep_all_m": _r(rep.min_separation_m),  # every pair, two non-avoiding intruders included
        "deadlock": bool(rep.deadlock) if preset != OFF else False,
        "excess_s": excess,  # per avoiding vehicle (off: none, it is the reference)
        "timed_out": bool(result.info.get("timed_out")),
        "sim_s": _r(result.sim_time_s, 1),
        **enc.factors,
        # last: the only fields that differ between two runs (store.TIMING_FIELDS)
        "wall_s": _r(wall_s, 4),
        "cpu_s": _r(cpu_s, 4),  # this thread's CPU: the run's cost, whatever else the machine does
    }


RefTimes = list  # [[vehicle id, total time s or None], ...] of the off run, as its row stores them


def _reference(ref_times: RefTimes) -> RunResult:
    """The off run as the metrics need it: each vehicle's total time, no samples."""
    tracks = {vid: Track(vid, (0.0, 0.0), (), False, False, 0.0, t) for vid, t in ref_times}
    return RunResult("reference", "fast", 0, tracks, 0.0, 0.0)


def run_encounter(model: EncounterModel, seed: int, index: int, presets: Sequence[str],
                  ref_times: RefTimes | None = None) -> list[dict[str, Any]]:
    """Rows for encounter ``index``, one per preset in ``presets``.

    ``off`` is flown whenever it is asked for or ``ref_times`` (its row's ``ref_times_s``,
    from an earlier run of the same encounter) is not given: it is every preset's reference.
    """
    enc = encounter(model, seed, index)
    scen = enc.scenario
    rows = []
    if ref_times is None or OFF in presets:
        t0, c0 = time.perf_counter(), time.thread_time()
        off = fast.run(flown(scen, OFF), enc.seed)
        ref_times = _off_rows(enc, off, presets, time.perf_counter() - t0, time.thread_time() - c0, rows)
    limit = _time_limit_s(scen, ref_times)
    for preset in presets:
        if preset == OFF:
            continue
        t0, c0 = time.perf_counter(), time.thread_time()
        res = fast.run(flown(scen, preset), enc.seed, max_time_s=limit)
        rep = metrics.evaluate(res, _reference(ref_times), scen.separation_m)
        rows.append(_row(enc, preset, rep, res, time.perf_counter() - t0, time.thread_time() - c0))
    return rows


def _off_rows(enc: Encounter, off: RunResult, presets: Sequence[str], wall_s: float, cpu_s: float,
              rows: list[dict[str, Any]]) -> RefTimes:
    """The off run's reference times, and its row appended to ``rows`` if ``off`` is asked for."""
    ref_times = _ref_times((vid, tr.hover, tr.total_time_s) for vid, tr in off.tracks.items())
    if OFF in presets:
        rep = metrics.evaluate(off, off, enc.scenario.separation_m)
        rows.append({**_row(enc, OFF, rep, off, wall_s, cpu_s), "ref_times_s": ref_times})
    return ref_times


def _ref_times(vehicles) -> RefTimes:
    """From (vehicle id, hover, total time s or None) of the off run's vehicles."""
    return [[vid, _r(None if hover else total)] for vid, hover, total in sorted(vehicles)]


def _time_limit_s(scen: Scenario, ref_times: RefTimes) -> float | None:
    """What the deadlock verdict needs, as apfd-sim gives it (None: the engine's own limit)."""
    times = [t for vid, t in ref_times if not scen.vehicle(vid).hover]
    if times and all(x is not None for x in times):
        return metrics.DEADLOCK_FACTOR * max(times) + 10.0 + max(v.start_delay_s for v in scen.vehicles)
    return None


def _limit_from_off(scen: Scenario, off: Scenario, landed: dict[int, float | None]) -> float | None:
    """_time_limit_s from the touchdown times of ``off`` (the scenario as flown with preset off;
    Track.total_time_s: touchdown - the vehicle's start delay)."""
    return _time_limit_s(scen, _ref_times((v.id, v.hover, None if landed[v.id] is None
                                           else landed[v.id] - v.start_delay_s) for v in off.vehicles))


def _run_batch_engine(model: EncounterModel, seed: int, jobs: Sequence[tuple[int, tuple[str, ...], RefTimes | None]]
                      ) -> list[dict]:
    """run_batch on the batch engine: every run of the jobs at once, by
    :func:`apfd.sim.batch.run_many` (the fast engine's tracks bit for bit, so the same rows but
    for the timing fields, which share out the whole batch's time evenly). The presets' time
    limits come from their off run in the same batch (``limit_from``): one batch, not two,
    pays the engine's fixed cost per step."""
    from apfd.sim import batch

    encs = [encounter(model, seed, i) for i, _, _ in jobs]
    need_off = [k for k, (_, presets, ref) in enumerate(jobs) if ref is None or OFF in presets]
    off_at = {k: j for j, k in enumerate(need_off)}
    runs = [(k, OFF) for k in need_off] + [(k, p) for k, (_, presets, _) in enumerate(jobs) for p in presets if p != OFF]
    given = [ref for _, _, ref in jobs]  # an earlier off run's times (resumed jobs): the limit is known
    limits = [None if p == OFF or k in off_at else _time_limit_s(encs[k].scenario, given[k]) for k, p in runs]
    scens = [flown(encs[k].scenario, p) for k, p in runs]
    rules = [(off_at[k], functools.partial(_limit_from_off, encs[k].scenario, scens[off_at[k]]))
             if p != OFF and k in off_at else None for k, p in runs]
    t0, c0 = time.perf_counter(), time.thread_time()
    results = batch.run_many(scens, [encs[k].seed for k, _ in runs], max_time_s=limits, limit_from=rules)
    n = max(1, len(runs))
    wall, cpu = (time.perf_counter() - t0) / n, (time.thread_time() - c0) / n
    off_rows: dict[int, list[dict]] = {}
    refs = list(given)
    for k, off in zip(need_off, results):  # the off runs come first
        off_rows[k] = []
        refs[k] = _off_rows(encs[k], off, jobs[k][1], wall, cpu, off_rows[k])
    flown_rows: dict[tuple[int, str], dict] = {}
    for (k, p), res in list(zip(runs, results))[len(need_off):]:
        limit = _time_limit_s(encs[k].scenario, refs[k])
        if limit is not None and res.info["limit_s"] != limit:  # the limit from the touchdowns is the off row's
            raise RuntimeError(f"encounter {jobs[k][0]} {p}: flown to {res.info['limit_s']} s, not {limit} s")
        rep = metrics.evaluate(res, _reference(refs[k]), encs[k].scenario.separation_m)
        flown_rows[(k, p)] = _row(encs[k], p, rep, res, wall, cpu)
    out: list[dict] = []
    for k, (_, presets, _) in enumerate(jobs):  # run_encounter's order: off first, then the presets
        out.extend(off_rows.get(k, []))
        out.extend(flown_rows[(k, p)] for p in presets if p != OFF)
    return out


def run_batch(model: EncounterModel, seed: int, jobs: Sequence[tuple[int, tuple[str, ...], RefTimes | None]],
              engine: str = "fast") -> list[dict]:
    """One Dask task: ``jobs`` are (encounter index, presets still to fly, its off run's
    ref_times_s or None); returns their rows in order. ``engine``: ``fast`` (one run after
    another) or ``batch`` (all of them at once, the same rows)."""
    if engine == "batch":
        return _run_batch_engine(model, seed, jobs)
    if engine != "fast":
        raise ValueError(f"engine {engine!r}: expected 'fast' or 'batch'")
    out: list[dict] = []
    for i, presets, ref_times in jobs:
        out.extend(run_encounter(model, seed, i, presets, ref_times))
    return out
