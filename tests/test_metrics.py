"""Metrics on hand-built tracks: times, excess, completion, deadlock, and distances that are
exact between samples, 3-D, and only counted while both vehicles are in the air."""

import math

import pytest

from apfd.sim import metrics
from apfd.sim.tracks import RunResult, Track, track_from_truth


def straight(vid, p0, p1, t0, t1, rate_hz=10, down=-10.0, landed_at=None, wp=1, airborne=True, n_wp=1):
    """A track moving at constant velocity from p0 to p1 (north, east) between t0 and t1."""
    tr = Track(vid, tuple(p0), tuple([tuple(p1)] * n_wp))
    n = int(round((t1 - t0) * rate_hz))
    vn, ve = (p1[0] - p0[0]) / (t1 - t0), (p1[1] - p0[1]) / (t1 - t0)
    for i in range(n + 1):
        t = t0 + i / rate_hz
        f = i / n
        tr.append(t, p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]), down, vn, ve, 0.0,
                  airborne, wp if i == n else 0)
    tr.t_landed_s = landed_at
    return tr


def result(*tracks, engine="fast"):
    return RunResult("hand", engine, 0, {t.vehicle_id: t for t in tracks}, 10.0, 1.0)


def test_closest_approach_between_samples_is_found():
    # Opposite directions on parallel lines 3 m apart, sampled at 1 Hz: at the samples they are
    # never closer than sqrt(10^2 + 3^2); they pass abeam at t = 4.5 s, between two samples.
    a = straight(0, (-45, 0), (45, 0), 0.0, 9.0, rate_hz=1)
    b = straight(1, (45, 3), (-45, 3), 0.0, 9.0, rate_hz=1)
    rs = metrics.resample({0: a, 1: b}, rate_hz=1)
    best, other, t_best, _ = metrics.min_distances(rs)
    assert best[0] == pytest.approx(3.0, abs=1e-9) and best[1] == pytest.approx(3.0, abs=1e-9)
    assert list(other) == [1, 0]
    assert t_best[0] == pytest.approx(4.0)  # the interval [4, 5] s holds the closest approach


def test_distance_is_three_dimensional():
    a = straight(0, (0, 0), (0, 0.001), 0.0, 5.0, down=-10.0)
    b = straight(1, (0, 0), (0, 0.001), 0.0, 5.0, down=-14.0)  # straight above, 4 m higher
    rep = metrics.evaluate(result(a, b), None)
    assert rep.min_separation_m == pytest.approx(4.0, abs=1e-6)
    assert rep.loss_of_separation  # 4 m < 15 m


def test_vehicles_on_the_ground_do_not_count():
    flying = straight(0, (-20, 0), (20, 0), 0.0, 4.0)
    parked = straight(1, (0, 0), (0, 0), 0.0, 4.0, down=0.0, airborne=False)
    far = straight(2, (0, 100), (0, 100), 0.0, 4.0)
    rep = metrics.evaluate(result(flying, parked, far), None)
    by_id = {v.id: v for v in rep.vehicles}
    assert by_id[0].min_distance_m == pytest.approx(100.0) and by_id[0].closest_id == 2
    assert by_id[1].min_distance_m is None  # never airborne with anyone
    assert not rep.loss_of_separation


def test_times_excess_completion_and_deadlock():
    run = result(straight(0, (0, 0), (100, 0), 0.0, 30.0, landed_at=42.0),
                 straight(1, (0, 50), (100, 50), 0.0, 30.0, landed_at=95.0),
                 straight(2, (0, 90), (100, 90), 0.0, 30.0, landed_at=None))
    ref = result(straight(0, (0, 0), (100, 0), 0.0, 30.0, landed_at=40.0),
                 straight(1, (0, 50), (100, 50), 0.0, 30.0, landed_at=30.0),
                 straight(2, (0, 90), (100, 90), 0.0, 30.0, landed_at=31.0))
    rep = metrics.evaluate(run, ref)
    v0, v1, v2 = rep.vehicles
    assert (v0.total_time_s, v0.reference_time_s, v0.excess_time_s) == (42.0, 40.0, 2.0)
    assert v0.completed and v0.deadlock is False
    assert v1.deadlock is True  # 95 s > 3 x 30 s, although it did land
    assert v2.total_time_s is None and v2.completed is False and v2.deadlock is True
    assert rep.deadlock
    assert rep.min_separation_m == pytest.approx(40.0)


def test_completed_needs_every_waypoint():
    tr = straight(0, (0, 0), (10, 0), 0.0, 5.0, landed_at=9.0, wp=1, n_wp=2)  # 1 of 2 reached
    rep = metrics.evaluate(result(tr), None)
    assert rep.vehicles[0].completed is False and rep.vehicles[0].total_time_s == 9.0


def test_tracks_on_different_clocks_are_resampled():
    # A stack-like track at 50 Hz with an odd start, against a 10 Hz one: same geometry
    # as the between-samples test, the answer must not depend on the sampling.
    a = straight(0, (-45, 0), (45, 0), 0.013, 9.013, rate_hz=50)
    b = straight(1, (45, 3), (-45, 3), 0.0, 9.0, rate_hz=10)
    rep = metrics.evaluate(result(a, b, engine="stack"), None)
    assert rep.min_separation_m == pytest.approx(3.0, abs=0.01)


def test_json_has_the_issue_shape():
    run = result(straight(0, (0, 0), (100, 0), 0.0, 30.0, landed_at=42.0),
                 straight(1, (0, 20), (100, 20), 0.0, 30.0, landed_at=41.0))
    ref = result(straight(0, (0, 0), (100, 0), 0.0, 30.0, landed_at=40.0),
                 straight(1, (0, 20), (100, 20), 0.0, 30.0, landed_at=40.0))
    out = metrics.evaluate(run, ref, 15.0, {"time_to_react": 15.0}).to_json()
    for key in ("scenario", "engine", "seed", "params", "vehicles", "min_separation_m", "loss_of_separation"):
        assert key in out
    for v in out["vehicles"]:
        for key in ("id", "total_time_s", "reference_time_s", "excess_time_s", "min_distance_m", "completed"):
            assert key in v
    assert out["vehicles"][1]["excess_time_s"] == 1.0
    assert out["params"] == {"time_to_react": 15.0}
    assert out["loss_of_separation"] is False and out["min_separation_m"] == 20.0


def test_table_says_loss_of_separation():
    a = straight(0, (-45, 0), (45, 0), 0.0, 9.0)
    b = straight(1, (45, 3), (-45, 3), 0.0, 9.0)
    text = metrics.format_table(metrics.evaluate(result(a, b), None))
    assert "LOSS OF SEPARATION" in text and "3.00" in text


def test_track_from_truth_records():
    t0 = 1_700_000_000.0
    recs = [{"t_s": t0 - 1.0, "north_m": 0, "east_m": 0, "down_m": -10, "armed": True, "landed": False}]
    for i in range(11):
        recs.append({"t_s": t0 + i, "north_m": 10.0 * i, "east_m": 0.0, "down_m": -10.0, "vn_m_s": 10.0, "ve_m_s": 0.0,
                     "vd_m_s": 0.0, "armed": True, "landed": False})
    recs.append({"t_s": t0 + 30.0, "north_m": 100.0, "east_m": 0.0, "down_m": 0.0, "armed": False, "landed": True})
    tr = track_from_truth(3, recs, t0, (0.0, 0.0), [(100.0, 0.0)], progress_events=[(t0 + 9.5, 1)])
    assert tr.t_s[0] == 0.0 and len(tr) == 12  # the sample before the start is dropped
    assert tr.t_landed_s == 30.0 and tr.total_time_s == 30.0
    assert list(tr.wp_reached)[9:] == [0, 1, 1] and tr.completed
    assert tr.airborne[-1] == 0 and tr.airborne[0] == 1
    assert math.isclose(tr.north_m[5], 50.0)
