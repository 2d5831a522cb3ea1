"""The simulators: the fast engine's real-time factor, and the stack engine's largest
swarm that still runs in real time on this machine.

Fast engine: the circle swap (``configs/scenarios/suite/circle.yaml``, ``circle.n=N``) at
each size, avoidance on (no reference run); the factor is simulated seconds per wall
second of :func:`apfd.sim.fast.run` (``RunResult.real_time_factor``). A size may carry a
simulated-time limit (``max_time_s``): the factor is then over what ran, which for the
circle must include the crowded middle (all vehicles meet at the centre).

Stack engine: one fake autopilot and one daemon per vehicle (:func:`apfd.sim.stack.run_scenario`,
no reference group), head-on pairs in parallel lanes (:func:`pairs_scenario`; the circle
swap deadlocks above 16 vehicles even on the fast engine, which would measure the
controller, not the machine), sizes searched upward (doubling, then bisecting between the
last size that coped and the first failure) within a wall-time budget. A size passes when
every daemon exits 0 and lands with its mission done, no pair comes closer than the
scenario's separation, and the pooled tick lateness p99 of all daemons while flying is
under 10 % of the period. It is *machine-bound* (inconclusive, and the search goes on) when
only the lateness missed, and would not have without the ticks that a machine-wide stall
explains (a stall monitor in its own process was not run at that moment either), or 90 % of
the late ticks fall in the machine's periodic stall window (which chance would fill at most
half), while the swarm's own processes left at least a quarter of the cores idle. The same scenario on the
fast engine tells whether a loss of separation is the controller's or the machine's.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from apfd.shell import flightlog
from apfd.bench import procstat
from apfd.sim import fast, metrics, scenario

CIRCLE = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / "suite" / "circle.yaml"
TICK_PERIOD_S = 0.1
LATENESS_LIMIT_SHARE = 0.10


def fast_engine(sizes: tuple[int, ...] = (2, 16, 64, 256), limits: dict[int, float] | None = None,
                progress: Callable[[str], None] = lambda s: None) -> dict:
    """Real-time factor of the fast engine for each circle size."""
    limits = limits or {}
    rows = []
    for n in sizes:
        over = [f"circle.n={n}"]
        if n in limits:
            over.append(f"max_time_s={limits[n]}")
        scen = scenario.load(CIRCLE, tuple(over))
        res = fast.run(scen, 0, progress=progress)
        rep = metrics.evaluate(res, None, scen.separation_m)
        c = res.counters
        rows.append({
            "vehicles": n, "radius_m": scen.circle.effective_radius_m(), "preset": scen.preset,
            "sim_time_s": res.sim_time_s, "wall_time_s": res.wall_time_s,
            "real_time_factor": res.real_time_factor, "time_limit_s": limits.get(n),
            "timed_out": bool(res.info.get("timed_out")), "ticks": c.get("ticks", 0),
            "wall_us_per_tick": res.wall_time_s / max(1, c.get("ticks", 1)) * 1e6,
            "neighbors_per_tick": c.get("neighbors_passed", 0) / max(1, c.get("ticks", 1)),
            "deliveries_per_beacon": c.get("deliveries", 0) / max(1, c.get("beacons_sent", 1)),
            "min_separation_m": rep.min_separation_m, "loss_of_separation": rep.loss_of_separation,
        })
        progress(f"  fast engine, {n} vehicles: {res.real_time_factor:.1f}x real time "
                 f"({res.sim_time_s:.0f} s simulated in {res.wall_time_s:.1f} s)")
    return {"scenario": str(CIRCLE.relative_to(CIRCLE.parents[3])), "rows": rows}


# --- the stack engine ----------------------------------------------------------------------

def _tick_lateness(flight_logs: dict[int, list[Path]]) -> tuple[list[float], dict[int, dict],
                                                                 list[tuple[float, float]]]:
    """Pooled lateness of every tick flown (state avoiding), per daemon, and (scheduled, late)."""
    pooled: list[float] = []
    per: dict[int, dict] = {}
    scheduled: list[tuple[float, float]] = []
    for vid, paths in flight_logs.items():
        ticks = [(r["t_s"] - r["lateness_s"], r["lateness_s"]) for p in paths for r in flightlog.read(p)
                 if r.get("kind") == "tick" and r.get("state") == "avoiding"]
        late = [x for _, x in ticks]
        pooled += late
        scheduled += ticks
        per[vid] = procstat.lateness_stats(late, TICK_PERIOD_S)
    return pooled, per, scheduled


class _Monitor(threading.Thread):
    """Beside one stack run: the machine's stalls from the mission start until :meth:`stop`,
    and the CPU share of every process of the run between two instants (all still flying)."""

    def __init__(self, marker: str, start_unix: float, cpu0_unix: float, cpu1_unix: float,
                 max_s: float = 900.0) -> None:
        super().__init__(daemon=True)
        self.max_s = max_s  # the monitor ends by itself even if nobody stops it
        self.marker, self.start_unix, self.t0, self.t1 = marker, start_unix, cpu0_unix, cpu1_unix
        self.result: dict = {}
        self.stalls: dict = {}
        self._halt = threading.Event()
        self._proc: subprocess.Popen | None = None

    def _sample(self) -> tuple[float, dict[int, float], float]:
        pids = procstat.pids_matching(self.marker)
        cpu = {p: c for p in pids if (c := procstat.cpu_s(p)) is not None}
        return time.monotonic(), cpu, procstat.machine_busy_s()[0]

    def run(self) -> None:
        if self._halt.wait(max(0.0, self.start_unix - time.time())):
            return
        self._proc = subprocess.Popen([sys.executable, "-m", "apfd.bench.traffic", "stalls", "--duration-s", f"{self.max_s:.0f}"],
                                      stdout=subprocess.PIPE)
        if self._halt.wait(max(0.0, self.t0 - time.time())):
            return
        w0, c0, m0 = self._sample()
        if self._halt.wait(max(0.0, self.t1 - time.time())):
            return
        w1, c1, m1 = self._sample()
        both = set(c0) & set(c1)
        used = sum(c1[p] - c0[p] for p in both)
        rss = sum(procstat.memory_kib(p).get("VmRSS", 0) for p in both) / 1024
        self.result = {"window_s": w1 - w0, "processes": len(both), "cpu_cores": used / (w1 - w0),
                       "machine_busy_cores": (m1 - m0) / (w1 - w0), "rss_mib_total": rss}

    def stop(self) -> None:
        self._halt.set()
        self.join(5.0)
        proc = self._proc
        if proc is None:
            return
        proc.terminate()  # the monitor prints what it saw on SIGTERM
        try:
            out, _ = proc.communicate(timeout=10.0)
            self.stalls = json.loads(out.decode().strip().splitlines()[-1])
        except (subprocess.TimeoutExpired, ValueError, IndexError):
            proc.kill()
            proc.wait(5)


def pairs_scenario(n: int, lane_m: float = 200.0, leg_m: float = 300.0, preset: str = "safe",
                   altitude_m: float = 10.0) -> scenario.Scenario:
    """``n // 2`` head-on pairs in parallel lanes ``lane_m`` apart, legs of ``leg_m``.

    Every pair is a head-on the controller resolves alone, so a failure as the swarm grows
    is the machine's, not the controller's; yet every daemon still hears every beacon
    (loopback has no range) and passes all ``n - 1`` neighbours to its controller and log.
    """
    vehicles = []
    for k in range(n // 2):
        east = k * lane_m
        vehicles.append({"id": 2 * k, "start": {"north": 0, "east": east}, "waypoints": [{"north": leg_m, "east": east}]})
        vehicles.append({"id": 2 * k + 1, "start": {"north": leg_m, "east": east},
                         "waypoints": [{"north": 0, "east": east}]})
    return scenario.from_dict({"name": f"pairs_{n}", "description": f"{n // 2} head-on pairs, lanes {lane_m:g} m apart",
                               "altitude_m": altitude_m, "apf": {"preset": preset}, "vehicles": vehicles})


def _start_times(flight_logs: dict[int, list[Path]]) -> dict[int, float | None]:
    """Unix time of each daemon's first tick in ``avoiding`` (its mission start)."""
    out: dict[int, float | None] = {}
    for vid, paths in flight_logs.items():
        offset, first = None, None
        for p in paths:
            for r in flightlog.read(p):
                if r.get("kind") == "start":
                    offset = r["wall_time_s"] - r["t_s"]
                elif r.get("kind") == "tick" and r.get("state") == "avoiding" and offset is not None:
                    first = r["t_s"] + offset
                    break
            if first is not None:
                break
        out[vid] = first
    return out


def _stack_trial(n: int, out_dir: Path, progress: Callable[[str], None], leg_m: float = 300.0,
                 allowance_base_s: float = 25.0, altitude_m: float = 10.0) -> dict:
    from apfd.sim import stack

    scen = pairs_scenario(n, leg_m=leg_m, altitude_m=altitude_m)
    ref = fast.run(scen, 0)
    fast_rep = metrics.evaluate(ref, None, scen.separation_m)
    flight_est_s = ref.sim_time_s
    # 2N processes start at once and import MAVSDK: give the common start time room to spare.
    allowance_s = allowance_base_s + 1.5 * n
    trial_dir = out_dir / f"n{n}"
    if trial_dir.exists():
        shutil.rmtree(trial_dir)  # an earlier run's flight logs would mix into this one's
    t_launch = time.time()
    start_unix = t_launch + allowance_s
    sampler = _Monitor(str(trial_dir), start_unix, start_unix + 3.0, start_unix + max(6.0, 0.5 * flight_est_s),
                       max_s=3.0 * flight_est_s + 120.0)
    sampler.start()
    try:
        res = stack.run_scenario(scen, 0, progress=progress, out_dir=trial_dir, with_reference=False,
                                 start_delay_s=allowance_s)
    finally:
        sampler.stop()
    rep = metrics.evaluate(res, None, scen.separation_m)
    logs = {vid: flightlog.log_files(trial_dir / "avoid" / f"flightlogs-{vid}") for vid in res.tracks}
    pooled, per, scheduled = _tick_lateness(logs)
    stalls = sampler.stalls.pop("intervals", [])
    attributed = procstat.attribute_to_stalls(scheduled, stalls, TICK_PERIOD_S)
    phase = procstat.late_in_stall_phase(scheduled, stalls, LATENESS_LIMIT_SHARE * TICK_PERIOD_S)
    starts = _start_times(logs)
    late_starters = sorted(v for v, t in starts.items() if t is None or t > start_unix + 1.0)
    lat = procstat.lateness_stats(pooled, TICK_PERIOD_S)
    worst = max((s.get("p99_share", 0.0) for s in per.values()), default=None)
    failed = res.info.get("failed_daemons", {})
    completed = all(t.completed for t in res.tracks.values())
    reasons = []
    if failed:
        reasons.append(f"daemons failed: {failed}")
    if not completed:
        reasons.append(f"{sum(not t.completed for t in res.tracks.values())} vehicles did not complete")
    if rep.loss_of_separation:
        reasons.append(f"loss of separation ({rep.min_separation_m:.1f} m)")
    late = not lat.get("ticks") or lat["p99_share"] >= LATENESS_LIMIT_SHARE
    if late:
        reasons.append(f"lateness p99 {lat.get('p99_share', float('nan')):.0%} of the period")
    # Inconclusive rather than failed: only the lateness missed, and without the ticks that a
    # machine-wide stall explains (the stall monitor, in its own process, was not run either)
    # it would not have; and the swarm itself left a quarter of the cores idle, so the stalls
    # were not its own load.
    # A daemon is a bigger process than the monitor and stays stalled longer, so a late tick
    # is also put down to the machine when the late ticks cluster in the machine's periodic
    # stall window far beyond chance.
    own = attributed["own"]
    explained = (own.get("ticks") and own["p99_share"] < LATENESS_LIMIT_SHARE) or (
        phase["share"] is not None and phase["share"] >= 0.9 and phase["chance"] <= 0.5)
    machine_bound = bool(late and len(reasons) == 1 and explained
                         and sampler.result.get("cpu_cores", float("inf")) < 0.75 * (os.cpu_count() or 1))
    return {
        "vehicles": n, "scenario": scen.description, "preset": scen.preset,
        "passed": not reasons, "machine_bound": machine_bound, "reasons": reasons, "wall_s": time.time() - t_launch,
        "takeoff_allowance_s": allowance_s, "late_starters": late_starters, "flight_s": res.sim_time_s,
        "lateness": lat, "lateness_without_machine_stalls": own,
        "machine_late_ticks": attributed["machine_late_ticks"], "stalls": sampler.stalls,
        "late_in_stall_phase": phase,
        "worst_daemon_p99_share": worst, "min_separation_m": rep.min_separation_m,
        "loss_of_separation": rep.loss_of_separation, "completed": completed, "failed_daemons": failed,
        "fast_engine_min_separation_m": fast_rep.min_separation_m,
        "fast_engine_loss_of_separation": fast_rep.loss_of_separation, "cpu": sampler.result,
    }


def stack_capacity(out_dir: Path, *, start: int = 2, max_n: int = 64, budget_s: float = 900.0,
                   leg_m: float = 300.0, allowance_base_s: float = 25.0, altitude_m: float = 10.0,
                   progress: Callable[[str], None] = lambda s: None, sizes: tuple[int, ...] | None = None) -> dict:
    """The largest swarm the stack engine flies in real time (see the module doc)."""
    t0 = time.monotonic()
    trials: list[dict] = []
    best, worst_fail = 0, None  # for the search: a machine-bound trial counts as coping

    def budget_left(n: int) -> bool:
        # A trial costs about its take-off allowance plus a minute or so of flight.
        return time.monotonic() - t0 + allowance_base_s + 1.5 * n + 90.0 <= budget_s

    def trial(n: int) -> bool:
        nonlocal best, worst_fail
        progress(f"  stack engine: {n} vehicles ({2 * n} processes)")
        r = _stack_trial(n, out_dir, progress, leg_m, allowance_base_s, altitude_m)
        trials.append(r)
        verdict = "PASS" if r["passed"] else ("INCONCLUSIVE (machine)" if r["machine_bound"] else "FAIL")
        progress(f"  stack engine, {n} vehicles: {verdict}"
                 f"  p99 {r['lateness'].get('p99_share', float('nan')):.1%} of the period, "
                 f"min separation {r['min_separation_m'] or float('nan'):.1f} m, "
                 f"CPU {r['cpu'].get('cpu_cores', float('nan')):.2f} cores, p99 without machine stalls "
                 f"{r['lateness_without_machine_stalls'].get('p99_share', float('nan')):.1%}"
                 + (f" ({'; '.join(r['reasons'])})" if r["reasons"] else ""))
        coped = r["passed"] or r["machine_bound"]
        if coped:
            best = max(best, n)
        else:
            worst_fail = n if worst_fail is None else min(worst_fail, n)
        return coped

    if sizes is not None:
        for n in sizes:
            if trials and not budget_left(n):
                break
            trial(n)
    else:
        n = start
        while n <= max_n and budget_left(n) and trial(n):
            n *= 2
        # Bisect between the last pass and the first failure, to a step of 4 (2 below 8);
        # pairs, so even sizes only.
        while worst_fail is not None and best and worst_fail - best > (4 if best >= 8 else 2):
            mid = (best + worst_fail) // 4 * 2
            if not budget_left(mid):
                break
            trial(mid)
    return {"criterion": f"all landed, no loss of separation, pooled lateness p99 < "
                         f"{LATENESS_LIMIT_SHARE:.0%} of the period",
            "scenario": f"head-on pairs in parallel lanes 200 m apart, legs of {leg_m:g} m, preset safe",
            "largest_passing": max((t["vehicles"] for t in trials if t["passed"]), default=0),
            "largest_passing_or_machine_bound": best, "smallest_failing": worst_fail, "trials": trials,
            "wall_s": time.monotonic() - t0}
