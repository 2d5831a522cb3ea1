"""The flight log survives kills: torn last lines are skipped, rotation caps the size."""

import pytest

from apfd.shell import flightlog
def test_write_read_round_trip(tmp_path):
    log = flightlog.FlightLog(tmp_path, "run")
    for i in range(5):
        log.write("tick", {"i": i, "x": 0.1 * i})
    log.close()
    recs = list(flightlog.read(log.path))
    assert [r["i"] for r in recs] == list(range(5))
    assert recs[3]["x"] == 0.1 * 3  # floats round-trip exactly


def test_records_are_on_disk_without_close(tmp_path):
    log = flightlog.FlightLog(tmp_path, "run")
    log.write("tick", {"i": 1})
    # Another reader sees it at once: flushed per record (what survives a SIGKILL).
    assert list(flightlog.read(log.path))[0]["i"] == 1


def test_torn_last_line_is_skipped(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_bytes(b'{"kind":"tick","i":1}\n{"kind":"tick","i":2}\n{"kind":"ti')
    assert [r["i"] for r in flightlog.read(p)] == [1, 2]


def test_garbled_middle_line_is_skipped(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_bytes(b'{"i":1}\n\x00\x00garbage\n{"i":3}\n')
    assert [r["i"] for r in flightlog.read(p)] == [1, 3]


def test_rotation_caps_size_and_file_count(tmp_path):
    log = flightlog.FlightLog(tmp_path, "run", max_bytes=2000, keep_files=3)
    for i in range(500):
        log.write("tick", {"i": i, "pad": "x" * 50})
    log.close()
    files = list(tmp_path.glob("*.jsonl"))
    assert len(files) <= 3
    assert all(f.stat().st_size <= 2000 for f in files)
    # The newest records are kept.
    last = max(files, key=lambda f: f.stat().st_mtime)
    assert list(flightlog.read(last))[-1]["i"] == 499


def test_unwritable_dir_is_a_clear_error():
    # /proc refuses new directories even to root, so this holds however CI runs.
    with pytest.raises(flightlog.LogDirError, match="not writable"):
        flightlog.check_dir("/proc/apfd-logs")


def test_log_dir_that_is_a_file_is_a_clear_error(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(flightlog.LogDirError, match="log.dir"):
        flightlog.check_dir(f / "sub")
