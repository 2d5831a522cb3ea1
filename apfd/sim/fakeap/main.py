"""The ``apfd-fakeap`` command: the CLI, the socket loop, the truth file (see :mod:`apfd.sim.fakeap`)."""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import sys
import time
from typing import Any, Sequence, TextIO

from apfd.shell import logsetup
from apfd.shell.transport import SO_TIMESTAMPNS, arrival
from apfd.sim.fakeap.autopilot import FakeApConfig, FakeAutopilot
from apfd.sim.fakeap.gcs import GcsLink
from apfd.sim.model import Mode

log = logsetup.get("apfd.fakeap")

SITL_HOME = (-35.363261, 149.165230, 584.0, 353.0)
SITL_BASE_PORT = 14550
SITL_EKF_DELAY_S = 35.0
SITL_GPS_FIX_DELAY_S = 4.0
TRUTH_HZ = 10.0
IDLE_WAKE_S = 0.1  # the loop wakes at least this often (faults, EKF readiness)
MAX_PEERS = 8
PEER_EXPIRY_S = 30.0
MAX_DATAGRAMS_PER_WAKE = 256  # bound work per wake-up under a flood


def parse_hostport(text: str, what: str) -> tuple[str, int]:
    """``HOST:PORT`` (optionally ``udpout:``, ``udp:``, ``udpin:`` or ``udp://``-prefixed)."""
    t = text.strip()
    for prefix in ("udpout://", "udpin://", "udp://", "udpout:", "udpin:", "udp:"):
        if t.startswith(prefix):
            t = t[len(prefix) :]
            break
    host, sep, port_s = t.rpartition(":")
    if not sep or not port_s.isdigit() or not 0 <= int(port_s) <= 65535:
        raise argparse.ArgumentTypeError(f"{what} must be HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port_s)


def parse_home(text: str) -> tuple[float, float, float, float]:
    try:
        parts = [float(x) for x in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) not in (3, 4) or not (-90 <= parts[0] <= 90 and -180 <= parts[1] <= 180):
        raise argparse.ArgumentTypeError(f"--home must be LAT,LON,ALT[,YAW], got {text!r}")
    return parts[0], parts[1], parts[2], parts[3] if len(parts) == 4 else 0.0


def parse_mode(text: str) -> int:
    try:
        return Mode(int(text)).value if text.isdigit() else Mode[text.upper()].value
    except (KeyError, ValueError):
        raise argparse.ArgumentTypeError(f"unknown ArduCopter mode {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="apfd-fakeap",
        description="A fake ArduCopter (MAVLink 2 over UDP) flying apfd's multirotor model.",
    )
    p.add_argument("--sitl", action="store_true", help="ArduPilot SITL personality")
    p.add_argument("--instance", type=int, default=0, help="SITL instance N (with --sitl)")
    p.add_argument("--sysid", type=int, default=None, help="MAVLink system id (1; SITL: N+1)")
    p.add_argument("--out", type=lambda s: parse_hostport(s, "--out"), default=None,
                   help="where to send MAVLink, HOST:PORT (127.0.0.1:14550; SITL: 14550+10N)")
    p.add_argument("--bind", type=lambda s: parse_hostport(s, "--bind"),
                   default=("127.0.0.1", 0), help="own UDP socket (127.0.0.1:0)")
    p.add_argument("--home", type=parse_home, default=SITL_HOME,
                   help="origin and home LAT,LON,ALT_AMSL[,YAW_DEG] (SITL's CMAC)")
    p.add_argument("--start-north", type=float, default=0.0, help="start, m north of home")
    p.add_argument("--start-east", type=float, default=0.0, help="start, m east of home")
    p.add_argument("--gps-error-m", type=float, default=0.0, help="GPS error radius (0)")
    p.add_argument("--seed", type=int, default=None, help="seed for the GPS error (sysid)")
    p.add_argument("--ekf-delay-s", type=float, default=None,
                   help="boot to position estimate ready, s (2; SITL 35)")
    p.add_argument("--gps-fix-delay-s", type=float, default=None,
                   help="boot to first GPS fix, s (0; SITL 4)")
    p.add_argument("--ekf-failsafe-s", type=float, default=0.0,
                   help="LAND after this long without GPS in a position mode (0 = never)")
    p.add_argument("--rate-hz", type=float, default=50.0, help="physics rate (50)")
    p.add_argument("--initial-mode", type=parse_mode, default=Mode.STABILIZE.value,
                   help="mode at boot (STABILIZE)")
    p.add_argument("--truth", default=None, help="write the true state here at 10 Hz (JSONL)")
    p.add_argument("--control", type=int, default=None,
                   help="control/truth UDP port on 127.0.0.1 (0 = any free port)")
    p.add_argument("--gcs-port", type=int, default=None,
                   help="a ground-station link on 127.0.0.1:PORT, routed as ArduPilot does (0: any free port)")
    p.add_argument("--echo-adsb", action="store_true",
                   help="send the companion's own ADSB_VEHICLE back to it (as SRx_ADSB > 0 might)")
    p.add_argument("--log-level", type=str.lower, choices=sorted(logsetup.LEVELS), default="warning",
                   help="stderr log level (warning)")
    return p  # fmt: skip


def config_from_args(args: argparse.Namespace) -> tuple[FakeApConfig, tuple[str, int]]:
    """Resolve personality defaults; raises ValueError with a message for bad values."""
    if args.instance < 0 or args.instance > 99:
        raise ValueError("--instance must be 0..99")
    sitl = args.sitl
    sysid = args.sysid if args.sysid is not None else (args.instance + 1 if sitl else 1)
    if not 1 <= sysid <= 255:
        raise ValueError(f"--sysid must be 1..255, got {sysid}")
    out = args.out or ("127.0.0.1", SITL_BASE_PORT + (10 * args.instance if sitl else 0))
    ekf = args.ekf_delay_s if args.ekf_delay_s is not None else (SITL_EKF_DELAY_S if sitl else 2.0)
    fix = args.gps_fix_delay_s
    if fix is None:
        fix = SITL_GPS_FIX_DELAY_S if sitl else 0.0
    for name, value in (("--ekf-delay-s", ekf), ("--gps-fix-delay-s", fix),
                        ("--gps-error-m", args.gps_error_m),
                        ("--ekf-failsafe-s", args.ekf_failsafe_s)):  # fmt: skip
        if not value >= 0.0:
            raise ValueError(f"{name} must be >= 0, got {value}")
    if not 1.0 <= args.rate_hz <= 1000.0:
        raise ValueError(f"--rate-hz must be 1..1000, got {args.rate_hz}")
    lat, lon, alt, yaw = args.home
    cfg = FakeApConfig(
        sysid=sysid,
        origin_lat_deg=lat,
        origin_lon_deg=lon,
        origin_alt_m=alt,
        start_yaw_deg=yaw,
        start_north_m=args.start_north,
        start_east_m=args.start_east,
        gps_error_m=args.gps_error_m,
        seed=args.seed if args.seed is not None else sysid,
        ekf_delay_s=ekf,
        gps_fix_delay_s=fix,
        rate_hz=args.rate_hz,
        initial_mode=args.initial_mode,
        ekf_failsafe_s=args.ekf_failsafe_s,
        echo_adsb=args.echo_adsb,
    )
    return cfg, out


class FakeApProcess:
    """The single-threaded loop: one select() on the MAVLink and control sockets, woken at the
    physics rate. Owns the sockets, the truth file and the peer list."""

    def __init__(
        self,
        cfg: FakeApConfig,
        out: tuple[str, int],
        bind: tuple[str, int],
        control_port: int | None,
        truth_path: str | None,
        gcs_port: int | None = None,
    ) -> None:
        self.cfg = cfg
        self.out = out
        now = time.monotonic()
        self.ap = FakeAutopilot(cfg, now, unix_offset_s=time.time() - now)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        # MAVLink in is read when the loop wakes for its own reasons (a stream, the heartbeat, at
        # least every IDLE_WAKE_S), not on every datagram: MAVSDK re-sends the setpoint at 20 Hz,
        # and each wake-up costs more than the message. The kernel stamps each datagram's
        # arrival, so a setpoint still acts from the moment it arrived (physics is stepped to
        # it first); replies (COMMAND_ACK) leave at the next wake-up, within IDLE_WAKE_S.
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.polled = True
        except OSError:  # no kernel stamps: read on readiness
            self.polled = False
        self.ctl: socket.socket | None = None
        if control_port is not None:
            self.ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.ctl.bind(("127.0.0.1", control_port))
            self.ctl.setblocking(False)
        self.truth: TextIO | None = open(truth_path, "w", buffering=1) if truth_path else None
        self.gcs = GcsLink(gcs_port) if gcs_port is not None else None
        # Peers we send to: the --out address always, plus whoever talks to us (last seen).
        self.peers: dict[tuple[str, int], float] = {}
        self.send_errors = 0
        self.stop = False

    def ready_line(self) -> dict[str, Any]:
        host, port = self.sock.getsockname()
        return {
            "event": "ready",
            "sysid": self.cfg.sysid,
            "mavlink": [host, port],
            "out": list(self.out),
            "control_port": self.ctl.getsockname()[1] if self.ctl else None,
            "gcs_port": self.gcs.port if self.gcs else None,
            "pid": os.getpid(),
        }

    def send(self, packets: list[bytes], now: float) -> None:
        if self.gcs is not None:
            self.gcs.send(packets)  # the autopilot's own traffic goes to every link
            self.gcs.send(self.ap.routed, routed=True)
        self.ap.routed.clear()
        if not packets:
            return
        for addr, seen in list(self.peers.items()):
            if now - seen > PEER_EXPIRY_S:
                del self.peers[addr]
        targets = [self.out, *[a for a in self.peers if a != self.out]]
        for pkt in packets:
            for addr in targets:
                try:
                    self.sock.sendto(pkt, addr)
                except OSError:  # nobody listening yet (ICMP refused), buffer full: UDP drops
                    self.send_errors += 1

    def _drain_mavlink(self, now: float) -> None:
        wall_ns = time.time_ns()
        for _ in range(MAX_DATAGRAMS_PER_WAKE):
            try:
                data, anc, _, addr = self.sock.recvmsg(65535, 64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ECONNREFUSED reported for an earlier send
                continue
            t = min(now, arrival(anc, now, wall_ns)[0])  # when it arrived (monotonic)
            if self.ap.is_silent(t):
                self.ap.receive(data, t)  # counted and dropped
                continue
            if addr in self.peers or len(self.peers) < MAX_PEERS:
                self.peers[addr] = t
            # Physics up to its arrival first: a setpoint acts from then on, not on the steps
            # before it (the loop does not wake for every physics step).
            self.ap.advance_physics(t)
            self.send(self.ap.receive(data, t), now)

    def _drain_control(self, now: float) -> None:
        assert self.ctl is not None
        for _ in range(MAX_DATAGRAMS_PER_WAKE):
            try:
                data, addr = self.ctl.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            try:
                req = json.loads(data.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                self.ap.counters["control_errors"] += 1
                reply: dict[str, Any] = {"ok": False, "error": f"bad JSON: {exc}"}
            else:
                # Physics first, so that "truth" answers with the state as of now.
                self.ap.advance_physics(now)
                reply = self.ap.control(req, now)
            try:
                self.ctl.sendto(json.dumps(reply).encode(), addr)
            except OSError:
                self.send_errors += 1
            if self.ap.shutdown_requested:
                self.stop = True

    def run(self) -> int:
        # Physics is stepped lazily (Autopilot.advance_physics runs the fixed rate_hz steps up
        # to "now" whenever the state is needed), so the loop wakes only when a message is due
        # (a stream, the heartbeat, a truth line) or every IDLE_WAKE_S for faults and the EKF's
        # readiness: about 20 wake-ups a second instead of one per physics step.
        truth_period = 1.0 / TRUTH_HZ
        next_tick = time.monotonic()
        next_truth = self.ap.next_slot_s(next_tick, truth_period)  # on the streams' grid
        socks: list[socket.socket] = ([] if self.polled else [self.sock]) + ([self.ctl] if self.ctl else []) + \
            ([self.gcs.sock] if self.gcs else [])
        while not self.stop:
            wake = min(next_tick, self.ap.next_due_s(), next_truth if self.truth is not None else math.inf)
            timeout = max(0.0, wake - time.monotonic())
            try:
                readable, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:
                readable = []
            now = time.monotonic()
            if self.polled or self.sock in readable:
                self._drain_mavlink(now)
            if self.ctl is not None and self.ctl in readable:
                self._drain_control(now)
            if self.gcs is not None and self.gcs.sock in readable:
                self.gcs.drain()
            if now >= wake:
                self.send(self.ap.tick(now), now)
                next_tick = now + IDLE_WAKE_S  # any tick counts: no idle wake-up between streams
                if self.truth is not None and now >= next_truth:
                    self.truth.write(json.dumps(self.ap.truth(now)) + "\n")
                    next_truth = self.ap.next_slot_s(now, truth_period)
        return 0

    def close(self) -> None:
        self.sock.close()
        if self.ctl is not None:
            self.ctl.close()
        if self.truth is not None:
            self.truth.close()
        if self.gcs is not None:
            self.gcs.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``apfd-fakeap`` / ``python -m apfd.sim.fakeap``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg, out = config_from_args(args)
        proc = FakeApProcess(cfg, out, args.bind, args.control, args.truth, args.gcs_port)
    except (ValueError, OSError) as exc:
        parser.exit(2, f"apfd-fakeap: error: {exc}\n")
    logsetup.configure("auto", args.log_level, sysid=cfg.sysid)  # the daemon's way: JSON lines on stderr

    def on_signal(signum: int, frame: Any) -> None:
        proc.stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(json.dumps(proc.ready_line()), flush=True)
    log.info("started", out=f"{out[0]}:{out[1]}")
    try:
        return proc.run()
    finally:
        proc.close()


if __name__ == "__main__":
    sys.exit(main())
