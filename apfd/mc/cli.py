"""``apfd-mc``: fly a sampled encounter model with several presets on Dask; stream the rows.

    apfd-mc MODEL --encounters N [--seed S] [--presets off,paper,safe]
            [--workers K | --scheduler ADDRESS] [--out DIR] [--json FILE] [--resume]
            [--engine fast|batch]

Every encounter is flown with every preset on the fast engine, paired (the same encounter,
the same engine seed); ``--engine batch`` flies each task's runs at once on the batch engine
(apfd/sim/batch.py: the fast engine's tracks bit for bit, so the same rows but for the
timing fields, for less CPU); ``off`` is no avoidance and the reference for excess times. Rows go
to ``DIR/results.jsonl`` as batches complete (``DIR/run.json`` says what was run); a killed
or interrupted run continues with ``--resume``, which flies only the missing rows. The
summary (``--json FILE``) is computed from the file. ``--workers 0`` runs in this process,
without Dask. Exit status: 0; 2 on bad input (model, options, an unreachable scheduler);
130 when interrupted (what is on disk stays valid: resume it).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

from apfd.config import ConfigError
from apfd.core.presets import PRESETS
from apfd.interrupt import interruptible, sigterm_as_interrupt
from apfd.mc import model as model_mod, stats
from apfd.mc.runner import BATCH_ENGINE_TASK, DEFAULT_PRESETS, OFF, run_batch
from apfd.mc import store
from apfd.mc.store import RESULTS, RunMeta, open_results

__all__ = ["main", "build_parser", "plan_batches", "CONNECT_TIMEOUT_S"]

CONNECT_TIMEOUT_S = 10.0  # reaching a scheduler
WORKERS_TIMEOUT_S = 15.0  # a reached scheduler must have a worker by then
TASK_TARGET_S = 4.0  # of CPU per task: Dask's per-task cost (tens of ms at most, rows included) stays < 1 %
RUN_COST_S = 0.05  # CPU of one encounter-run on this machine (tools/bench --only mc), for sizing batches only
ENGINES = ("fast", "batch")


class BadInput(Exception):
    """One line for the user; exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="apfd-mc", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="encounter model YAML (configs/mc/default.yaml)")
    p.add_argument("--encounters", type=int, required=True, metavar="N", help="encounters 0 .. N-1")
    p.add_argument("--seed", type=int, default=0, help="model seed (default 0)")
    p.add_argument("--presets", default=",".join(DEFAULT_PRESETS),
                   help=f"comma-separated: off (no avoidance) and any of {', '.join(sorted(PRESETS))} "
                        "(default off,paper,safe)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="K",
                       help="a local Dask cluster of K worker processes (default: one per core); 0: no Dask")
    where.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--out", metavar="DIR", help="results directory (default out/mc/MODEL-sSEED)")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON ('-' for stdout)")
    p.add_argument("--resume", action="store_true", help="continue the results in DIR (fly only missing rows)")
    p.add_argument("--batch", type=int, metavar="B", help="encounters per Dask task (default: about 4 CPU-seconds of work)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--engine", choices=ENGINES, default="fast",
                   help="fast: one run after another (default); batch: each task's runs at once on the batch "
                        "engine (the same rows, less CPU)")
    return p


def _presets(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    known = [OFF, *sorted(PRESETS)]
    bad = [n for n in names if n not in known]
    if not names or bad:
        raise BadInput(f"--presets {text!r}: expected a comma-separated list of {', '.join(known)}")
    if len(set(names)) != len(names):
        raise BadInput(f"--presets {text!r}: a preset is named twice")
    return names


def plan_batches(jobs: Iterable, batch: int) -> Iterator[list]:
    """Consecutive batches of ``batch`` jobs, made as they are taken."""
    it = iter(jobs)
    while chunk := list(itertools.islice(it, batch)):
        yield chunk


def _batch_size(requested: int | None, n_jobs: int, runs_per_job: float, workers: int, engine: str = "fast") -> int:
    if requested is not None:
        return requested
    by_time = max(1, round(TASK_TARGET_S / (RUN_COST_S * runs_per_job)))
    by_balance = max(1, n_jobs // (4 * max(1, workers)))  # several tasks per worker: the ends finish together
    if engine == "batch":
        return max(1, min(BATCH_ENGINE_TASK, -(-n_jobs // max(1, workers))))
    return max(1, min(by_time, by_balance))


# --------------------------------------------------------------------------------------
# Progress

class Progress:
    """A one-line bar on stderr: done / total, rate, time left, LoS so far per preset."""

    def __init__(self, total: int, presets: Sequence[str], quiet: bool) -> None:
        self.total, self.presets, self.quiet = total, presets, quiet
        self.done = 0
        self.los = {p: 0 for p in presets}
        self.t0 = time.monotonic()
        self.last = 0.0
        self.tty = sys.stderr.isatty()

    def add(self, rows: list[dict]) -> None:
        self.done += len({r["i"] for r in rows})
        for r in rows:
            if r["los"] and r["preset"] in self.los:
                self.los[r["preset"]] += 1
        self.show()

    def show(self, final: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if not final and now - self.last < (0.5 if self.tty else 15.0):
            return
        self.last = now
        el = now - self.t0
        rate = self.done / el if el > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(24 * frac)
        los = " ".join(f"{p} {n}" for p, n in self.los.items())
        line = (f"[{bar:<24}] {self.done}/{self.total} encounters {100 * frac:5.1f} %  {rate:5.2f}/s  "
                f"left {_hms(left)}  LoS: {los}")
        if self.tty:
            print("\r" + line, end="\n" if final else "", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--"
    s = int(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


# --------------------------------------------------------------------------------------
# Executors: in this process, or on Dask

def _serial(model, seed: int, batches: Iterable[list], engine: str) -> Iterator[list[dict]]:
    for b in batches:
        yield run_batch(model, seed, b, engine)


class _Dask:
    """A Dask client on a LocalCluster of our own, or on an existing scheduler."""

    def __init__(self, workers: int | None, scheduler: str | None) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise BadInput("Dask is not installed: pip install -e '.[mc]' (or --workers 0)") from None
        self.cluster = None
        if scheduler is not None:
            try:
                self.client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise BadInput(f"cannot reach the Dask scheduler at {scheduler} within {CONNECT_TIMEOUT_S:g} s "
                               f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
            try:
                self.client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
            except (TimeoutError, OSError):
                self.client.close()
                raise BadInput(f"the Dask scheduler at {scheduler} has no workers (waited {WORKERS_TIMEOUT_S:g} s): "
                               "start some with `dask worker " + scheduler + "`") from None
        else:
            n = workers if workers is not None else (os.cpu_count() or 1)
            # The worker processes start with Ctrl-C ignored (an ignored signal stays ignored in a
            # child): Ctrl-C reaches the whole process group, and it is this process that stops
            # them, after the last whole batch is on disk, instead of each dying with a traceback.
            with _ignoring(signal.SIGINT):
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                            scheduler_port=0, dashboard_address="127.0.0.1:0",
                                            silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
        self.n_workers = len(self.client.scheduler_info()["workers"])

    def run(self, model, seed: int, batches: Iterable[list], engine: str) -> Iterator[list[dict]]:
        from dask.distributed import as_completed
        window = 2 * self.n_workers + 2  # in flight: no worker waits for the next task; memory bounded
        pending = iter(batches)
        futures = as_completed()
        for b in [next(pending, None) for _ in range(window)]:
            if b is not None:
                futures.add(self.client.submit(run_batch, model, seed, b, engine, pure=False, retries=3))
        for fut in futures:
            rows = fut.result()
            fut.release()
            nxt = next(pending, None)
            if nxt is not None:
                futures.add(self.client.submit(run_batch, model, seed, nxt, engine, pure=False, retries=3))
            yield rows

    def close(self) -> None:
        try:
            self.client.close(timeout=10)
        finally:
            if self.cluster is not None:
                self.cluster.close(timeout=10)


# --------------------------------------------------------------------------------------

@contextlib.contextmanager
def _ignoring(*signals: signal.Signals) -> Iterator[None]:
    """These signals ignored meanwhile (handlers can be set in the main thread only)."""
    held = threading.current_thread() is threading.main_thread()
    previous = [(sig, signal.signal(sig, signal.SIG_IGN)) for sig in signals] if held else []
    try:
        yield
    finally:
        for sig, handler in previous:
            signal.signal(sig, handler)


@interruptible("apfd-mc")
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sigterm_as_interrupt()  # a service manager's stop: the same clean stop as Ctrl-C
    try:
        return _main(args)
    except (ConfigError, BadInput) as exc:
        lines = exc.problems if isinstance(exc, ConfigError) else [str(exc)]
        for line in lines:
            print(f"apfd-mc: {line}", file=sys.stderr)
        return 2


def _main(args: argparse.Namespace) -> int:
    model = model_mod.load(args.model)
    presets = _presets(args.presets)
    if args.encounters < 1:
        raise BadInput(f"--encounters {args.encounters}: expected an integer >= 1")
    if args.workers is not None and args.workers < 0:
        raise BadInput(f"--workers {args.workers}: expected an integer >= 0")
    if args.batch is not None and args.batch < 1:
        raise BadInput(f"--batch {args.batch}: expected an integer >= 1")
    out = Path(args.out or f"out/mc/{model.name}-s{args.seed}")
    meta = RunMeta(model.raw, str(args.model), args.seed, presets, args.encounters)
    rf = open_results(out, meta, args.resume)
    n_jobs = runs = 0
    for i in range(args.encounters):
        k = len(rf.todo(i, presets))
        n_jobs += k > 0
        runs += k

    def jobs() -> Iterator[tuple[int, tuple[str, ...], list | None]]:
        """(encounter, presets to fly, stored off reference), made as they are needed (memory)."""
        for i in range(args.encounters):
            todo = rf.todo(i, presets)
            if todo:
                yield i, todo, rf.ref_times.pop(i, None)

    skipped = args.encounters - n_jobs
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    executor = None
    interrupted = False
    n_workers = 0
    started = _utc_now()
    commit = _commit()  # at the start: the checkout may move while a long run flies the code it loaded
    t0 = t_ready = time.monotonic()
    busy_s = cpu_s = 0.0
    try:
        if args.workers == 0:
            n_workers = 1
        else:
            executor = _Dask(args.workers, args.scheduler)
            n_workers = executor.n_workers
        t_ready = time.monotonic()  # the cluster is up: from here on the encounters are flown
        batch = _batch_size(args.batch, n_jobs, runs / n_jobs if n_jobs else 1.0, n_workers, args.engine)
        batches = plan_batches(jobs(), batch)
        n_batches = -(-n_jobs // batch)
        where = (f"scheduler {args.scheduler}" if args.scheduler else
                 "this process" if executor is None else "a local Dask cluster")
        log(f"apfd-mc: {n_jobs} encounters to fly ({skipped} already in {out / RESULTS}) x "
            f"{','.join(presets)}; {n_batches} tasks of {batch} on {n_workers} worker(s) ({where})")
        bar = Progress(n_jobs, presets, args.quiet)
        stream = (_serial(model, args.seed, batches, args.engine) if executor is None
                  else executor.run(model, args.seed, batches, args.engine))
        for rows in stream:
            rf.append(rows)
            busy_s += sum(r["wall_s"] for r in rows)
            cpu_s += sum(r["cpu_s"] for r in rows)
            bar.add(rows)
        bar.show(final=True)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        rf.close()
        if executor is not None:
            # Ctrl-C and SIGTERM ignored while the workers stop: the stop is bounded (the close
            # timeouts), and a signal in the middle of it ended this process with a traceback
            # (a Ctrl-C just after the last rows). What finished is on disk already.
            with _ignoring(signal.SIGINT, signal.SIGTERM):
                try:
                    executor.close()
                except Exception:  # noqa: BLE001 - shutting down: the rows are on disk already
                    pass
    t_end = time.monotonic()
    wall, flying = t_end - t0, t_end - t_ready
    store.append_run_record(out, {
        "started_utc": started, "ended_utc": _utc_now(), "status": "interrupted" if interrupted else "complete",
        "presets": presets, "encounters": args.encounters, "to_fly": n_jobs, "flown_rows": rf.rows_written,
        "workers": n_workers, "scheduler": args.scheduler, "engine": args.engine, "wall_s": round(wall, 2),
        "flying_wall_s": round(flying, 2), "run_busy_s": round(busy_s, 2), "run_cpu_s": round(cpu_s, 2),
        "apfd_commit": commit,
        "load_average": list(os.getloadavg())})
    if interrupted:
        print(f"\napfd-mc: interrupted; what finished is in {out / RESULTS}: continue with --resume",
              file=sys.stderr)
        return 130
    summary = stats.summarise(out / RESULTS, presets)
    summary["run"] = {
        "model": str(args.model), "seed": args.seed, "presets": presets, "encounters_requested": args.encounters,
        "flown_now": n_jobs, "runs_now": runs, "workers": n_workers, "engine": args.engine, "wall_s": round(wall, 2),
        "startup_s": round(wall - flying, 2), "flying_wall_s": round(flying, 2), "run_busy_s": round(busy_s, 2),
        "encounter_runs_per_s": round(runs / flying, 3) if flying > 0 else None,
        "run_cpu_s": round(cpu_s, 2),
        "encounter_runs_per_core_s": round(runs / cpu_s, 3) if cpu_s > 0 else None,
        "worker_utilisation": round(busy_s / (n_workers * flying), 3) if flying > 0 and n_jobs else None,
        "out": str(out),
    }
    print(format_summary(summary))
    if args.json:
        text = json.dumps(summary, indent=2, allow_nan=False)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(text + "\n")
    return 0


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _commit() -> str | None:
    """The code that flew: APFD_COMMIT if set (a snapshot), else the package's git HEAD."""
    if os.environ.get("APFD_COMMIT"):
        return os.environ["APFD_COMMIT"]
    import subprocess
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                           text=True, timeout=5)
        return r.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _f(x: float | None, fmt: str = ".2e") -> str:
    return "-" if x is None else format(x, fmt)


def format_summary(s: dict[str, Any]) -> str:
    lines = [f"{s['encounters']} encounters with every preset",
             f"{'preset':>8} {'LoS':>6} {'P(LoS)':>9} {'95% CI (two-sided)':>21} {'upper95':>9} {'deadlocks':>9} "
             f"{'coop LoS':>10} {'noncoop LoS':>12} {'risk ratio vs off [95% CI]':>28}"]
    for name, p in s["presets"].items():
        rr = s["risk_ratio"].get(name)
        rr_text = "-" if not rr or rr["value"] is None else (
            f"{rr['value']:.3f} [{rr['lower95']:.3f}, {rr['upper95']:.3f}]")
        lines.append(
            f"{name:>8} {p['los']:>6} {_f(p['p_los'])} [{_f(p['p_los_lower95'])}, {_f(p['p_los_upper95_two_sided'])}] "
            f"{_f(p['p_los_upper95'])} {p['deadlocks']:>9} "
            f"{p['cooperative']['los']:>4}/{p['cooperative']['encounters']:<5} "
            f"{p['noncooperative']['los']:>5}/{p['noncooperative']['encounters']:<6} {rr_text:>28}")
    r = s.get("run")
    if r:
        lines.append(f"flown now: {r['flown_now']} encounters, {r['runs_now']} runs in {r['flying_wall_s']:.1f} s "
                     f"(+{r['startup_s']:.1f} s start-up) on {r['workers']} worker(s): "
                     f"{_f(r['encounter_runs_per_s'], '.2f')} encounter-runs/s, "
                     f"{_f(r['encounter_runs_per_core_s'], '.2f')} per CPU-second of the engine, workers busy "
                     f"{_f(r['worker_utilisation'], '.1%')}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
