"""``apfd-sim``: fly a scenario with the fast or the stack engine, measure it from truth.

    apfd-sim SCENARIO [--engine fast|batch|stack] [--set key=value ...] [--seed N]
             [--json FILE] [--plot DIR] [--sweep key=a:b:step [--csv FILE]] [--no-reference]

Every run is paired with its reference run (the same scenario, avoidance off for everyone),
which gives ``reference_time_s`` and ``excess_time_s``. A table goes to stdout; progress
goes to stderr. Exit status: 0, or 2 for a bad scenario or option, or with ``--strict`` 1
when separation was lost or a vehicle deadlocked.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from apfd.config import ConfigError
from apfd.sim import metrics, scenario as scenario_mod
from apfd.sim.scenario import Scenario
from apfd.sim.tracks import RunResult
from apfd.core.rounding import rounded
from apfd.interrupt import interruptible

__all__ = ["main", "run_pair", "evaluate_pair", "parse_sweep", "sweep"]

Progress = Callable[[str], None]


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _quiet(msg: str) -> None:
    pass


def _engine_run(engine: str, scen: Scenario, seed: int, progress: Progress,
                max_time_s: float | None = None) -> RunResult:
    if engine == "fast":
        from apfd.sim import fast
        return fast.run(scen, seed, progress=progress, max_time_s=max_time_s)
    if engine == "batch":  # the fast engine vectorised (numpy): the same tracks, for big swarms
        from apfd.sim import batch
        return batch.run(scen, seed, progress=progress, max_time_s=max_time_s)
    if engine == "stack":
        try:
            from apfd.sim import stack  # lazily: it needs subprocesses, sockets, real time
        except ImportError as exc:
            raise SystemExit(f"apfd-sim: the stack engine is not available: {exc}") from None
        return stack.run_scenario(scen, seed, progress=progress)
    raise SystemExit(f"apfd-sim: unknown engine {engine!r}")


_REFERENCE_CACHE: dict[tuple[str, str, int], RunResult] = {}


def reference_run(engine: str, scen: Scenario, seed: int, progress: Progress) -> RunResult:
    """The avoidance-off run of ``scen`` (cached: sweeps of avoidance-only keys reuse it)."""
    ref = scen.reference()
    key = (engine, repr(ref), seed)
    if key not in _REFERENCE_CACHE:
        if len(_REFERENCE_CACHE) > 64:
            _REFERENCE_CACHE.clear()
        _REFERENCE_CACHE[key] = _engine_run(engine, ref, seed, progress)
    return _REFERENCE_CACHE[key]


def run_pair(scen: Scenario, seed: int = 0, engine: str = "fast", progress: Progress = _quiet,
             with_reference: bool = True) -> tuple[RunResult, RunResult | None]:
    """Run ``scen`` and (unless told not to) its reference; returns (run, reference).

    The run is given up to 3x the slowest reference time (plus 10 s), which is what the
    deadlock verdict needs, and never longer.
    """
    reference = None
    limit = None
    if with_reference and engine in ("fast", "batch"):
        progress(f"{scen.name}: reference run (avoidance off), {engine} engine, seed {seed}")
        reference = reference_run(engine, scen, seed, progress)
        times = [t.total_time_s for t in reference.tracks.values() if not t.hover]
        if times and all(x is not None for x in times):
            limit = metrics.DEADLOCK_FACTOR * max(times) + 10.0 + max(v.start_delay_s for v in scen.vehicles)
    progress(f"{scen.name}: {engine} engine, seed {seed}, preset {scen.preset}, {len(scen.vehicles)} vehicles")
    result = _engine_run(engine, scen, seed, progress, limit)
    if with_reference and reference is None:
        reference = result.reference  # the stack engine flies both groups at once
        if reference is None:
            reference = reference_run(engine, scen, seed, progress)
    return result, reference


def evaluate_pair(scen: Scenario, result: RunResult, reference: RunResult | None,
                  overrides: Sequence[str] = ()) -> metrics.Report:
    """The report, with the run's settings in its extra keys."""
    f = scen.faults
    extra: dict[str, Any] = {
        "preset": scen.preset, "overrides": list(overrides),
        "faults": {k: getattr(f, k) for k in f.__slots__},
        "sim_time_s": round(result.sim_time_s, 3), "wall_time_s": round(result.wall_time_s, 3),
        "real_time_factor": round(result.real_time_factor, 2) if math.isfinite(result.real_time_factor) else None,
        "counters": result.counters,
    }
    if result.info.get("timed_out"):
        extra["timed_out_at_s"] = result.info.get("limit_s")
    return metrics.evaluate(result, reference, scen.separation_m, dict(scen.apf), extra)


# --------------------------------------------------------------------------------------
# Sweeps

def parse_sweep(text: str) -> tuple[str, list[float]]:
    """``key=a:b:step`` -> (key, [a, a+step, ..., b]) (b included when on the grid)."""
    key, sep, rng = text.partition("=")
    parts = rng.split(":")
    if not sep or not key.strip() or len(parts) != 3:
        raise ConfigError([f"--sweep {text!r}: expected key=start:stop:step, e.g. apf.time_to_react=5:25:5"])
    try:
        a, b, step = (float(p) for p in parts)
    except ValueError:
        raise ConfigError([f"--sweep {text!r}: start, stop and step must be numbers"]) from None
    if not all(math.isfinite(x) for x in (a, b, step)) or step <= 0 or b < a:
        raise ConfigError([f"--sweep {text!r}: expected start <= stop and step > 0"])
    n = int(math.floor((b - a) / step + 1e-9)) + 1
    if n > 1000:
        raise ConfigError([f"--sweep {text!r}: {n} values is too many (at most 1000)"])
    values = [a + i * step for i in range(n)]
    return key.strip(), [float(f"{v:.10g}") for v in values]


def sweep(path: str, overrides: Sequence[str], key: str, values: Sequence[float], seed: int, engine: str,
          csv_path: Path, progress: Progress = _quiet) -> list[dict[str, Any]]:
    """Run the scenario once per value of ``key``; writes CSV rows and returns them."""
    rows: list[dict[str, Any]] = []
    reports = []
    for i, value in enumerate(values):
        text = f"{key}={int(value) if value == int(value) else value}"
        scen = scenario_mod.load(path, tuple(overrides) + (text,))
        result, reference = run_pair(scen, seed, engine, progress)
        rep = evaluate_pair(scen, result, reference, tuple(overrides) + (text,))
        reports.append(rep)
        ex = rep.excess_times
        row = {
            key: value,
            "min_separation_m": rounded(rep.min_separation_m),
            "loss_of_separation": rep.loss_of_separation,
            "deadlock": rep.deadlock,
            "excess_time_median_s": rounded(metrics._median(ex)) if ex else None,
            "excess_time_worst_s": rounded(max(ex)) if ex else None,
            "completed": all(v.completed for v in rep.vehicles if v.completed is not None),
        }
        for v in rep.vehicles:
            row[f"excess_time_s_{v.id}"] = rounded(v.excess_time_s)
            row[f"min_distance_m_{v.id}"] = rounded(v.min_distance_m)
        rows.append(row)
        progress(f"sweep {i + 1}/{len(values)}: {text}: min separation {row['min_separation_m']} m, "
                 f"worst excess {row['excess_time_worst_s']} s")
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})
    return rows


# --------------------------------------------------------------------------------------

# CPU seconds per vehicle pair and control tick, measured on this VM (circle of 64, safe,
# 1 core: fast 79.5 s, batch 51.2 s over 64 x 64 pairs x 10 Hz x the 191 s estimate_time_s).
SECONDS_PER_PAIR_TICK = {"fast": 1.0e-5, "batch": 6.3e-6}
WARN_RUN_S = 60.0
MAX_RUN_S = 1800.0  # past this an explicit --allow-long-run


def estimate_run_s(scen: scenario_mod.Scenario, engine: str) -> float:
    """Wall time one run will take: every vehicle against every other at 10 Hz over the
    scenario's estimated duration (fast, batch); the stack engine flies in real time."""
    from apfd.sim import fast
    sim_s = scen.max_time_s or fast.estimate_time_s(scen)
    if engine == "stack":
        return sim_s
    n = len(scen.vehicles)
    return SECONDS_PER_PAIR_TICK[engine] * n * n * sim_s * fast.CONTROL_HZ


def _duration(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def check_run_time(scen: scenario_mod.Scenario, engine: str, runs: int, allow_long: bool,
                   progress: Progress) -> None:
    """Warn about a long run; refuse one past MAX_RUN_S unless allowed (a ConfigError)."""
    est = estimate_run_s(scen, engine) * runs
    what = f"{len(scen.vehicles)} vehicles, {runs} run(s) with the {engine} engine: estimated {_duration(est)}"
    if est > MAX_RUN_S and not allow_long:
        raise ConfigError([f"{scen.source}: {what}, more than {_duration(MAX_RUN_S)}: give --allow-long-run "
                           "to fly it anyway (fewer vehicles, or --engine batch, are quicker)"])
    if est > WARN_RUN_S:
        progress(f"{what}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="apfd-sim", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario YAML file (configs/scenarios/*.yaml)")
    p.add_argument("--engine", choices=("fast", "batch", "stack"), default="fast",
                   help="fast: simulated time, no sockets (default); batch: the fast engine vectorised (numpy, big swarms); stack: fake autopilots + apfd daemons, real time")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. apf.time_to_react=5, faults.beacon_loss=0.3, "
                        "vehicles.1.v_max=5 (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="random seed (phases, GPS error, beacon faults)")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON ('-' for stdout)")
    p.add_argument("--plot", metavar="DIR", help="write trajectories, speed and distance PNGs here")
    p.add_argument("--sweep", metavar="KEY=A:B:STEP", help="run a parameter range; writes CSV and a plot")
    p.add_argument("--csv", metavar="FILE", help="where --sweep writes its CSV (default: in --plot DIR or here)")
    p.add_argument("--no-reference", action="store_true", help="skip the reference run (no excess times)")
    p.add_argument("--strict", action="store_true", help="exit 1 on a loss of separation or a deadlock")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--allow-long-run", action="store_true",
                   help=f"fly a run estimated to take longer than {_duration(MAX_RUN_S)}")
    return p


@interruptible("apfd-sim")
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    progress: Progress = _quiet if args.quiet else _stderr
    try:
        scen = scenario_mod.load(args.scenario, tuple(args.overrides))
        runs = 1 if args.no_reference else 2
        if args.sweep:
            key, values = parse_sweep(args.sweep)
            scenario_mod.load(args.scenario, tuple(args.overrides) + (f"{key}={values[0]}",))  # check the key early
            runs *= len(values)
        check_run_time(scen, args.engine, runs, args.allow_long_run, progress)
    except ConfigError as exc:
        for line in exc.problems:
            print(f"apfd-sim: {line}", file=sys.stderr)
        return 2

    if args.sweep:
        out_dir = Path(args.plot) if args.plot else Path(".")
        csv_path = Path(args.csv) if args.csv else out_dir / f"sweep-{scen.name}-{key.replace('.', '_')}.csv"
        t0 = time.perf_counter()
        try:
            rows = sweep(args.scenario, args.overrides, key, values, args.seed, args.engine, csv_path, progress)
        except ConfigError as exc:
            for line in exc.problems:
                print(f"apfd-sim: {line}", file=sys.stderr)
            return 2
        from apfd.sim import plots
        png = plots.sweep_plot(key, values, [r["min_separation_m"] for r in rows],
                               [r["excess_time_worst_s"] for r in rows], [r["excess_time_median_s"] for r in rows],
                               csv_path.with_suffix(".png"), scen.separation_m,
                               f"{scen.name}: sweep of {key} (preset {scen.preset}, seed {args.seed})")
        print(f"{key:>24} {'min_sep_m':>10} {'LoS':>4} {'excess_med_s':>12} {'excess_worst_s':>14} {'deadlock':>8}")
        for r in rows:
            print(f"{r[key]:>24g} {_s(r['min_separation_m']):>10} {'yes' if r['loss_of_separation'] else 'no':>4} "
                  f"{_s(r['excess_time_median_s']):>12} {_s(r['excess_time_worst_s']):>14} "
                  f"{'YES' if r['deadlock'] else 'no':>8}")
        print(f"wrote {csv_path} and {png} ({time.perf_counter() - t0:.1f} s)")
        if args.json:
            _write_json(args.json, {"scenario": scen.name, "engine": args.engine, "seed": args.seed,
                                    "sweep": key, "values": values, "rows": rows})
        bad = any(r["loss_of_separation"] or r["deadlock"] for r in rows)
        return 1 if (args.strict and bad) else 0

    try:
        result, reference = run_pair(scen, args.seed, args.engine, progress, not args.no_reference)
    except ConfigError as exc:  # what the chosen engine cannot fly
        for line in exc.problems:
            print(f"apfd-sim: {line}", file=sys.stderr)
        return 2
    report = evaluate_pair(scen, result, reference, args.overrides)
    label = f"preset {scen.preset}" + (f", {', '.join(args.overrides)}" if args.overrides else "")
    print(f"{scen.name}: {args.engine} engine, seed {args.seed}, {label}; {result.sim_time_s:.1f} s simulated "
          f"in {result.wall_time_s:.2f} s")
    print(metrics.format_table(report))
    if args.json:
        _write_json(args.json, report.to_json())
    if args.plot:
        from apfd.sim import plots
        paths = plots.plot_run(result, Path(args.plot), scen.separation_m, label=label)
        progress("wrote " + ", ".join(str(p) for p in paths))
    return 1 if (args.strict and (report.loss_of_separation or report.deadlock)) else 0


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _write_json(dest: str, data: Any) -> None:
    text = json.dumps(data, indent=2, allow_nan=False, default=str)
    if dest == "-":
        print(text)
    else:
        Path(dest).parent.mkdir(parents=True, exist_ok=True)
        Path(dest).write_text(text + "\n")


if __name__ == "__main__":
    sys.exit(main())
