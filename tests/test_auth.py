"""Beacon authentication through the real daemon: refused starts (exit 2), key rotation,
replay protection (per-sender epoch and sequence, a freshness window, marks that survive a
sender's expiry and restart), every dropped beacon counted in the log's stop record."""

from __future__ import annotations

import secrets
import signal
import socket
import time
from pathlib import Path

import pytest
from daemon_harness import run_cli, running_daemon, ticks

from apfd.core import beacon as bc
from apfd.core.beacon import Beacon, Key, Status

LAT, LON, ALT = 39.4816, -0.3462, 40.0


def key_file(path: Path, secret: bytes, mode: int = 0o600) -> Path:
    path.write_text(secret.hex() + "\n")
    path.chmod(mode)
    return path


def refused(tmp_path: Path, beacon: dict) -> str:
    import yaml

    cfg = tmp_path / "apfd.yaml"
    cfg.write_text(yaml.safe_dump({"beacon": beacon, "log": {"dir": str(tmp_path / "logs")},
                                   "vehicle": {"connect_timeout_s": 1}}))
    res = run_cli(["--config", str(cfg)])
    out = res.stdout + res.stderr
    assert res.returncode == 2, out
    assert "refused to start" in res.stdout
    return out


# --- refused starts -------------------------------------------------------------------------

def test_no_key_file_refuses_by_default(tmp_path):
    out = refused(tmp_path, {})
    assert "beacon.key_file is not set" in out and "require_key" in out


def test_missing_key_file_refuses(tmp_path):
    assert "cannot read" in refused(tmp_path, {"key_file": str(tmp_path / "nope.key")})


def test_short_key_refuses(tmp_path):
    k = key_file(tmp_path / "short.key", b"x" * 8)
    assert "key is 8 bytes, expected at least 16" in refused(tmp_path, {"key_file": str(k)})


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660], ids=oct)
def test_key_readable_by_others_refuses(tmp_path, mode):
    k = key_file(tmp_path / "swarm.key", secrets.token_bytes(32), mode)
    out = refused(tmp_path, {"key_file": str(k)})
    assert "readable by others" in out and "chmod 600" in out


def test_key_file_that_is_a_directory_refuses(tmp_path):
    d = tmp_path / "keydir"
    d.mkdir(mode=0o700)
    assert "not a regular file" in refused(tmp_path, {"key_file": str(d)})


def test_rotation_with_the_same_key_id_twice_refuses(tmp_path):
    k1 = key_file(tmp_path / "a.key", secrets.token_bytes(32))
    k2 = key_file(tmp_path / "b.key", secrets.token_bytes(32))
    out = refused(tmp_path, {"key_file": str(k2), "key_id": 2, "previous_key_file": str(k1), "previous_key_id": 2})
    assert "previous_key_id" in out


@pytest.mark.slow
def test_running_without_a_key_warns_loudly(tmp_path):
    """What `apfd --sitl` without a config does (beacon.require_key: false): it runs, and says so."""
    import yaml

    cfg = tmp_path / "apfd.yaml"
    cfg.write_text(yaml.safe_dump({"beacon": {"require_key": False}, "log": {"dir": str(tmp_path / "logs")},
                                   "vehicle": {"connection": "udpin://127.0.0.1:9", "connect_timeout_s": 1}}))
    res = run_cli(["--config", str(cfg)])
    assert res.returncode == 1  # nothing to connect to
    assert "WARNING: beacons are NOT authenticated" in res.stdout


# --- a running daemon: rotation, replays, freshness, counters --------------------------------

def beacon(sender: int, epoch: int, seq: int, age_s: float = 0.0) -> Beacon:
    ts = int((time.time() - age_s) * 1e6)
    return Beacon(sender, epoch, seq, ts, LAT + 0.0005, LON, ALT, (0.0, 0.0, 0.0), Status.IN_AIR | Status.ARMED, 2.0)


def neighbour_ids(tick: dict) -> set[int]:
    return {n["sender_id"] for n in tick["neighbors"]}


@pytest.mark.slow
def test_rotation_replays_freshness_and_counters_through_a_running_daemon(tmp_path):
    old, new = secrets.token_bytes(32), secrets.token_bytes(32)
    k_old = key_file(tmp_path / "old.key", old)
    k_new = key_file(tmp_path / "new.key", new)
    cfg = {"mission": {"takeoff": False},
           "beacon": {"require_key": True, "key_file": str(k_new), "key_id": 2,
                      "previous_key_file": str(k_old), "previous_key_id": 1, "freshness_s": 10.0}}
    prev_key, cur_key = Key(1, old), Key(2, new)
    with running_daemon(tmp_path, cfg) as d:
        d.wait_state("ready", 30)
        # Our own beacons are signed with the current key only.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            s.bind(("", d.beacon_port))
            s.settimeout(2.0)
            own = s.recv(2048)
        assert bc.decode(own, cur_key).sender_id == 1
        with pytest.raises(bc.BeaconError):
            bc.decode(own, prev_key)

        p1 = bc.encode(beacon(50, 7, 1), prev_key)  # a vehicle not yet rotated: previous key
        p2 = bc.encode(beacon(51, 3, 1), cur_key)  # a rotated one
        d.inject([
            p1, p2,
            bc.encode(beacon(52, 1, 1), Key(3, secrets.token_bytes(32))),  # unknown key id
            bc.encode(beacon(53, 1, 1), Key(2, secrets.token_bytes(32))),  # forged: wrong secret
            bc.encode(beacon(54, 1, 1), None),  # unauthenticated
            p1,  # replayed at once
            bc.encode(beacon(51, 2, 99, age_s=5.0), cur_key),  # from before its restart (sent 5 s ago)
            bc.encode(beacon(55, 1, 1, age_s=60.0), cur_key),  # recorded a minute ago
            bc.encode(beacon(50, 8, 1), prev_key),  # 50 restarted: new epoch, seq from 1
        ])
        d.wait_for(lambda: [t for t in ticks(d.records()) if {50, 51} <= neighbour_ids(t)], 5, "50 and 51 known")
        # Both fall silent and expire (3 s); their high-water marks stay.
        d.wait_for(lambda: d.records() and not neighbour_ids(ticks(d.records())[-1]), 8, "50 and 51 expired")
        d.inject([p2, bc.encode(beacon(51, 3, 2), cur_key)])  # the replay is refused, the next seq is not
        d.wait_for(lambda: 51 in neighbour_ids(ticks(d.records())[-1]), 5, "51 back")
        d.signal(signal.SIGTERM)
        assert d.wait_exit(20) == 0
        recs = d.records()
        stop = d.stop_record()
    c = stop["counters"]
    assert c["rx_bad_unknown_key"] == 1
    assert c["rx_bad_tag"] == 1
    assert c["rx_bad_unauthenticated"] == 1
    assert c["rx_stale_seq"] == 2  # the immediate replay, and the replay after 51 expired
    assert c["rx_old_epoch"] == 1
    assert c["rx_too_old"] == 1
    assert c["table_accepted"] == 4  # 50 (previous key), 51, 50 after its restart, 51's next seq
    assert c["table_expired"] >= 2
    seen = set().union(*(neighbour_ids(t) for t in ticks(recs)))
    assert seen == {50, 51}  # nothing forged, unauthenticated, replayed or stale ever reached the controller


# --- the neighbour table's memory of forgotten senders (unit) --------------------------------

def _b(sender: int, epoch: int, seq: int) -> Beacon:
    return Beacon(sender, epoch, seq, 0, LAT, LON, ALT, (0.0, 0.0, 0.0))


def test_replay_marks_survive_expiry_and_eviction_and_a_restart_still_gets_in():
    from apfd.core.neighbors import NeighborTable, Verdict

    t = NeighborTable(1, timeout_s=3.0, max_senders=2, remember_s=100.0)
    assert t.offer(_b(5, 4, 10), 0.0) is Verdict.ACCEPTED
    assert t.expire(10.0) == [5] and t.remembered() == 1
    assert t.offer(_b(5, 4, 10), 11.0) is Verdict.STALE_SEQ  # replayed after it was forgotten
    assert t.offer(_b(5, 3, 99), 11.0) is Verdict.OLD_EPOCH
    assert 5 not in t
    assert t.offer(_b(5, 4, 11), 12.0) is Verdict.ACCEPTED  # the sender itself, later
    assert t.remembered() == 0
    # Evicted (table full, entry past the timeout) is remembered too.
    t.offer(_b(6, 1, 1), 12.5)
    assert t.offer(_b(7, 1, 1), 16.0) is Verdict.ACCEPTED  # evicts 5 (heard at 12.0)
    assert t.offer(_b(5, 4, 11), 16.1) is Verdict.STALE_SEQ
    assert t.offer(_b(5, 5, 1), 20.0) is Verdict.ACCEPTED  # restarted (new epoch): welcome


def test_replay_marks_are_bounded_in_number_and_time():
    from apfd.core.neighbors import NeighborTable, Verdict

    t = NeighborTable(1, timeout_s=1.0, max_senders=4096, remember_s=50.0, max_remembered=100)
    for sid in range(2, 1002):  # a thousand senders come and go
        t.offer(_b(sid, 1, 5), 0.0)
    t.expire(2.0)
    assert t.remembered() == 100  # the newest hundred marks, no more
    assert t.offer(_b(1001, 1, 5), 3.0) is Verdict.STALE_SEQ
    assert t.offer(_b(2, 1, 5), 3.0) is Verdict.ACCEPTED  # its mark was dropped first
    assert t.offer(_b(1000, 1, 5), 60.0) is Verdict.ACCEPTED  # older than remember_s: forgotten
    off = NeighborTable(1, timeout_s=1.0)  # remember_s=0: the old behaviour
    off.offer(_b(5, 1, 5), 0.0)
    off.expire(2.0)
    assert off.offer(_b(5, 1, 5), 3.0) is Verdict.ACCEPTED and off.remembered() == 0
