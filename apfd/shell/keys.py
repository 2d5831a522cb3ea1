"""Loading the swarm key from disk, refusing anything unsafe (the shell side of auth).

Refused (the daemon exits 2, nothing flown): a key file that is missing or unreadable, that
any group or other user may read or write (``chmod 600``), or that holds fewer than
``MIN_SECRET_BYTES`` bytes (hex as tools/install-pi writes it, or raw bytes); key ids that
clash or are out of range. The epoch (boot counter) file is persisted with fsync before it
is used: a restart must never reuse an epoch, or receivers would drop our new beacons as
replays until our sequence caught up with the old one.
"""

from __future__ import annotations

import stat
from pathlib import Path

from apfd.core.beacon import MIN_SECRET_BYTES, Key, Keyring
from apfd.shell.atomic import write_atomic


class KeyFileError(ValueError):
    """The key file is missing, too short, or readable by others."""


class EpochFileError(OSError):
    """The epoch file cannot be written (replay protection would not survive a restart)."""


def read_key(path: str, key_id: int, what: str = "beacon.key_file") -> Key:
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise KeyFileError(f"{what} {path!r}: cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{what} {path!r}: not a regular file")
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{what} {path!r}: readable by others (mode {stat.S_IMODE(st.st_mode):04o}); "
                           f"run: chmod 600 {path}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise KeyFileError(f"{what} {path!r}: cannot read: {exc.strerror or exc}") from None
    stripped = data.strip()
    # A hex key (as tools/install-pi writes it) or raw bytes.
    try:
        secret = bytes.fromhex(stripped.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        secret = data
    if len(secret) < MIN_SECRET_BYTES:
        raise KeyFileError(f"{what} {path!r}: key is {len(secret)} bytes, expected at least {MIN_SECRET_BYTES}")
    try:
        return Key(key_id, secret)
    except ValueError as exc:
        raise KeyFileError(f"{what} {path!r}: {exc}") from None


def load_keyring(key_file: str | None, key_id: int, previous_file: str | None, previous_id: int,
                 require_key: bool) -> Keyring | None:
    """The keyring the config asks for, or None when authentication is off (demo only)."""
    if key_file is None:
        if require_key:
            raise KeyFileError("beacon.key_file is not set, and beacon.require_key is true: "
                               "give a key file (tools/install-pi makes one) or, for a demo on "
                               "loopback only, set beacon.require_key: false")
        if previous_file is not None:
            raise KeyFileError("beacon.previous_key_file is set but beacon.key_file is not")
        return None
    current = read_key(key_file, key_id)
    previous = None
    if previous_file:
        if previous_id == key_id:
            raise KeyFileError(f"beacon.previous_key_id = {previous_id}: expected an id other than "
                               f"beacon.key_id ({key_id}), so receivers can tell the keys apart")
        previous = read_key(previous_file, previous_id, "beacon.previous_key_file")
    return Keyring(current, previous)


def next_epoch(path: str | Path) -> int:
    """Increment and persist (fsync'd) the boot counter that makes replay protection survive
    restarts. A missing or unreadable counter starts at 1."""
    p = Path(path)
    try:
        epoch = (int(p.read_text().strip()) + 1) % 65536
    except (OSError, ValueError):
        epoch = 1
    try:
        write_atomic(p, f"{epoch}\n")
    except OSError as exc:
        raise EpochFileError(f"beacon.epoch_file {str(p)!r}: cannot write: {exc.strerror or exc}") from None
    return epoch
