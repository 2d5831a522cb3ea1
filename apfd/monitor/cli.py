"""apfd-monitor: the ground view of the swarm.

A passive listener on the swarm's beacon port: it holds the swarm key to verify beacons but
never sends anything (it has no send path: the socket is only read). It shows every vehicle
heard, its state flags and the age of its last beacon, the pairwise separations with the
closest pair highlighted and an alarm below ``--separation-m``, in the terminal and on a
local web page, and records what it saw to a .tlog that ``apfd-replay`` reads.

Exit codes: 0 stopped (SIGINT/SIGTERM or ``--duration-s`` over), 2 bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import socket
import sys
import time
from pathlib import Path

from apfd import config as config_mod
from apfd.monitor.swarm import Recorder, SwarmMonitor
from apfd.monitor.terminal import TerminalView
from apfd.shell import keys
from apfd.shell.transport import MAX_DATAGRAMS_PER_WAKE, open_socket

EXIT_OK, EXIT_INPUT = 0, 2
REFRESH_S = 0.2  # picture and web state; the terminal redraws every other refresh


class InputError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse would print the usage too)
        print(f"apfd-monitor: {message} (see --help)", file=sys.stderr)
        raise SystemExit(EXIT_INPUT)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="apfd-monitor", description=__doc__.splitlines()[0])
    p.add_argument("--config", metavar="FILE", help="an apfd config: its beacon section (port, address, "
                   "interface, key) is used; the options below override it")
    p.add_argument("--port", type=int, help="beacon UDP port (default 47800)")
    p.add_argument("--address", help="beacon address: a broadcast address or multicast group (joined)")
    p.add_argument("--interface", help="local address to listen on / join multicast with")
    p.add_argument("--key-file", help="the swarm key (hex, chmod 600), to verify beacons")
    p.add_argument("--key-id", type=int, help="its key id (default 1)")
    p.add_argument("--no-key", action="store_true", help="the swarm runs without authentication (demo only)")
    p.add_argument("--separation-m", type=float, default=15.0, help="alarm below this horizontal separation")
    p.add_argument("--stale-s", type=float, default=3.0, help="a vehicle is stale after this long silent")
    p.add_argument("--web", default="127.0.0.1:8470", metavar="HOST:PORT",
                   help="serve the web page here (default 127.0.0.1:8470; port 0: any free port)")
    p.add_argument("--no-web", action="store_true", help="no web page")
    p.add_argument("--record", metavar="FILE.tlog", help="record what is heard (apfd-replay reads it)")
    p.add_argument("--plain", action="store_true", help="one text line a second instead of the live table")
    p.add_argument("--duration-s", type=float, help="stop after this long (default: until Ctrl-C)")
    return p


def _web_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(f"--web {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8470")
    return host, int(port)


def _settings(args: argparse.Namespace):
    """(port, address, interface, keyring) from --config and the options."""
    beacon = config_mod.BeaconConfig()
    if args.config:
        try:
            beacon = config_mod.load(args.config).beacon
        except config_mod.ConfigError as exc:
            raise InputError("; ".join(exc.problems)) from None
    port = args.port if args.port is not None else beacon.port
    if not 1 <= port <= 65535:
        raise InputError(f"--port {port}: expected 1..65535")
    for name, value in (("--separation-m", args.separation_m), ("--stale-s", args.stale_s)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{name} {value}: expected a number > 0")
    if args.duration_s is not None and not args.duration_s > 0:
        raise InputError(f"--duration-s {args.duration_s}: expected a number > 0")
    address = args.address or beacon.address
    interface = args.interface or beacon.interface
    for name, value in (("--address", address), ("--interface", interface)):
        try:
            socket.inet_aton(value)
        except OSError:
            raise InputError(f"{name} {value!r}: expected an IPv4 address") from None
    if args.no_key and args.key_file:
        raise InputError("--no-key and --key-file: give one")
    key_file = None if args.no_key else (args.key_file or beacon.key_file)
    key_id = args.key_id if args.key_id is not None else beacon.key_id
    if key_file is None and not args.no_key and (args.config is None or beacon.require_key):
        raise InputError("no swarm key: give --key-file (the swarm's key file) or, for an "
                         "unauthenticated demo swarm, --no-key")
    try:
        keyring = keys.load_keyring(key_file, key_id, None if args.no_key else beacon.previous_key_file,
                                    beacon.previous_key_id, require_key=False)
    except keys.KeyFileError as exc:
        raise InputError(str(exc).replace("beacon.key_file", "key file")) from None
    return port, address, interface, keyring


def _stop_line(monitor: SwarmMonitor, recorder: Recorder | None, record: str | None) -> str:
    c = monitor.counters()
    closest = "-" if monitor.min_separation_m is None else f"{monitor.min_separation_m:.2f}"
    pair = f" ({monitor.min_pair[0]}-{monitor.min_pair[1]})" if monitor.min_pair else ""
    rec = f"; recorded {recorder.writer.frames} frames to {record}" if recorder else ""
    return f"apfd-monitor: stopped; {c['datagrams']} datagrams, {c['table_accepted']} accepted; closest seen {closest} m{pair}{rec}"


async def run(args: argparse.Namespace) -> int:
    port, address, interface, keyring = _settings(args)
    web_addr = None if args.no_web else _web_address(args.web)
    if args.record:
        parent = Path(args.record).resolve().parent
        if not parent.is_dir():
            raise InputError(f"--record {args.record!r}: directory {str(parent)!r} does not exist")
    try:
        sock = open_socket(address, port, interface)
    except OSError as exc:
        raise InputError(f"cannot listen on {address}:{port} (interface {interface}): {exc.strerror or exc}") from None
    web = None
    recorder = None
    view = None
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    try:
        if web_addr is not None:
            from apfd.monitor.web import WebView
            try:
                web = WebView(*web_addr)
            except OSError as exc:
                raise InputError(f"--web {args.web}: cannot serve: {exc.strerror or exc}") from None
            web.start()
            print(f"apfd-monitor: web page on {web.url}", file=sys.stderr, flush=True)
        try:
            recorder = Recorder(args.record) if args.record else None
        except OSError as exc:
            raise InputError(f"--record {args.record!r}: {exc.strerror or exc}") from None
        monitor = SwarmMonitor(keyring, args.separation_m, args.stale_s, recorder=recorder)
        source = f"{'key ' + str(keyring.current.key_id) if keyring else 'no key'} on {address}:{port}"
        print(f"apfd-monitor: listening ({source}), passive: nothing is sent", file=sys.stderr, flush=True)
        view = TerminalView(sys.stdout, not args.plain and sys.stdout.isatty(), source)

        def drain() -> None:
            for _ in range(MAX_DATAGRAMS_PER_WAKE):
                try:
                    data = sock.recv(2048)
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:
                    continue
                monitor.datagram(data, time.monotonic(), time.time())

        loop.add_reader(sock.fileno(), drain)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        t_end = None if args.duration_s is None else time.monotonic() + args.duration_s
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            now = time.monotonic()
            pic = monitor.refresh(now)
            if web is not None:
                web.publish(monitor.state(pic))
            view.show(now, pic, monitor.min_separation_m)
            try:
                await asyncio.wait_for(stop.wait(), REFRESH_S)
            except asyncio.TimeoutError:
                pass
        print(_stop_line(monitor, recorder, args.record), file=sys.stderr, flush=True)
    finally:
        try:
            loop.remove_reader(sock.fileno())
        except (ValueError, OSError):
            pass
        sock.close()
        if view is not None:
            view.close()
        if web is not None:
            web.close()
        if recorder is not None:
            recorder.close()
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return asyncio.run(run(args))
    except InputError as exc:
        print(f"apfd-monitor: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
