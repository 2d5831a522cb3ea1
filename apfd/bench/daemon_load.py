"""A real daemon under load: one ``apfd`` against one fake autopilot, flying a long leg,
while simulated neighbours beacon at it and, last, a spoofed flood arrives.

Phases, one after the other in one flight, each measured over ``rounds`` back-to-back
windows after a warm-up: ``idle`` (no neighbours), ``n10``, ``n100`` (authenticated vehicles
at 5 Hz, sent by :mod:`apfd.bench.traffic`), ``n100+flood`` (the same plus spoofed packets at
``flood_rate``, one window). Per phase: tick lateness from the daemon's own flight log (every
tick record carries ``lateness_s``, measured on the monotonic clock, which this process
shares; pooled over the windows), the daemon's CPU (utime + stime from /proc over each
window, as a share of one core; the phase's figure is the median window's) and its resident
memory (VmRSS at the end of the phase, VmHWM the peak so far). The daemon's stop record gives
its receive counters, from which the flood's kernel drops follow.
"""

from __future__ import annotations

import json
import os
import secrets
import selectors
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import yaml

from apfd.shell import flightlog
from apfd.bench import procstat
from apfd.sim.stack import free_udp_port

HOME = (39.4816, -0.3462, 30.0)
LEG_NORTH_M = 20_000.0  # far enough that the mission never ends during the benchmark
TICK_PERIOD_S = 0.1


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int | None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


class _LogTail:
    """The states the daemon's flight log has recorded so far (either encoding; re-read in
    full at each poll, which only runs during the take-off)."""

    def __init__(self, directory: Path) -> None:
        self.dir = directory
        self.states: list[str] = []

    def poll(self) -> None:
        self.states = [r["state"] for r in flightlog.read_dir(self.dir) if r.get("kind") == "state"]


def _start_fakeap(mav_port: int, log_path: Path, profile_to: Path | None = None) -> tuple[subprocess.Popen, dict]:
    home = ",".join(str(x) for x in (*HOME, 0))
    prof = ["-m", "apfd.bench.cpuprofile", "-o", str(profile_to)] if profile_to is not None else []
    proc = subprocess.Popen([sys.executable, *prof, "-m", "apfd.sim.fakeap", "--out", f"127.0.0.1:{mav_port}",
                             "--sysid", "1", "--home", home, "--ekf-delay-s", "1", "--control", "0"],
                            stdout=subprocess.PIPE, stderr=open(log_path, "wb"), env=_env())
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(15.0):
            _stop(proc, signal.SIGKILL)
            raise RuntimeError("fake autopilot gave no ready line in 15 s")
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError(f"fake autopilot exited ({proc.wait(5)}) before it was ready")
    return proc, json.loads(line)


def _window(pid: int, seconds: float, others: dict[str, int] | None = None, rounds: int = 1) -> dict:
    """Measure ``pid`` over ``rounds`` back-to-back windows of ``seconds`` (and the machine's
    stalls beside them, one monitor for the whole).

    The phase's CPU is the median window's: on this kind of VM the same daemon's CPU over one
    30 s window varies from run to run by more than the 3 % target's margin (2.3-3.6 % at 10
    neighbours in four runs of one commit, 2026-12-20), so one window is a poor estimate; every
    window's figure is kept (``windows``) and reported.
    Thread shares and wake-ups are the median window's too, so they add up to its CPU.
    """
    monitor = subprocess.Popen([sys.executable, "-m", "apfd.bench.traffic", "stalls", "--duration-s",
                                str(seconds * rounds)], stdout=subprocess.PIPE, env=_env())
    others = others or {}

    def reading() -> dict:
        return {"t": time.monotonic(), "cpu": procstat.cpu_s(pid), "machine": procstat.machine_busy_s()[0],
                "threads": procstat.thread_cpu_s(pid), "wakeups": procstat.thread_wakeups(pid),
                "others": {k: procstat.cpu_s(p) for k, p in others.items()}}

    marks = [reading()]
    for _ in range(rounds):
        time.sleep(seconds)
        marks.append(reading())
    windows = [_between(a, b) for a, b in zip(marks, marks[1:])]
    measured = [w for w in windows if w["cpu_core_share"] is not None]
    median = statistics.median(w["cpu_core_share"] for w in measured) if measured else None
    typical = min(measured, key=lambda w: abs(w["cpu_core_share"] - median)) if measured else windows[0]
    mem = procstat.memory_kib(pid)
    first, last = marks[0], marks[-1]
    return {"t0": first["t"], "t1": last["t"], **typical, "cpu_core_share": median, "windows": windows,
            "machine_busy_cores": (last["machine"] - first["machine"]) / (last["t"] - first["t"]),
            "rss_mib": mem.get("VmRSS", 0) / 1024, "peak_rss_mib": mem.get("VmHWM", 0) / 1024,
            "threads": mem.get("Threads"), "stalls": _summary(monitor, 15.0)}


def _between(a: dict, b: dict) -> dict:
    """One window's figures from the readings at its two ends."""
    dt = b["t"] - a["t"]
    cpu = (b["cpu"] - a["cpu"]) / dt if a["cpu"] is not None and b["cpu"] is not None else None
    other_cpu = {f"{k}_cpu_core_share": (b["others"][k] - a["others"][k]) / dt for k in b["others"]
                 if a["others"].get(k) is not None and b["others"].get(k) is not None}
    threads = {k: (b["threads"][k] - a["threads"].get(k, 0.0)) / dt for k in b["threads"]}
    threads = dict(sorted(((k, v) for k, v in threads.items() if v > 0), key=lambda kv: -kv[1]))
    wakeups = (b["wakeups"] - a["wakeups"]) / dt if a["wakeups"] is not None and b["wakeups"] is not None else None
    return {"cpu_core_share": cpu, "thread_core_share": threads, "loop_wakeups_per_s": wakeups,
            "window_machine_busy_cores": (b["machine"] - a["machine"]) / dt, **other_cpu}


def run(out_dir: Path, *, window_s: float = 30.0, warmup_s: float = 4.0, flood_s: float = 20.0,
        flood_rate: float = 20_000.0, counts: tuple[int, ...] = (0, 10, 100), preset: str = "safe",
        rounds: int = 1, progress: Callable[[str], None] = lambda s: None, profile_to: Path | None = None) -> dict:
    """Fly one daemon through the phases; returns per-phase lateness, CPU and memory.

    ``rounds``: windows per phase, back to back (the phase's CPU is the median window's,
    see :func:`_window`; its lateness pools the ticks of them all).

    ``profile_to``: run the daemon under cProfile (its loop thread), stats written there at exit
    (the profiler's own cost inflates every CPU figure of such a run)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    key_file = out_dir / "swarm.key"
    key_file.write_text(secrets.token_hex(32) + "\n")
    key_file.chmod(0o600)
    mav_port, beacon_port = free_udp_port(), free_udp_port()
    log_dir = out_dir / "flightlogs"
    for old in flightlog.log_files(log_dir):
        old.unlink()
    cfg = {
        "vehicle": {"id": 1, "connection": f"udpin://127.0.0.1:{mav_port}", "connect_timeout_s": 30},
        "mission": {"altitude_m": 10, "takeoff": True, "land_at_end": True,
                    "waypoints": [{"north": LEG_NORTH_M, "east": 0}]},
        "apf": {"preset": preset},
        "beacon": {"port": beacon_port, "address": "127.255.255.255", "key_file": str(key_file), "key_id": 1,
                   "epoch_file": str(out_dir / "epoch")},
        "log": {"dir": str(log_dir), "format": "json", "level": "warning", "max_bytes": 2_000_000_000},
        "safety": {"arm_timeout_s": 30},
    }
    cfg_path = out_dir / "apfd.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    ap, ready = _start_fakeap(mav_port, out_dir / "fakeap.log",
                              profile_to.with_name("fakeap.prof") if profile_to is not None else None)
    prof = ["-m", "apfd.bench.cpuprofile", "-o", str(profile_to)] if profile_to is not None else []
    daemon = subprocess.Popen([sys.executable, *prof, "-m", "apfd", "--config", str(cfg_path)],
                              stdout=open(out_dir / "apfd.log", "wb"), stderr=subprocess.STDOUT, env=_env())
    traffic: list[tuple[str, subprocess.Popen]] = []
    phases: list[dict] = []
    flood_out: dict = {}
    senders: dict[str, dict] = {}
    try:
        tail = _LogTail(log_dir)
        deadline = time.monotonic() + 90.0
        while "avoiding" not in tail.states:
            if daemon.poll() is not None:
                raise RuntimeError(f"daemon exited ({daemon.returncode}) before flying; see {out_dir}/apfd.log")
            if time.monotonic() > deadline:
                raise RuntimeError(f"daemon not flying after 90 s (states {tail.states}); see {out_dir}")
            time.sleep(0.2)
            tail.poll()
        progress(f"  daemon flying (pid {daemon.pid}); phases of {rounds} x {window_s:g} s")
        from apfd.sim.control import FakeApControl

        ctl = FakeApControl(int(ready["control_port"]))
        epoch = 0
        for count in counts:
            for name, p in traffic:
                senders[name] = _sender_summary(p)
            traffic = []
            if count:
                epoch += 1
                north = float(ctl.truth().get("north_m", 0.0))
                traffic.append((f"n{count}", _spawn_neighbors(beacon_port, key_file, count, epoch, north,
                                                warmup_s + window_s * rounds + flood_s + 30.0, out_dir)))
            time.sleep(warmup_s)
            w = _window(daemon.pid, window_s, {"fakeap": ap.pid}, rounds)
            phases.append({"phase": f"n{count}" if count else "idle", "neighbors": count, **w})
            spread = "" if rounds == 1 else " (windows " + ", ".join(
                f"{x['cpu_core_share']:.1%}" for x in w["windows"]) + ")"
            progress(f"  {phases[-1]['phase']}: daemon {w['cpu_core_share']:.1%} of a core{spread}, "
                     f"{w['rss_mib']:.0f} MiB")
        # The flood, on top of the last phase's neighbours.
        flooder = subprocess.Popen([sys.executable, "-m", "apfd.bench.traffic", "flood", "--port", str(beacon_port),
                                    "--rate", str(flood_rate), "--duration-s", str(flood_s)],
                                   stdout=subprocess.PIPE, env=_env())
        time.sleep(min(1.0, flood_s / 4))
        w = _window(daemon.pid, max(0.5, flood_s - min(1.0, flood_s / 4) - 0.5), {"fakeap": ap.pid, "flood": flooder.pid})
        flood_out = _summary(flooder, flood_s + 10)
        phases.append({"phase": f"n{counts[-1]}+flood", "neighbors": counts[-1], **w})
        progress(f"  flood: {flood_out.get('rate_per_s', 0):.0f} packets/s sent; "
                 f"daemon {w['cpu_core_share']:.1%} of a core")
        ctl.close()
    finally:
        for name, p in traffic:
            senders[name] = _sender_summary(p)
        exit_code = _stop(daemon, timeout_s=20.0)
        _stop(ap)
    records = flightlog.read_dir(log_dir)
    ticks = [r for r in records if r.get("kind") == "tick"]
    stop = next((r for r in reversed(records) if r.get("kind") == "stop"), {})
    for ph in phases:
        inside = [t for t in ticks if ph["t0"] <= t["t_s"] < ph["t1"]]
        ph["lateness"] = procstat.lateness_stats([t["lateness_s"] for t in inside], TICK_PERIOD_S)
        stalls = ph["stalls"].pop("intervals", [])
        sched = [(t["t_s"] - t["lateness_s"], t["lateness_s"]) for t in inside]
        ph["lateness_attributed"] = procstat.attribute_to_stalls(sched, stalls, TICK_PERIOD_S)
        ph["late_in_stall_phase"] = procstat.late_in_stall_phase(sched, stalls, 0.05 * TICK_PERIOD_S)
        ph["ticks_expected"] = round((ph["t1"] - ph["t0"]) / TICK_PERIOD_S)
        ph["neighbors_seen"] = max((len(t["neighbors"]) for t in inside), default=0)
        ph["states"] = sorted({t["state"] for t in inside})
    counters = stop.get("counters", {})
    # Only the flood sends bad tags (the counter's name has changed before: match the suffix).
    flood_rx = sum(v for k, v in counters.items() if k.startswith("rx_") and k.endswith("bad_tag"))
    flood_sent = flood_out.get("sent", 0)
    return {
        "preset": preset, "window_s": window_s, "rounds": rounds, "flood_s": flood_s, "flood_rate_target": flood_rate,
        "phases": phases, "flood": {**flood_out, "received_by_daemon": flood_rx,
                                    "dropped_by_kernel": max(0, flood_sent - flood_rx)},
        "senders": senders, "daemon_exit_code": exit_code, "daemon_counters": counters,
        "stop_lateness": stop.get("lateness"),
    }


def _spawn_neighbors(port: int, key_file: Path, count: int, epoch: int, north: float, duration_s: float,
                     out_dir: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "apfd.bench.traffic", "neighbors", "--port", str(port), "--key-file", str(key_file),
         "--home", ",".join(str(x) for x in HOME), "--epoch", str(epoch), "--centre-north", f"{north:.1f}",
         "--duration-s", str(duration_s), "--count", str(count)],
        stdout=subprocess.PIPE, stderr=open(out_dir / f"sender-{count}.log", "wb"), env=_env())


def _summary(proc: subprocess.Popen, timeout_s: float) -> dict:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    try:
        return json.loads(out.decode().strip().splitlines()[-1])
    except (ValueError, IndexError):
        return {}


def _sender_summary(proc: subprocess.Popen) -> dict:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    return _summary(proc, 10.0)


# The loop thread's work by what it serves (function, as cProfile names it: file suffix, name).
PROFILE_PARTS = (
    ("control tick (all of it)", "apfd/shell/daemon.py", "_control"),
    ("  tick.step", "apfd/core/tick.py", "step"),
    ("  flight-log record (write)", "apfd/shell/flightlog.py", "write"),
    ("  neighbour snapshot", "apfd/shell/daemon.py", "_neighbors"),
    ("  velocity setpoint (MAVSDK)", "apfd/shell/vehicle.py", "send_velocity"),
    ("  MAVSDK telemetry (applied)", "apfd/shell/vehicle.py", "refresh_telemetry"),
    ("  beacons in (read, verify, table)", "apfd/shell/transport.py", "_drain"),
    ("beacons out (encode, sign, send)", "apfd/shell/daemon.py", "_beacon_send"),
    ("GCS messages (STATUSTEXT, ADS-B)", "apfd/shell/gcs.py", "run"),
)


def profile(out_dir: Path, window_s: float = 15.0, warmup_s: float = 3.0,
            progress: Callable[[str], None] = lambda s: None) -> dict:
    """One more flight under cProfile (idle, then 10 neighbours): where the loop thread's time
    goes. Shares are of the profiled process's life (wall), so they read as shares of a core;
    the profiler's own cost inflates them all alike."""
    prof = out_dir / "daemon.prof"
    run(out_dir, window_s=window_s, warmup_s=warmup_s, flood_s=0.5, flood_rate=10.0, counts=(0, 10),
        progress=progress, profile_to=prof)
    return profile_summary(prof)


def profile_summary(prof: Path) -> dict:
    """Shares of a core over the process's life (its wall time, written beside the stats by
    :mod:`apfd.bench.cpuprofile`); the times are the loop thread's CPU time."""
    import pstats

    st = pstats.Stats(str(prof))
    wall = prof.with_name(prof.name + ".wall")
    life_s = float(wall.read_text()) if wall.exists() else st.total_tt
    rows = []
    for name, suffix, func in PROFILE_PARTS:
        hits = [v for (f, _, fn), v in st.stats.items() if f.endswith(suffix) and fn == func]
        calls = sum(v[1] for v in hits)
        cum = sum(v[3] for v in hits)
        rows.append({"part": name, "calls_per_s": calls / life_s, "core_share": cum / life_s,
                     "us_per_call": cum / calls * 1e6 if calls else None})
    loop = [v for (f, _, fn), v in st.stats.items() if f.endswith("asyncio/base_events.py") and fn == "_run_once"]
    return {"life_s": life_s, "busy_share": st.total_tt / life_s, "loop_wakeups_per_s":
            sum(v[1] for v in loop) / life_s, "rows": rows}
