"""The full-stack engine: real fake-autopilot processes, real `apfd` daemons, real MAVSDK,
real MAVLink and real beacons over UDP loopback, in real time.

For each vehicle of a scenario it starts ``apfd-fakeap`` (the ArduCopter stand-in, which
writes its *true* position to a JSONL file) and an ``apfd`` daemon with a config written
for it. All daemons take off, wait for one common start time, fly, land and exit. The
reference (avoidance off) group runs at the same time on its own beacon port, so one
real-time run gives both. Network faults (loss, delay, duplication, reordering) are
applied by a relay that sits between the daemons' beacon send and receive ports.

Everything stays on 127.0.0.0/8: beacons go to 127.255.255.255, MAVLink to 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import os
import random
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import yaml

from apfd.config import NAMED_PARAMS
from apfd.core.geo import GeoOrigin
from apfd.shell import flightlog
from apfd.sim import children

LOOPBACK_BROADCAST = "127.255.255.255"
TAKEOFF_ALLOWANCE_S = 40.0  # connect + EKF delay + arm + climb to 10 m, before the common start


# Below Linux's ephemeral range (32768-60999): no socket bound to port 0 (a fake autopilot's,
# MAVSDK's) is given one of these meanwhile. bind(0) was not enough: two test workers got the
# same port within 50 ms (make test, 2026-12-20). Each pytest-xdist worker (and the processes
# its tests start, which inherit PYTEST_XDIST_WORKER) picks from a block of its own, so two
# workers' tests never pick the same port; other processes pick above the blocks.
PICK_PORTS = range(20000, 32768)
WORKER_BLOCK = 1500  # ports per test worker: gw0 20000-21499, gw1 21500-22999, ...
WORKER_BLOCKS = 6
_handed_out: set[int] = set()
_pick = random.SystemRandom()


def _pick_range() -> range:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker.startswith("gw") and worker[2:].isdigit():
        start = PICK_PORTS.start + WORKER_BLOCK * (int(worker[2:]) % WORKER_BLOCKS)
        return range(start, start + WORKER_BLOCK)
    return range(PICK_PORTS.start + WORKER_BLOCK * WORKER_BLOCKS, PICK_PORTS.stop)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago: a random one of this process's
    block of ``PICK_PORTS`` that binds, never the same twice in this process (bind port 0 if
    none is left)."""
    ports = _pick_range()
    for _ in range(200):
        port = _pick.choice(ports)
        if port in _handed_out:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        _handed_out.add(port)
        return port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class VehicleSpec:
    """One vehicle of a stack run, in the scenario's NED frame about ``origin``."""

    id: int
    start_ne: tuple[float, float]
    waypoints_ne: list[tuple[float, float]]
    avoid: bool = True
    apf: dict[str, Any] = field(default_factory=dict)  # config `apf:` section values
    gps_error_m: float = 0.0
    hover: bool = False  # no waypoints, never lands: an obstacle for the others


@dataclass
class StackPlan:
    name: str
    origin: tuple[float, float, float]  # lat, lon, AMSL alt of the scenario origin
    altitude_m: float
    vehicles: list[VehicleSpec]
    beacon_loss: float = 0.0
    beacon_delay_s: float = 0.0
    beacon_duplicate: float = 0.0
    beacon_reorder: float = 0.0
    clock_offset_s: float = 0.0  # ± per vehicle, alternating
    with_reference: bool = True
    timeout_s: float = 600.0
    base_config: dict[str, Any] = field(default_factory=dict)  # merged under each daemon's config
    start_delay_s: float = TAKEOFF_ALLOWANCE_S  # from launch to the common mission start


@dataclass
class StackRun:
    """What one group of vehicles did: truth tracks and how each daemon ended."""

    truth: dict[int, list[dict]]  # vehicle id -> truth samples (t_s wall time, NED about origin)
    start_time_unix_s: float
    exit_codes: dict[int, int | None]
    logs: dict[int, Path]
    flight_logs: dict[int, list[Path]]


@dataclass
class StackResult:
    run: StackRun
    reference: StackRun | None
    out_dir: Path


class BeaconRelay(asyncio.DatagramProtocol):
    """Forwards beacons from the send port to the listen port, with faults, on loopback."""

    def __init__(self, listen_port: int, loss: float, delay_s: float, duplicate: float,
                 reorder: float, seed: int) -> None:
        self.listen_port = listen_port
        self.loss, self.delay_s, self.duplicate, self.reorder = loss, delay_s, duplicate, reorder
        self.rng = random.Random(seed)
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.out.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.counts = {"in": 0, "dropped": 0, "duplicated": 0, "reordered": 0}

    def datagram_received(self, data: bytes, addr) -> None:
        self.counts["in"] += 1
        if self.rng.random() < self.loss:
            self.counts["dropped"] += 1
            return
        copies = 2 if self.rng.random() < self.duplicate else 1
        self.counts["duplicated"] += copies - 1
        loop = asyncio.get_running_loop()
        for _ in range(copies):
            delay = self.delay_s
            if self.rng.random() < self.reorder:  # held back past the next beacon or two
                delay += self.rng.uniform(0.2, 0.5)
                self.counts["reordered"] += 1
            loop.call_later(delay, self._send, data)

    def _send(self, data: bytes) -> None:
        try:
            self.out.sendto(data, (LOOPBACK_BROADCAST, self.listen_port))
        except OSError:
            pass


def _daemon_config(spec: VehicleSpec, plan: StackPlan, mav_port: int,
                   beacon_port: int, send_port: int | None, start_time: float, run_dir: Path,
                   key_file: Path) -> dict:
    origin = GeoOrigin(*plan.origin)
    waypoints = []
    for n, e in spec.waypoints_ne:
        lat, lon, _ = origin.to_geodetic(n, e, 0.0)
        waypoints.append({"lat": lat, "lon": lon})
    own = {
        "vehicle": {"id": spec.id, "connection": f"udpin://127.0.0.1:{mav_port}", "connect_timeout_s": 30},
        "mission": {"altitude_m": plan.altitude_m, "takeoff": True, "land_at_end": not spec.hover,
                    "exit_after_landing": True, "start_time_unix_s": start_time, "waypoints": waypoints},
        "apf": {**spec.apf, "avoid": spec.avoid},
        "beacon": {"port": beacon_port, "send_port": send_port, "address": LOOPBACK_BROADCAST,
                   "key_file": str(key_file), "epoch_file": str(run_dir / f"epoch-{spec.id}")},
        "log": {"dir": str(run_dir / f"flightlogs-{spec.id}"), "format": "json"},
        "safety": {"arm_timeout_s": 30},
    }
    return _merge(plan.base_config, own)


def _merge(base: dict, own: dict) -> dict:
    """``own`` over ``base``, section by section (the run's ports and routes always win)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for key, value in own.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def _spawn(cmd: list[str], log_path: Path) -> subprocess.Popen:
    log = open(log_path, "wb")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return children.popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def _stop(procs: list[subprocess.Popen], grace_s: float = 10.0) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


def _read_truth(path: Path, origin: GeoOrigin) -> list[dict]:
    samples = []
    if not path.exists():
        return samples
    for rec in flightlog.read(path):  # JSON lines; the torn last line of a killed process skipped
        n, e, d = origin.to_ned(rec["lat"], rec["lon"], rec["alt_m"])
        samples.append({**rec, "north_m": n, "east_m": e, "down_m": d})
    return samples


async def _run_group(plan: StackPlan, specs: list[VehicleSpec], run_dir: Path, start_time: float,
                     seed: int, progress: Callable[[str], None]) -> tuple[list, dict, BeaconRelay | None]:
    """Start one group's processes; returns (processes, per-vehicle paths, relay)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    key_file = run_dir / "swarm.key"
    key_file.write_text(secrets.token_hex(32) + "\n")
    key_file.chmod(0o600)
    origin = GeoOrigin(*plan.origin)
    beacon_port = free_udp_port()
    faulty = any((plan.beacon_loss, plan.beacon_delay_s, plan.beacon_duplicate, plan.beacon_reorder))
    relay = None
    send_port = None
    if faulty:
        send_port = free_udp_port()
        loop = asyncio.get_running_loop()
        relay = BeaconRelay(beacon_port, plan.beacon_loss, plan.beacon_delay_s, plan.beacon_duplicate,
                            plan.beacon_reorder, seed)
        # Bound to the broadcast address: a socket bound to 127.0.0.1 never sees the
        # daemons' beacons, which go to 127.255.255.255:send_port.
        await loop.create_datagram_endpoint(lambda: relay, local_addr=(LOOPBACK_BROADCAST, send_port))
    procs: list[subprocess.Popen] = []
    paths: dict[int, dict[str, Path]] = {}
    for i, spec in enumerate(specs):
        mav_port = free_udp_port()
        lat, lon, alt = origin.to_geodetic(spec.start_ne[0], spec.start_ne[1], 0.0)
        truth = run_dir / f"truth-{spec.id}.jsonl"
        ap_cmd = [sys.executable, "-m", "apfd.sim.fakeap", "--sysid", str(spec.id + 1),
                  "--out", f"127.0.0.1:{mav_port}", "--home", f"{lat:.9f},{lon:.9f},{alt:.3f},0",
                  "--truth", str(truth), "--ekf-delay-s", "2", "--seed", str(seed * 1000 + spec.id)]
        if spec.gps_error_m > 0:
            ap_cmd += ["--gps-error-m", str(spec.gps_error_m)]
        cfg = _daemon_config(spec, plan, mav_port, beacon_port, send_port, start_time,
                             run_dir, key_file)
        cfg_path = run_dir / f"apfd-{spec.id}.yaml"
        cfg_path.write_text(yaml.safe_dump(cfg, sort_keys=False))
        env_offset = plan.clock_offset_s * (1 if i % 2 == 0 else -1)
        procs.append(_spawn(ap_cmd, run_dir / f"fakeap-{spec.id}.log"))
        daemon_cmd = [sys.executable, "-m", "apfd", "--config", str(cfg_path)]
        if env_offset:
            daemon_cmd += ["--set", f"beacon.clock_offset_s={env_offset}"]
        procs.append(_spawn(daemon_cmd, run_dir / f"apfd-{spec.id}.log"))
        paths[spec.id] = {"spec": spec, "truth": truth, "log": run_dir / f"apfd-{spec.id}.log",
                          "flightlogs": run_dir / f"flightlogs-{spec.id}"}
    progress(f"{run_dir.name}: started {len(specs)} fake autopilots and {len(specs)} daemons")
    return procs, paths, relay


def _collect(plan: StackPlan, procs: list[subprocess.Popen], paths: dict, start_time: float) -> StackRun:
    origin = GeoOrigin(*plan.origin)
    daemons = procs[1::2]
    return StackRun(
        truth={vid: _read_truth(p["truth"], origin) for vid, p in paths.items()},
        start_time_unix_s=start_time,
        exit_codes={vid: d.returncode for vid, d in zip(paths, daemons)},
        logs={vid: p["log"] for vid, p in paths.items()},
        flight_logs={vid: flightlog.log_files(p["flightlogs"]) for vid, p in paths.items()},
    )


async def run_async(plan: StackPlan, seed: int = 0, out_dir: Path | None = None,
                    progress: Callable[[str], None] = lambda s: print(s, file=sys.stderr)) -> StackResult:
    out_dir = Path(out_dir or tempfile.mkdtemp(prefix=f"apfd-stack-{plan.name}-"))
    start_time = time.time() + plan.start_delay_s
    groups = {"avoid": plan.vehicles}
    if plan.with_reference:
        groups["reference"] = [VehicleSpec(v.id, v.start_ne, v.waypoints_ne, False, v.apf, v.gps_error_m,
                                           v.hover) for v in plan.vehicles]
    started = {}
    all_procs: list[subprocess.Popen] = []
    try:
        for name, specs in groups.items():
            procs, paths, relay = await _run_group(plan, specs, out_dir / name, start_time, seed, progress)
            started[name] = (procs, paths, relay)
            all_procs += procs
        deadline = time.monotonic() + plan.timeout_s
        # Hovering vehicles never land: the run ends when every other daemon has exited.
        daemons = [p for procs, paths, _ in started.values()
                   for p, vpaths in zip(procs[1::2], paths.values()) if not vpaths["spec"].hover]
        last_report = 0.0
        while any(d.poll() is None for d in daemons):
            if time.monotonic() > deadline:
                progress(f"timeout after {plan.timeout_s:.0f} s: stopping")
                break
            now = time.time()
            if now - last_report >= 10.0:
                last_report = now
                flying = sum(d.poll() is None for d in daemons)
                phase = f"start in {start_time - now:.0f} s" if now < start_time else f"t+{now - start_time:.0f} s"
                progress(f"  {phase}: {flying}/{len(daemons)} daemons running")
            await asyncio.sleep(0.5)
    finally:
        _stop([p for procs, _, _ in started.values() for p in procs[1::2]])  # daemons first: they hold
        _stop([p for procs, _, _ in started.values() for p in procs[0::2]])
    runs = {name: _collect(plan, procs, paths, start_time) for name, (procs, paths, _) in started.items()}
    return StackResult(runs["avoid"], runs.get("reference"), out_dir)


def run(plan: StackPlan, seed: int = 0, out_dir: Path | None = None,
        progress: Callable[[str], None] = lambda s: print(s, file=sys.stderr)) -> StackResult:
    return asyncio.run(run_async(plan, seed, out_dir, progress))


# --- the engine contract of apfd.sim.tracks: Scenario in, RunResult out ----------------

def plan_from_scenario(scenario, with_reference: bool = True, base_config: dict | None = None) -> StackPlan:
    """A StackPlan for a validated :class:`apfd.sim.scenario.Scenario`."""
    vehicles = []
    for v in scenario.vehicles:
        if v.altitude_m is not None or v.start_altitude_m is not None or v.start_delay_s:
            from apfd.config import ConfigError
            raise ConfigError([f"{scenario.source}: vehicle {v.id}: the stack engine does not fly per-vehicle "
                               "altitude_m, start_altitude_m or start_delay_s yet (use --engine fast)"])
        apf: dict[str, Any] = {"preset": scenario.preset}
        over = scenario.overrides()
        named = {k: over.pop(k) for k in NAMED_PARAMS if k in over}
        apf.update(named)
        if v.v_max is not None:
            apf["v_max"] = v.v_max
        if over:
            apf["overrides"] = over
        wps = [] if v.hover else [(w.north, w.east) for w in v.waypoints]
        vehicles.append(VehicleSpec(v.id, (v.start.north, v.start.east), wps, v.avoid and not v.hover, apf,
                                    scenario.faults.gps_error_m, v.hover))
    f = scenario.faults
    return StackPlan(scenario.name, scenario.origin, scenario.altitude_m, vehicles, f.beacon_loss,
                     f.beacon_delay_s, f.beacon_duplicate, f.beacon_reorder, f.clock_offset_s,
                     with_reference, timeout_s=(scenario.max_time_s or 400.0) + TAKEOFF_ALLOWANCE_S + 60,
                     base_config=dict(base_config or {}))


def _progress_events(flight_logs: list[Path]) -> list[tuple[float, int]]:
    """(unix time, waypoints reached) whenever the daemon's mission index changed."""
    events: list[tuple[float, int]] = []
    offset = None
    last = 0
    for path in flight_logs:
        for rec in flightlog.read(path):
            if rec.get("kind") == "start":
                offset = rec["wall_time_s"] - rec["t_s"]
            elif rec.get("kind") == "tick" and offset is not None:
                idx = rec["out"]["progress"]
                if idx != last:
                    events.append((rec["t_s"] + offset, idx))
                    last = idx
    return events


def _tracks(run: StackRun, plan: StackPlan):
    from apfd.sim.tracks import track_from_truth

    out = {}
    for spec in plan.vehicles:
        out[spec.id] = track_from_truth(
            spec.id, run.truth.get(spec.id, []), run.start_time_unix_s, spec.start_ne, spec.waypoints_ne,
            avoid=spec.avoid, hover=spec.hover,
            progress_events=_progress_events(run.flight_logs.get(spec.id, [])))
    return out


def run_scenario(scenario, seed: int = 0, *, progress: Callable[[str], None] | None = None,
                 out_dir: Path | None = None, with_reference: bool = True, base_config: dict | None = None,
                 start_delay_s: float = TAKEOFF_ALLOWANCE_S):
    """Fly a scenario on the full stack (and its reference at the same time): RunResult."""
    from apfd.sim.tracks import RunResult

    say = progress or (lambda s: None)
    plan = plan_from_scenario(scenario, with_reference, base_config)
    plan.start_delay_s = start_delay_s
    t0 = time.monotonic()
    res = run(plan, seed, out_dir, say)
    wall = time.monotonic() - t0

    def result(run_: StackRun, name: str, ref=None) -> RunResult:
        tracks = _tracks(run_, plan)
        sim_time = max((t.t_s[-1] for t in tracks.values() if len(t)), default=0.0)
        failed = {vid: code for vid, code in run_.exit_codes.items() if code not in (0, None)}
        return RunResult(name, "stack", seed, tracks, sim_time, wall, ref,
                         info={"out_dir": str(res.out_dir), "exit_codes": run_.exit_codes,
                               "failed_daemons": failed})

    reference = result(res.reference, f"{scenario.name} (reference)") if res.reference else None
    return result(res.run, scenario.name, reference)
