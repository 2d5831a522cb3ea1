"""Monte Carlo throughput (issue 15): encounter-runs per core-second, and Dask's scaling 1 -> 2.

* serial: encounters of the default model flown in this process (``run_batch``), timed by
  this process's CPU time, so another developer's load on the machine does not count; then
  more of them on the batch engine (``run_batch(..., "batch")``, what ``apfd-mc --engine
  batch`` runs in a task), its first encounters' rows checked against the fast engine's;
* Dask: the same encounters through ``apfd-mc``'s executor on a LocalCluster of 1 and then
  2 worker processes (fresh results directories), by wall time. Scaling efficiency =
  throughput(2) / (2 x throughput(1)); on a shared machine it measures the machine's free
  cores as much as Dask, so the load average goes beside it. ``utilisation`` is the workers'
  busy time over workers x wall time. The CPU figures count this process and its (reaped)
  worker processes: runs per CPU-second with 2 workers over that with 1 is the scaling a
  machine with free cores would see, and the share of that CPU spent in the engine is what
  Dask, start-up and shutdown cost (start-up weighs more the smaller the sample).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from apfd.mc import model as model_mod
from apfd.mc.runner import run_batch

__all__ = ["measure", "table", "targets"]

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "configs/mc/default.yaml"
PRESETS = ("off", "paper", "safe")


def _dask_run(encounters: int, workers: int, seed: int) -> dict[str, Any]:
    from apfd.mc import cli
    import contextlib
    import io
    import json
    with tempfile.TemporaryDirectory(prefix="apfd-bench-mc-") as tmp, contextlib.redirect_stdout(io.StringIO()):
        summary_path = Path(tmp) / "summary.json"
        t0, c0 = time.perf_counter(), _tree_cpu_s()
        rc = cli.main([str(MODEL), "--encounters", str(encounters), "--seed", str(seed), "--workers", str(workers),
                       "--out", str(Path(tmp) / "out"), "--json", str(summary_path), "--quiet"])
        wall, cpu = time.perf_counter() - t0, _tree_cpu_s() - c0  # the workers are reaped by now
        if rc != 0:
            raise RuntimeError(f"apfd-mc exited {rc}")
        run = json.loads(summary_path.read_text())["run"]
    runs = run["runs_now"]
    return {"workers": workers, "encounters": encounters, "runs": runs, "wall_s": wall, "cpu_s": cpu,
            "engine_cpu_s": run["run_cpu_s"], "engine_cpu_share": run["run_cpu_s"] / cpu if cpu > 0 else None,
            "runs_per_cpu_s": runs / cpu if cpu > 0 else None,
            "run_wall_s": run["flying_wall_s"], "startup_s": run["startup_s"],
            "runs_per_s": run["encounter_runs_per_s"], "utilisation": run["worker_utilisation"],
            "load_average": os.getloadavg()}


def _tree_cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (the Dask workers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _serial_batch(m, seed: int, n: int, fast_rows: list[dict], progress: Callable[[str], None]) -> dict[str, Any]:
    """n encounters x every preset in one batch-engine task; its rows of the encounters the fast
    engine flew too must be the same (timing fields aside)."""
    from apfd.mc.store import TIMING_FIELDS

    c0, t0 = time.process_time(), time.perf_counter()
    rows = run_batch(m, seed, [(i, PRESETS, None) for i in range(n)], "batch")
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0

    def strip(rs):
        return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in rs]

    same = strip(rows[:len(fast_rows)]) == strip(fast_rows)
    out = {"encounters": n, "runs": len(rows), "cpu_s": cpu, "wall_s": wall, "runs_per_core_s": len(rows) / cpu,
           "sim_s_per_run": sum(r["sim_s"] for r in rows) / len(rows), "same_rows_as_fast": same,
           "compared_rows": len(fast_rows)}
    progress(f"  serial, batch engine: {out['runs_per_core_s']:.2f} encounter-runs per core-second "
             f"({n} encounters in one task); rows {'the same as' if same else 'DIFFERENT FROM'} the fast engine's")
    return out


def measure(encounters: int = 48, serial_encounters: int = 40, seed: int = 2026, batch_encounters: int = 1000,
            progress: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    m = model_mod.load(MODEL)
    jobs = [(i, PRESETS, None) for i in range(serial_encounters)]
    c0, t0 = time.process_time(), time.perf_counter()
    rows = run_batch(m, seed, jobs)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    sim_s = sum(r["sim_s"] for r in rows)
    serial = {"encounters": serial_encounters, "runs": len(rows), "cpu_s": cpu, "wall_s": wall,
              "runs_per_core_s": len(rows) / cpu, "sim_s_per_run": sim_s / len(rows),
              "per_preset_cpu_share": {p: sum(r["wall_s"] for r in rows if r["preset"] == p) / wall for p in PRESETS}}
    progress(f"  serial: {serial['runs_per_core_s']:.2f} encounter-runs per core-second")
    serial_batch = _serial_batch(m, seed, max(batch_encounters, serial_encounters), rows, progress)
    serial_batch["speedup"] = serial_batch["runs_per_core_s"] / serial["runs_per_core_s"]
    one = _dask_run(encounters, 1, seed)
    progress(f"  dask, 1 worker: {one['runs_per_s']:.2f} runs/s")
    two = _dask_run(encounters, 2, seed)
    progress(f"  dask, 2 workers: {two['runs_per_s']:.2f} runs/s")
    return {"model": str(MODEL.relative_to(REPO)), "presets": list(PRESETS), "serial": serial,
            "serial_batch_engine": serial_batch, "dask": [one, two],
            "scaling_efficiency_1_to_2": two["runs_per_s"] / (2.0 * one["runs_per_s"]),
            "cpu_scaling_efficiency_1_to_2": two["runs_per_cpu_s"] / one["runs_per_cpu_s"],
            "encounters_per_hour_2_cores": 3600.0 * 2 * serial["runs_per_core_s"] / len(PRESETS),
            "encounters_per_hour_2_cores_batch_engine": 3600.0 * 2 * serial_batch["runs_per_core_s"] / len(PRESETS)}


def table(p: dict[str, Any]) -> tuple[str, list[str], list[list[str]]]:
    s = p["serial"]
    rows = [["serial (this process, CPU time)", "1", str(s["runs"]), f"{s['cpu_s']:.1f} CPU s",
             f"{s['runs_per_core_s']:.2f} per core-s", "-", "-", "-", "-"]]
    b = p.get("serial_batch_engine")
    if b:
        rows.append([f"serial, batch engine (one task of {b['encounters']} encounters; rows "
                     f"{'the same' if b['same_rows_as_fast'] else 'DIFFERENT'})", "1", str(b["runs"]),
                     f"{b['cpu_s']:.1f} CPU s", f"{b['runs_per_core_s']:.2f} per core-s ({b['speedup']:.1f}x)",
                     "-", "-", "-", "-"])
    for d in p["dask"]:
        rows.append(["Dask LocalCluster", str(d["workers"]), str(d["runs"]),
                     f"{d['run_wall_s']:.1f} s (+{d['startup_s']:.1f} s start-up)",
                     f"{d['runs_per_s']:.2f} per s", f"{d['utilisation']:.0%}" if d["utilisation"] else "-",
                     f"{d['cpu_s']:.1f} CPU s, {d['runs_per_cpu_s']:.2f} per CPU-s",
                     f"{d['engine_cpu_share']:.0%}" if d.get("engine_cpu_share") else "-",
                     f"{d['load_average'][0]:.1f}"])
    return (f"8. Monte Carlo throughput ({p['model']}, presets {', '.join(p['presets'])}; scaling 1 -> 2 workers "
            f"{p['scaling_efficiency_1_to_2']:.0%} by wall time, {p['cpu_scaling_efficiency_1_to_2']:.0%} by CPU)",
            ["executor", "workers", "encounter-runs", "time", "throughput", "workers busy",
             "all CPU (workers, scheduler, start-up)", "of it in the engine", "load avg"], rows)


def targets(p: dict[str, Any]) -> list[tuple[str, str, str, bool | None]]:
    eff = p["scaling_efficiency_1_to_2"]
    per_hour = p["encounters_per_hour_2_cores"]
    cpu_eff = p["cpu_scaling_efficiency_1_to_2"]
    b = p.get("serial_batch_engine")
    extra = [("(15) encounters x 3 presets per hour on 2 free cores, apfd-mc --engine batch", "(the same rows)",
              f"{p['encounters_per_hour_2_cores_batch_engine']:,.0f} ({b['speedup']:.1f}x the fast engine's; rows "
              f"{'the same' if b['same_rows_as_fast'] else 'DIFFERENT'})", None)] if b else []
    return extra + [("(15) Dask scaling efficiency, 1 -> 2 workers (wall time)", ">= 85 %",
             f"{eff:.0%} (load average {p['dask'][1]['load_average'][0]:.1f} on 2 cores)", eff >= 0.85),
            ("(15) Dask scaling efficiency, 1 -> 2 workers (runs per CPU-second)", ">= 85 %", f"{cpu_eff:.0%}",
             cpu_eff >= 0.85),
            ("(15) encounters x 3 presets per hour on 2 free cores", ">= 20 000", f"{per_hour:,.0f}",
             per_hour >= 20_000)]
