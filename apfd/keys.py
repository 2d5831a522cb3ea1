"""Loading the swarm key from disk, refusing anything unsafe (the shell side of auth)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from apfd.beacon import MIN_SECRET_BYTES, Key, Keyring


class KeyFileError(ValueError):
    """The key file is missing, too short, or readable by others."""


def read_key(path: str, key_id: int, what: str = "beacon.key_file") -> Key:
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise KeyFileError(f"{what} {path!r}: cannot read: {exc.strerror or exc}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{what} {path!r}: readable by others (mode {stat.S_IMODE(st.st_mode):04o}); "
                           f"run: chmod 600 {path}")
    data = p.read_bytes()
    stripped = data.strip()
    # A hex key (as tools/install-pi writes it) or raw bytes.
    try:
        secret = bytes.fromhex(stripped.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        secret = data
    if len(secret) < MIN_SECRET_BYTES:
        raise KeyFileError(f"{what} {path!r}: key is {len(secret)} bytes, expected at least {MIN_SECRET_BYTES}")
    return Key(key_id, secret)


def load_keyring(key_file: str | None, key_id: int, previous_file: str | None, previous_id: int,
                 require_key: bool) -> Keyring | None:
    """The keyring the config asks for, or None when authentication is off (demo only)."""
    if key_file is None:
        if require_key:
            raise KeyFileError("beacon.key_file is not set, and beacon.require_key is true: "
                               "give a key file (tools/install-pi makes one) or, for a demo on "
                               "loopback only, set beacon.require_key: false")
        return None
    current = read_key(key_file, key_id)
    previous = read_key(previous_file, previous_id, "beacon.previous_key_file") if previous_file else None
    return Keyring(current, previous)


def next_epoch(path: str | Path) -> int:
    """Increment and persist the boot counter that makes replay protection survive restarts."""
    p = Path(path)
    try:
        epoch = (int(p.read_text().strip()) + 1) % 65536
    except (OSError, ValueError):
        epoch = 1
    tmp = p.with_suffix(".tmp")
    tmp.write_text(f"{epoch}\n")
    os.replace(tmp, p)
    return epoch
