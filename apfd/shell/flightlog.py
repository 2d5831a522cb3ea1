"""The flight log: one file per run, every tick's inputs and outputs, every state change.

Two encodings of the same records (``log.flight_format``): ``msgpack`` (``*.msgpack``, the
daemon's default: each record a MessagePack map behind a 4-byte little-endian length; floats
stay float64, NaN and infinities included) and ``jsonl`` (``*.jsonl``, one JSON object per
line, the default before; older logs are JSON lines). Replay is bit-exact from either.
Packing a tick record with 100 neighbours costs a sixth to an eighth of ``json.dumps``, whose
float reprs are most of the daemon's per-tick work (docs/performance.md, 1b); ``apfd-replay
--export jsonl`` turns either into JSON lines for people and jq. Readers find the files of a
directory, either encoding, with :func:`log_files`.

Each record is one line, written and flushed to the kernel as a whole (a SIGKILL loses
nothing written); a background thread fsyncs the file at least every ``fsync_interval_s``
while there is unsynced data, so a power cut loses at most that much and leaves at worst
one torn last line, which :func:`read` skips. The fsync runs off the event loop: on an SD
card it can take tens of milliseconds, which the control tick must not wait for. Files
rotate at ``max_bytes`` and only the newest ``keep_files`` flight-log files in the
directory are kept (older flights' too), so the SD card never fills.
"""

from __future__ import annotations

import json
import os
import re
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

SCHEMA = 1
ENCODINGS = {"jsonl": ".jsonl", "msgpack": ".msgpack"}  # encoding -> file suffix
SUFFIXES = tuple(ENCODINGS.values())
_LEN = struct.Struct("<I")
MAX_RECORD_BYTES = 64 << 20  # a length beyond this is garbage, not a record
_FILE_RE = re.compile(r"^(?P<stem>.+?)(?:\.(?P<part>\d+))?(?:\.jsonl|\.msgpack)$")  # STEM[.PART].SUFFIX


def log_files(directory: str | Path) -> list[Path]:
    """Every flight-log file in ``directory``, of either encoding, in the order they were
    written: by run (the stem: vehicle id, start time, pid), then by rotation part."""
    def order(path: Path) -> tuple[str, int]:
        m = _FILE_RE.match(path.name)
        return (m["stem"], int(m["part"] or 0)) if m else (path.name, 0)

    return sorted((p for sfx in SUFFIXES for p in Path(directory).glob(f"*{sfx}")), key=order)


def read_dir(directory: str | Path) -> list[dict[str, Any]]:
    """Every record of every flight log in ``directory`` (see :func:`log_files`)."""
    return [rec for path in log_files(directory) for rec in read(path)]


def _packer():
    import msgpack  # only where the msgpack encoding is chosen or read

    return msgpack.Packer(use_bin_type=True, use_single_float=False).pack


def encode_msgpack(record: dict[str, Any], pack=None) -> bytes:
    """One framed MessagePack record: 4-byte little-endian length, then the map."""
    body = (pack or _packer())(record)
    return _LEN.pack(len(body)) + body


class LogDirError(OSError):
    """The log directory cannot be created or written."""


def check_dir(path: str | Path) -> Path:
    """Create the log dir if needed and prove it is writable; a clear error otherwise."""
    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".apfd-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise LogDirError(f"log.dir {str(d)!r} is not writable: {exc.strerror or exc}") from None
    return d


class FlightLog:
    """Appends records; the daemon calls :meth:`write` from the loop, never blocking long."""

    def __init__(self, directory: str | Path, stem: str, max_bytes: int = 50_000_000,
                 keep_files: int = 20, fsync_interval_s: float = 1.0,
                 clock=time.monotonic, sync_thread: bool = True, encoding: str = "jsonl") -> None:
        if encoding not in ENCODINGS:
            raise ValueError(f"flight-log encoding {encoding!r}: expected one of {', '.join(ENCODINGS)}")
        self.encoding = encoding
        self._suffix = ENCODINGS[encoding]
        self._pack = _packer() if encoding == "msgpack" else None
        self.dir = check_dir(directory)
        self.stem = stem
        self.max_bytes = max_bytes
        self.keep_files = keep_files
        self.fsync_interval_s = fsync_interval_s
        self._clock = clock
        self._part = 0
        self._file = None
        self._bytes = 0
        self._last_sync = clock()
        self._dirty = False
        self._lock = threading.Lock()  # the file object may be swapped or closed, not synced meanwhile
        self.records = 0
        self.syncs = 0
        self.sync_failures = 0  # fsyncs that failed (the data may not be on the card)
        self._open_next()
        self._stop = threading.Event()
        self._syncer: threading.Thread | None = None
        if sync_thread:
            self._syncer = threading.Thread(target=self._sync_loop, name="apfd-log-fsync", daemon=True)
            self._syncer.start()

    @property
    def path(self) -> Path:
        return self._path

    def _open_next(self) -> None:
        with self._lock:
            if self._file is not None:
                self._sync_locked()
                self._file.close()
            suffix = "" if self._part == 0 else f".{self._part}"
            self._path = self.dir / f"{self.stem}{suffix}{self._suffix}"
            self._file = (open(self._path, "ab", buffering=1 << 16) if self._pack is not None
                          else open(self._path, "a", encoding="utf-8", buffering=1 << 16))
            self._bytes = self._path.stat().st_size
            self._part += 1
        self._prune()

    def _prune(self) -> None:
        files = sorted((p for sfx in SUFFIXES for p in self.dir.glob(f"*{sfx}")), key=lambda p: p.stat().st_mtime)
        for old in files[: max(0, len(files) - self.keep_files)]:
            if old != self._path:
                try:
                    old.unlink()
                except OSError:
                    pass

    def write(self, kind: str, record: dict[str, Any]) -> None:
        if self._pack is not None:
            line = encode_msgpack({"kind": kind, **record}, self._pack)
        else:
            line = json.dumps({"kind": kind, **record}, separators=(",", ":"), allow_nan=True) + "\n"
        if self._bytes + len(line) > self.max_bytes and self._bytes > 0:
            self._open_next()
        self._file.write(line)
        self._file.flush()  # into the kernel every record: survives a SIGKILL
        self._bytes += len(line)
        self.records += 1
        self._dirty = True
        if self._syncer is None and self._clock() - self._last_sync >= self.fsync_interval_s:
            self.sync()  # no thread (tests): sync inline, as often

    def sync(self) -> None:
        """fsync now (the thread calls this; callers may too)."""
        with self._lock:
            self._sync_locked()

    def _sync_locked(self) -> None:
        if self._file is None:
            return
        self._dirty = False
        try:
            os.fsync(self._file.fileno())  # onto the card: survives a power cut
            self.syncs += 1
        except (OSError, ValueError):
            self.sync_failures += 1
        self._last_sync = self._clock()

    def _sync_loop(self) -> None:
        # Data written at time t is on the card by t + fsync_interval_s (+ the fsync itself).
        while not self._stop.wait(self.fsync_interval_s):
            if self._dirty:
                self.sync()

    def close(self) -> None:
        self._stop.set()
        if self._syncer is not None:
            self._syncer.join(5.0)
        with self._lock:
            if self._file is not None:
                self._file.flush()
                self._sync_locked()
                self._file.close()
                self._file = None


@dataclass
class ReadCounts:
    """What :func:`read_numbered` skipped, and how far it got."""

    torn_lines: int = 0  # incomplete last line (SIGKILL, power cut): skipped
    garbled_lines: int = 0  # a complete line that is not JSON: skipped
    bytes_read: int = 0  # by every read with these counts (several files: their sum)


MAX_LINE_BYTES = 16 << 20  # a tick record with 4096 neighbours is ~1.5 MB; longer is not ours


def read_numbered(path: str | Path, counts: ReadCounts | None = None) -> Iterator[tuple[int, Any]]:
    """(line number from 1, record) of one log file; a torn (incomplete) last line and a
    garbled line are skipped, never an error, and counted in ``counts``."""
    counts = counts if counts is not None else ReadCounts()
    if str(path).endswith(ENCODINGS["msgpack"]):
        yield from _read_msgpack(Path(path), counts)
        return
    with open(path, "rb") as f:
        lineno = 0
        while raw := f.readline(MAX_LINE_BYTES):
            lineno += 1
            counts.bytes_read += len(raw)
            if not raw.endswith(b"\n"):
                if len(raw) < MAX_LINE_BYTES:
                    counts.torn_lines += 1
                    return  # torn last line from a kill or power cut
                while (rest := f.readline(MAX_LINE_BYTES)) and not rest.endswith(b"\n"):
                    counts.bytes_read += len(rest)  # an over-long line: skipped in bounded memory
                counts.bytes_read += len(rest)
                counts.garbled_lines += 1
                continue
            try:
                yield lineno, json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
                # A line garbled by a crash mid-write (or nested past the parser's depth:
                # no record is); the rest is still good.
                counts.garbled_lines += 1
                continue


def _read_msgpack(path: Path, counts: ReadCounts) -> Iterator[tuple[int, Any]]:
    """Framed records, numbered from 1. A torn last frame ends the file (counted); a frame
    that does not decode to a record is counted garbled and the reader looks for the next
    frame that does, byte by byte (a crash mid-write leaves at most one such frame)."""
    import msgpack

    data = path.read_bytes()
    counts.bytes_read += len(data)
    pos, number, n = 0, 0, len(data)
    while pos < n:
        if pos + 4 > n:
            counts.torn_lines += 1
            return
        (length,) = _LEN.unpack_from(data, pos)
        end = pos + 4 + length
        if length <= MAX_RECORD_BYTES and end > n:
            counts.torn_lines += 1
            return
        rec = None
        if length <= MAX_RECORD_BYTES:
            try:
                rec = msgpack.unpackb(data[pos + 4:end], raw=False, strict_map_key=False)
            except (ValueError, msgpack.UnpackException):
                rec = None
        if isinstance(rec, dict) and "kind" in rec:
            number += 1
            yield number, rec
            pos = end
            continue
        counts.garbled_lines += 1
        pos += 1
        while pos + 4 <= n:  # resynchronise on the next frame that decodes to a record
            (length,) = _LEN.unpack_from(data, pos)
            if length <= MAX_RECORD_BYTES and pos + 4 + length <= n:
                try:
                    cand = msgpack.unpackb(data[pos + 4:pos + 4 + length], raw=False, strict_map_key=False)
                except (ValueError, msgpack.UnpackException):
                    cand = None
                if isinstance(cand, dict) and "kind" in cand:
                    break
            pos += 1
        else:
            return


def first_record(path: str | Path) -> dict | None:
    """The first record of a log file (its start record), reading no further; None if it has
    none whole."""
    with open(path, "rb") as f:
        if str(path).endswith(ENCODINGS["msgpack"]):
            head = f.read(4)
            if len(head) < 4 or _LEN.unpack(head)[0] > MAX_RECORD_BYTES:
                return None
            body = f.read(_LEN.unpack(head)[0])
            if len(body) < _LEN.unpack(head)[0]:
                return None
            import msgpack
            try:
                rec = msgpack.unpackb(body, raw=False, strict_map_key=False)
            except (ValueError, msgpack.UnpackException):
                return None
        else:
            raw = f.readline(MAX_LINE_BYTES)
            if not raw.endswith(b"\n"):
                return None
            try:
                rec = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
                return None
    return rec if isinstance(rec, dict) else None


def read(path: str | Path) -> Iterator[dict[str, Any]]:
    """Records of one log file; a torn (incomplete) last line is skipped, never an error."""
    for _, rec in read_numbered(path):
        yield rec
