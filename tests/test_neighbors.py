"""Neighbour table: replay rejection by reason, own id, timeout, cap, freshness, snapshot."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from apfd.core.beacon import Beacon
from apfd.core.neighbors import COUNTER_NAMES, NeighborTable, Verdict

OWN = 1


def bcn(sender: int, seq: int, epoch: int = 0, timestamp_us: int = 0) -> Beacon:
    return Beacon(sender, epoch, seq, timestamp_us, 39.48, -0.34, 100.0, (1.0, 0.0, 0.0))


def counts(table: NeighborTable) -> dict[str, int]:
    return {k: v for k, v in table.counters.items() if v}


def test_counters_start_at_zero_with_every_name_and_are_read_only() -> None:
    table = NeighborTable(OWN)
    assert dict(table.counters) == dict.fromkeys(COUNTER_NAMES, 0)
    assert {"accepted", "expired", "own_id", "stale_seq", "old_epoch", "table_full", "too_old"} <= set(COUNTER_NAMES)
    with pytest.raises(TypeError):
        table.counters["accepted"] = 5  # type: ignore[index]


def test_first_beacon_is_accepted_and_kept_with_rx_time() -> None:
    table = NeighborTable(OWN)
    b = bcn(2, 10)
    assert table.offer(b, 5.0) is Verdict.ACCEPTED
    assert table.get(2) == (b, 5.0)
    assert 2 in table and len(table) == 1
    assert counts(table) == {"accepted": 1}


def test_own_id_is_ignored_and_counted() -> None:
    table = NeighborTable(OWN)
    assert table.offer(bcn(OWN, 1), 0.0) is Verdict.OWN_ID
    assert OWN not in table and len(table) == 0
    assert counts(table) == {"own_id": 1}


def test_no_own_id_accepts_every_sender() -> None:
    table = NeighborTable(None)
    assert table.offer(bcn(OWN, 1), 0.0) is Verdict.ACCEPTED


def test_repeated_and_older_seq_are_stale_newer_replaces() -> None:
    table = NeighborTable(OWN)
    table.offer(bcn(2, 10), 0.0)
    assert table.offer(bcn(2, 10), 0.1) is Verdict.STALE_SEQ  # duplicate
    assert table.offer(bcn(2, 9), 0.2) is Verdict.STALE_SEQ  # reordered / replayed
    assert table.get(2) == (bcn(2, 10), 0.0)  # rejected packets change nothing
    newer = bcn(2, 11)
    assert table.offer(newer, 0.3) is Verdict.ACCEPTED
    assert table.get(2) == (newer, 0.3)
    assert counts(table) == {"accepted": 2, "stale_seq": 2}


def test_sender_restart_with_higher_epoch_resets_the_seq_window() -> None:
    table = NeighborTable(OWN)
    table.offer(bcn(2, 5000, epoch=3), 0.0)
    assert table.offer(bcn(2, 0, epoch=4), 1.0) is Verdict.ACCEPTED  # restarted: seq from 0
    assert table.offer(bcn(2, 1, epoch=4), 1.1) is Verdict.ACCEPTED
    # Replays from before the restart, even with a higher seq, are refused.
    assert table.offer(bcn(2, 6000, epoch=3), 1.2) is Verdict.OLD_EPOCH
    assert table.offer(bcn(2, 1, epoch=4), 1.3) is Verdict.STALE_SEQ
    assert table.get(2)[0] == bcn(2, 1, epoch=4)
    assert counts(table) == {"accepted": 3, "old_epoch": 1, "stale_seq": 1}


def test_sender_is_forgotten_after_timeout() -> None:
    table = NeighborTable(OWN, timeout_s=3.0)
    table.offer(bcn(5, 1), 10.0)
    table.offer(bcn(2, 1), 11.0)
    table.offer(bcn(9, 1), 10.5)
    assert table.expire(13.0) == []  # exactly at the timeout: still held
    assert table.expire(13.6) == [5, 9]  # ascending ids
    assert list(table.snapshot(13.6)) == [(bcn(2, 1), pytest.approx(2.6))]
    assert table.expire(14.01) == [2]
    assert len(table) == 0 and table.counters["expired"] == 3
    # Forgotten means forgotten: its sequence window went with it.
    assert table.offer(bcn(5, 1), 20.0) is Verdict.ACCEPTED


def test_a_sender_that_keeps_beaconing_is_not_expired() -> None:
    table = NeighborTable(OWN, timeout_s=1.0)
    for i in range(50):
        table.offer(bcn(2, i), i * 0.2)
        assert table.expire(i * 0.2) == []
    assert table.counters["expired"] == 0


def test_cap_rejects_new_senders_while_known_ones_update() -> None:
    table = NeighborTable(OWN, timeout_s=3.0, max_senders=3)
    for sid in (2, 3, 4):
        assert table.offer(bcn(sid, 1), 0.0) is Verdict.ACCEPTED
    assert table.offer(bcn(5, 1), 0.1) is Verdict.TABLE_FULL
    assert table.offer(bcn(6, 1), 0.1) is Verdict.TABLE_FULL
    assert 5 not in table and len(table) == 3
    assert table.offer(bcn(3, 2), 0.2) is Verdict.ACCEPTED  # known sender still updates
    assert counts(table) == {"accepted": 4, "table_full": 2}


def test_full_table_evicts_only_an_entry_past_the_timeout() -> None:
    table = NeighborTable(OWN, timeout_s=3.0, max_senders=3)
    table.offer(bcn(2, 1), 0.0)  # will go stale
    table.offer(bcn(3, 1), 2.0)
    table.offer(bcn(4, 1), 2.5)
    assert table.offer(bcn(7, 1), 3.0) is Verdict.TABLE_FULL  # 2 is 3.0 s old: not past the timeout
    assert table.offer(bcn(7, 1), 3.5) is Verdict.ACCEPTED  # 2 is 3.5 s old: evicted
    assert sorted(b.sender_id for b, _ in table.snapshot(3.5)) == [3, 4, 7]
    assert table.counters["evicted"] == 1 and table.counters["table_full"] == 1
    assert table.counters["expired"] == 0  # eviction is counted apart from expire()


def test_eviction_picks_the_least_recently_heard_entry() -> None:
    table = NeighborTable(OWN, timeout_s=3.0, max_senders=3)
    table.offer(bcn(2, 1), 0.0)
    table.offer(bcn(3, 1), 1.0)
    table.offer(bcn(4, 1), 2.0)
    table.offer(bcn(2, 2), 2.5)  # 2 refreshed: 3 is now the least recently heard
    assert table.offer(bcn(9, 1), 4.5) is Verdict.ACCEPTED  # 3 is 3.5 s old
    assert sorted(b.sender_id for b, _ in table.snapshot(4.5)) == [2, 4, 9]


def test_freshness_window_rejects_old_timestamps_only_when_configured() -> None:
    off = NeighborTable(OWN)
    assert off.offer(bcn(2, 1, timestamp_us=0), 0.0, rx_clock_us=10**12) is Verdict.ACCEPTED

    table = NeighborTable(OWN, max_age_s=1.0)
    now_us = 1_000_000_000
    assert table.offer(bcn(2, 1, timestamp_us=now_us - 1_000_000), 0.0, rx_clock_us=now_us) is Verdict.ACCEPTED
    assert table.offer(bcn(2, 2, timestamp_us=now_us - 1_000_001), 0.0, rx_clock_us=now_us) is Verdict.TOO_OLD
    # A sender clock ahead of ours is not "old": replay protection is the sequence's job.
    assert table.offer(bcn(2, 3, timestamp_us=now_us + 5_000_000), 0.0, rx_clock_us=now_us) is Verdict.ACCEPTED
    assert counts(table) == {"accepted": 2, "too_old": 1}
    with pytest.raises(ValueError):
        table.offer(bcn(2, 4), 0.0)


def test_snapshot_is_sorted_by_id_with_ages() -> None:
    table = NeighborTable(OWN)
    table.offer(bcn(30, 1), 1.0)
    table.offer(bcn(4, 1), 2.0)
    table.offer(bcn(17, 1), 1.5)
    snap = table.snapshot(2.5)
    assert [b.sender_id for b, _ in snap] == [4, 17, 30]
    assert [age for _, age in snap] == [pytest.approx(0.5), pytest.approx(1.0), pytest.approx(1.5)]
    assert all(age == 0.0 for _, age in table.snapshot(0.0))  # never negative
    assert isinstance(snap, tuple)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"own_id": -1},
        {"own_id": 70000},
        {"own_id": 1, "timeout_s": 0},
        {"own_id": 1, "timeout_s": float("nan")},
        {"own_id": 1, "max_senders": 0},
        {"own_id": 1, "max_age_s": -1.0},
    ],
    ids=str,
)
def test_bad_construction_is_a_clear_error(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        NeighborTable(**kwargs)


# One operation: (sender, epoch, seq, time step) or an expire call (sender None).
ops = st.lists(
    st.tuples(
        st.one_of(st.none(), st.integers(0, 7)),
        st.integers(0, 3),
        st.integers(0, 20),
        st.floats(0, 2.0, allow_nan=False),
    ),
    max_size=200,
)


@given(ops)
def test_invariants_under_random_traffic(operations: list) -> None:
    table = NeighborTable(OWN, timeout_s=3.0, max_senders=4)
    now = 0.0
    offers = 0
    new_entries = 0
    expired_ids = 0
    for sender, epoch, seq, dt in operations:
        now += dt
        if sender is None:
            expired_ids += len(table.expire(now))
            continue
        before = table.get(sender)
        verdict = table.offer(bcn(sender, seq, epoch), now)
        offers += 1
        after = table.get(sender)
        if verdict is Verdict.ACCEPTED:
            assert after == (bcn(sender, seq, epoch), now)
            if before is not None:
                assert (epoch, seq) > (before[0].epoch, before[0].seq)
            else:
                new_entries += 1
        else:
            assert after == before  # a rejection never changes the entry
        assert len(table) <= 4
        assert OWN not in table
    c = table.counters
    assert sum(c[v.value] for v in Verdict) == offers
    assert c["expired"] == expired_ids
    assert new_entries - c["expired"] - c["evicted"] == len(table) == len(table.snapshot(now))
