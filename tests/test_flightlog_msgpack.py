"""The msgpack flight-log encoding: the same records as JSON lines, every float bit for bit,
torn and garbled frames survived, replayed bit-exact and exported back to JSON lines."""

import json
import math
import struct

from apfd.replay import export, flights
from apfd.shell import flightlog
from tests.test_replay import write_synthetic_log


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b and type(a) is type(b)


def test_round_trip_keeps_every_float(tmp_path):
    log = flightlog.FlightLog(tmp_path, "run", encoding="msgpack")
    values = [0.1, -0.0, math.nan, math.inf, -math.inf, 5e-324, 1.7976931348623157e308, 1 / 3]
    log.write("tick", {"x": values, "n": None, "ok": True, "i": 2**40, "s": "avoiding", "nested": {"a": [1.5]}})
    log.close()
    assert log.path.suffix == ".msgpack"
    (rec,) = flightlog.read(log.path)
    assert _same(rec, {"kind": "tick", "x": values, "n": None, "ok": True, "i": 2**40, "s": "avoiding",
                       "nested": {"a": [1.5]}})


def test_torn_last_frame_and_garbled_frame_are_skipped(tmp_path):
    log = flightlog.FlightLog(tmp_path, "run", encoding="msgpack")
    for i in range(5):
        log.write("tick", {"i": i})
    log.close()
    data = bytearray(log.path.read_bytes())
    frame = len(data) // 5
    data[2 * frame + 5] = 0xC1  # a byte msgpack never uses, inside the third record
    p = tmp_path / "x.msgpack"
    p.write_bytes(bytes(data) + struct.pack("<I", 100) + b"\x81")  # and a torn sixth frame
    counts = flightlog.ReadCounts()
    assert [r["i"] for _, r in flightlog.read_numbered(p, counts)] == [0, 1, 3, 4]
    assert counts.garbled_lines == 1 and counts.torn_lines == 1


def test_rotation_and_pruning_cover_both_encodings(tmp_path):
    (tmp_path / "old.jsonl").write_text('{"kind":"start"}\n')
    log = flightlog.FlightLog(tmp_path, "run", max_bytes=200, keep_files=3, encoding="msgpack")
    for i in range(40):
        log.write("tick", {"i": i, "pad": "x" * 40})
    log.close()
    files = sorted(p.name for p in tmp_path.iterdir() if p.suffix in flightlog.SUFFIXES)
    assert len(files) == 3 and all(f.endswith(".msgpack") for f in files)


def test_msgpack_log_replays_bit_exact_and_exports_to_the_same_json(tmp_path):
    src = write_synthetic_log(tmp_path / "json")
    records = list(flightlog.read(src))
    out = tmp_path / "mp"
    log = flightlog.FlightLog(out, src.stem, encoding="msgpack")
    for rec in records:
        rec = dict(rec)
        log.write(rec.pop("kind"), rec)
    log.close()
    (run,) = flights.group_logs([log.path])
    rep = flights.replay_run(run)
    assert rep.bit_exact and rep.ticks == sum(r["kind"] == "tick" for r in records)
    (res,) = export.export([run], "jsonl", str(tmp_path / "back.jsonl"))
    back = [json.loads(line) for line in res.path.read_text().splitlines()]
    assert res.rows == len(records) and all(_same(a, b) for a, b in zip(back, records))
    # a seventh of the bytes is not the point, but it is smaller
    assert log.path.stat().st_size < src.stat().st_size
