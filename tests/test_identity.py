"""Identity (issue 12 §2): our own id from another sender, two streams under one id, and a
forged epoch jump, through the receive path the daemon runs, and one real daemon that
refuses to take off while another vehicle beacons with its id."""

from __future__ import annotations

import threading
import time

import pytest

from apfd.core import beacon as bc
from apfd.core.beacon import Beacon, Key, Keyring, Status
from apfd.core.neighbors import NeighborTable
from apfd.core.receive import OWN_ECHOES, BeaconReceiver

KEY = Keyring(Key(1, b"k" * 32))
OWN = 1


def packet(sender: int, epoch: int, seq: int, t_s: float, key=KEY) -> bytes:
    b = Beacon(sender, epoch, seq, int(t_s * 1e6), 39.48, -0.34, 60.0, (1.0, 0.0, 0.0), Status.IN_AIR, 2.0)
    return bc.encode(b, key)


def receiver(reports: list | None = None, remember_s: float = 30.0) -> BeaconReceiver:
    table = NeighborTable(OWN, timeout_s=3.0, max_senders=16, remember_s=remember_s)
    report = (lambda reason, total, size: reports.append((reason, total))) if reports is not None else None
    return BeaconReceiver(KEY, table, report, own_echoes=OWN_ECHOES)


def test_our_own_echo_is_quiet_but_another_sender_with_our_id_is_a_counted_reported_conflict():
    reports: list = []
    rx = receiver(reports)
    mine = packet(OWN, 4, 10, 100.0)
    rx.note_sent(mine)
    assert rx.handle(mine, 0.0) == "own_id" and reports == []  # our broadcast looping back
    assert not rx.id_conflict(0.0, 3.0)
    # Another vehicle configured with id 1 (its own epoch and sequence).
    assert rx.handle(packet(OWN, 9, 3, 100.1), 0.1) == "id_conflict"
    # Same epoch and sequence as one of ours, other content: not an echo either.
    assert rx.handle(packet(OWN, 4, 10, 100.2), 0.2) == "id_conflict"
    assert rx.counters["id_conflict"] == 2 and reports[0] == ("id_conflict", 1)
    assert rx.id_conflict(3.0, 3.0) and rx.id_conflict_beacon.epoch == 4
    assert not rx.id_conflict(3.3, 3.0)  # gone quiet for the neighbour timeout: cleared


def test_two_live_streams_under_one_id_are_a_conflict_not_replays():
    rx = receiver()
    verdicts = []
    for i in range(20):  # vehicle A (epoch 5) and vehicle B (epoch 7) both id 3, 5 Hz each
        t = 10.0 + 0.2 * i
        verdicts.append(rx.handle(packet(3, 5, 100 + i, t), t))
        verdicts.append(rx.handle(packet(3, 7, 1 + i, t + 0.1), t + 0.1))
    assert verdicts.count("stream_conflict") >= 18
    assert "stale_seq" not in verdicts and "old_epoch" not in verdicts
    assert rx.table.conflicts(14.0) == (3,)
    assert rx.table.counters["stream_conflict"] == rx.counters["stream_conflict"] >= 18
    # A replay (an older beacon again) is still a replay.
    assert rx.handle(packet(3, 5, 101, 10.2), 14.1) == "old_epoch"
    assert rx.handle(packet(3, 7, 2, 10.3), 14.1) == "stale_seq"


@pytest.mark.parametrize("expire_each_tick", [False, True], ids=["held", "expired_and_remembered"])
def test_a_forged_epoch_jump_locks_the_sender_out_for_at_most_the_neighbour_timeout(expire_each_tick):
    rx = receiver(remember_s=3600.0)
    t0 = 100.0
    assert rx.handle(packet(3, 5, 1, t0), t0) == "accepted"
    # A key holder sends one beacon for sender 3 with the largest epoch.
    assert rx.handle(packet(3, 65535, 1, t0 + 0.05), t0 + 0.05) == "accepted"
    locked_out = []
    for i in range(1, 60):  # the real sender goes on at 5 Hz for 12 s
        t = t0 + 0.2 * i
        if expire_each_tick:
            rx.table.expire(t)
        if rx.handle(packet(3, 5, 1 + i, t), t) != "accepted":
            locked_out.append(t)
    assert locked_out, "the forged beacon had no effect at all?"
    assert max(locked_out) - (t0 + 0.05) <= rx.table.timeout_s + 0.2  # one beacon period
    beacon, _ = rx.table.get(3)
    assert beacon.epoch == 5 and rx.table.counters["taken_over"] == 1
    # Replaying the forged beacon afterwards is a replay of an older beacon? No: it claims a
    # newer epoch, which a restart legitimately does; it costs at most another timeout.


@pytest.mark.slow
def test_daemon_refuses_takeoff_while_another_vehicle_beacons_with_its_id(tmp_path):
    from daemon_harness import running_daemon
    from gcs_listener import Gcs
    from notify_listener import NotifyListener

    stop = threading.Event()
    sent = []

    def impostor(d) -> None:
        seq = 0
        while not stop.is_set():
            seq += 1
            now_us = time.time_ns() // 1000
            b = Beacon(1, 999, seq, now_us, 39.48, -0.34, 60.0, (0.0, 0.0, 0.0), Status.LANDED, 2.0)
            # and two vehicles both configured as id 5 (epochs 3 and 9), sending alternately
            twins = [Beacon(5, epoch, seq, now_us + k * 1000, 39.4817, -0.3462, 60.0, (0.0, 0.0, 0.0),
                            Status.LANDED, 2.0) for k, epoch in enumerate((3, 9))]
            d.inject([bc.encode(x, None) for x in (b, *twins)])
            sent.append(seq)
            time.sleep(0.2)

    with NotifyListener(str(tmp_path / "notify.sock")) as listener:
        with running_daemon(tmp_path, env=listener.env(), ap_args=["--gcs-port", "0"]) as d:
            gcs = Gcs(d.ap.ready["gcs_port"])
            t = threading.Thread(target=impostor, args=(d,), daemon=True)
            t.start()
            try:
                statuses: list[str] = []
                deadline = time.monotonic() + 25
                while time.monotonic() < deadline and not any("ID CONFLICT" in s and "as id 5" in s for s in statuses):
                    m = listener.receive(0.2)
                    if m is not None and "STATUS" in m.fields:
                        statuses.append(m.fields["STATUS"])
                assert any("ID CONFLICT: another vehicle beacons as id 1" in s for s in statuses), statuses
                assert any("two vehicles beacon as id 5" in s for s in statuses), statuses
                time.sleep(6.0)  # long past the fake autopilot's EKF delay: it would have taken off
                status = d.ap.ctl.status()
                assert not status["armed"] and status["landed"], status  # never armed: no takeoff
                assert "avoiding" not in d.states()
                # and the pilot's ground station is told, once per conflicting id
                gcs.wait_text("apfd: beacon id 1 used by two senders", 10)
                gcs.wait_text("apfd: beacon id 5 used by two senders", 10)
            finally:
                stop.set()
                t.join(5)
                gcs.close()
            d.wait_state("avoiding", timeout_s=60)  # the conflict gone, the mission flies
            assert '"event": "id_conflict"' in d.output() and '"event": "stream_conflict"' in d.output()
