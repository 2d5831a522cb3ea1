"""apfd.shell.atomic.write_atomic: the old file or the new one, never a torn one."""

from __future__ import annotations

import os

import pytest

from apfd.shell.atomic import write_atomic
from apfd.shell.keys import next_epoch


def test_replaces_and_syncs_file_and_directory(tmp_path, monkeypatch):
    target = tmp_path / "state.json"
    target.write_text("old")
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    write_atomic(target, "new")
    assert target.read_text() == "new" and len(synced) == 2
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


def test_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "state.json"
    target.write_text("old")

    def fail(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OSError):
        write_atomic(target, "new")
    assert target.read_text() == "old"


def test_the_epoch_counter_uses_it(tmp_path, monkeypatch):
    calls = []
    import apfd.shell.keys as keys

    monkeypatch.setattr(keys, "write_atomic", lambda p, text: calls.append((p.name, text)))
    assert next_epoch(tmp_path / "epoch") == 1
    assert calls == [("epoch", "1\n")]
