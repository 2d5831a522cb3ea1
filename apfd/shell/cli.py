"""The `apfd` command: validate a config, or run the daemon.

Exit codes: 0 success (mission done, or stopped by SIGTERM/SIGINT), 1 the daemon failed
(it left the vehicle holding), 2 bad configuration or a refused start (key, log dir).
"""

from __future__ import annotations

import argparse
import sys

from apfd import config as config_mod
EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2
SITL_BASE_PORT = 14550  # MAVProxy's first output for `sim_vehicle.py -I 0`
SITL_MAX_INSTANCE = (65535 - SITL_BASE_PORT) // 10  # 5098: the port must exist


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="apfd", description=__doc__.splitlines()[0])
    p.add_argument("--config", metavar="FILE", help="YAML config (see configs/)")
    p.add_argument("--set", metavar="KEY.PATH=VALUE", action="append", default=[],
                   help="override one config value (validated like the file); repeatable")
    p.add_argument("--check", action="store_true", help="validate the config and exit (0 ok, 2 errors)")
    p.add_argument("--sitl", action="store_true",
                   help="defaults for ArduPilot SITL: listen on UDP 14550+10*N, id N+1, beacons on loopback")
    p.add_argument("--instance", type=int, default=None, metavar="N",
                   help=f"SITL instance 0..{SITL_MAX_INSTANCE} (with --sitl; default 0)")
    p.add_argument("--shadow", action="store_true", help="compute and log every command, send none")
    p.add_argument("--passive", action="store_true", help="only beacon; never command the vehicle")
    return p


def sitl_overrides(instance: int) -> tuple[str, ...]:
    """Config values that match `sim_vehicle.py -I N` (see docs/sitl.md)."""
    if not 0 <= instance <= SITL_MAX_INSTANCE:
        raise config_mod.ConfigError(
            [f"--instance {instance}: expected 0..{SITL_MAX_INSTANCE} (UDP port 14550 + 10*N)"])
    return (
        f"vehicle.connection=udpin://0.0.0.0:{SITL_BASE_PORT + 10 * instance}",
        f"vehicle.id={instance + 1}",
        "vehicle.connect_timeout_s=120",
        "beacon.address=127.255.255.255",
        "safety.arm_timeout_s=180",  # SITL's EKF needs 35-40 s before it accepts arming
    )


def load_config(args: argparse.Namespace) -> config_mod.Config:
    overrides: tuple[str, ...] = ()
    if args.instance is not None and not args.sitl:
        raise config_mod.ConfigError(["--instance needs --sitl"])
    if args.sitl:
        overrides += sitl_overrides(args.instance or 0)
    if args.shadow:
        overrides += ("safety.mode=shadow",)
    if args.passive:
        overrides += ("safety.mode=passive",)
    overrides += tuple(args.set)
    if args.config:
        return config_mod.load(args.config, overrides)
    if args.sitl:
        return config_mod.from_dict({"beacon": {"require_key": False}}, "<--sitl defaults>", overrides)
    raise config_mod.ConfigError(["no config: give --config FILE (or --sitl for SITL defaults)"])


def start_problems(cfg: config_mod.Config) -> list[str]:
    """What would make the daemon refuse to start, checked without starting it (--check)."""
    import os
    import tempfile
    from pathlib import Path

    from apfd.shell import keys
    problems = []
    b = cfg.beacon
    try:
        keys.load_keyring(b.key_file, b.key_id, b.previous_key_file, b.previous_key_id, b.require_key)
    except (keys.KeyFileError, ValueError) as exc:
        problems.append(str(exc))

    def takes_a_file(directory: Path) -> str | None:
        # A probe file that is removed again, so the check creates nothing; os.access would
        # say yes to root on a read-only mount.
        try:
            fd, probe = tempfile.mkstemp(prefix=".apfd-check-", dir=directory)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            return f"{directory}: {exc.strerror or exc}"
        return None

    # The daemon creates log.dir and its parents: the nearest existing one must take a file.
    log_dir = Path(cfg.log.dir).absolute()
    existing = next((p for p in (log_dir, *log_dir.parents) if p.exists()), Path("/"))
    if (why := takes_a_file(existing)) is not None:
        problems.append(f"log.dir {cfg.log.dir!r} is not writable ({why})")
    # The epoch counter is rewritten (temporary file + rename) in its own directory at every start.
    if b.epoch_file:
        epoch = Path(b.epoch_file).absolute()
        if epoch.is_dir():
            problems.append(f"beacon.epoch_file {b.epoch_file!r} is a directory")
        elif not epoch.parent.is_dir():
            problems.append(f"beacon.epoch_file {b.epoch_file!r}: directory {epoch.parent} does not exist")
        elif (why := takes_a_file(epoch.parent)) is not None:
            problems.append(f"beacon.epoch_file {b.epoch_file!r} is not writable ({why})")
    # The beacon socket binds to the interface's address: it must be one of this machine's.
    if b.interface != "0.0.0.0":
        import socket
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind((b.interface, 0))
        except OSError as exc:
            problems.append(f"beacon.interface {b.interface!r} is not an address of this machine "
                            f"({exc.strerror or exc})")
    return problems


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.shadow and args.passive:
        print("apfd: --shadow and --passive exclude each other", file=sys.stderr)
        return EXIT_CONFIG
    try:
        cfg = load_config(args)
    except config_mod.ConfigError as exc:
        for problem in exc.problems:
            print(f"apfd: config error: {problem}", file=sys.stderr)
        return EXIT_CONFIG
    if args.check:
        problems = start_problems(cfg)
        for problem in problems:
            print(f"apfd: {problem}", file=sys.stderr)
        if problems:
            return EXIT_CONFIG
        print(f"{cfg.source}: ok")
        return EXIT_OK
    from apfd.shell import daemon  # imported late: --check must not need MAVSDK

    return daemon.run(cfg)
