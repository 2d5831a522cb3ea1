"""The fast engine: deterministic for a seed, the daemon's flight sequence, faults applied,
and the spatial cutoff changes nothing. Short legs keep every test well under a second or two."""

import math

import pytest

from apfd.sim import fast, metrics, scenario
from apfd.sim.model import DEFAULT_PARAMS

TRACK_FIELDS = ("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "airborne", "wp_reached")


def scen(vehicles, **top):
    return scenario.from_dict({"apf": {"preset": "paper"}, **top, "vehicles": vehicles})


def leg(vid, n0, e0, n1, e1, **kw):
    return {"id": vid, "start": {"north": n0, "east": e0}, "waypoints": [{"north": n1, "east": e1}], **kw}


HEAD_ON = [leg(0, 0, 0, 150, 0), leg(1, 150, 1, 0, 1)]
FAULTS = {"gps_error_m": 5, "beacon_loss": 0.3, "beacon_delay_s": 0.3, "beacon_duplicate": 0.2, "beacon_reorder": 0.2}


def tracks_equal(a, b):
    assert a.tracks.keys() == b.tracks.keys()
    for vid in a.tracks:
        ta, tb = a.tracks[vid], b.tracks[vid]
        for f in TRACK_FIELDS:
            assert list(getattr(ta, f)) == list(getattr(tb, f)), f"vehicle {vid}: {f} differs"
        assert ta.t_landed_s == tb.t_landed_s


def test_same_seed_same_tracks_bit_for_bit():
    s = scen(HEAD_ON, faults=FAULTS)
    a, b = fast.run(s, seed=7), fast.run(s, seed=7)
    tracks_equal(a, b)
    assert a.counters == b.counters


def test_another_seed_gives_another_run():
    s = scen(HEAD_ON, faults=FAULTS)
    a, b = fast.run(s, seed=1), fast.run(s, seed=2)
    assert list(a.tracks[0].east_m) != list(b.tracks[0].east_m)


def test_single_vehicle_reference_completes_in_a_sane_time():
    length_m, alt_m = 100.0, 10.0
    r = fast.run(scen([leg(0, 0, 0, length_m, 0)], altitude_m=alt_m), seed=0)
    tr = r.tracks[0]
    assert tr.completed and tr.landed
    # Cruise at 10 m/s at best, and LAND descends the whole 10 m at LAND_SPEED (0.5 m/s):
    lower = length_m / 10.0 + alt_m / DEFAULT_PARAMS.LAND_SPEED_M_S
    # eq. 1 halves the speed inside d0 and creeps inside ds (a few tens of seconds at most)
    assert lower < tr.total_time_s < lower + 40.0
    # it ended on the ground at its waypoint, disarmed, after reaching it
    assert tr.airborne[-1] == 0 and tr.wp_reached[-1] == 1
    assert math.hypot(tr.north_m[-1] - length_m, tr.east_m[-1]) < 1.5
    assert abs(tr.down_m[0] + alt_m) < 0.2  # t = 0: airborne at the mission altitude
    assert tr.t_s[0] == 0.0


def test_mission_done_then_land_then_disarm():
    r = fast.run(scen([leg(0, 0, 0, 60, 0)]), seed=0)
    tr = r.tracks[0]
    i_arrived = list(tr.wp_reached).index(1)
    t_arrived = tr.t_s[i_arrived]
    # LAND from 10 m at 0.5 m/s takes about 20 s after the waypoint
    assert 18.0 < tr.t_landed_s - t_arrived < 25.0
    descending = [tr.vd_m_s[i] for i in range(i_arrived + 5, len(tr) - 5)]
    assert max(descending) == pytest.approx(DEFAULT_PARAMS.LAND_SPEED_M_S, abs=0.05)


def test_avoid_false_vehicle_flies_as_if_alone():
    # Vehicle 1 ignores vehicle 0: its track is the one it flies in the reference run.
    s = scen([leg(0, 0, 0, 150, 0), leg(1, 150, 1, 0, 1, avoid=False)])
    run, ref = fast.run(s, 3), fast.run(s.reference(), 3)
    for f in TRACK_FIELDS:
        assert list(getattr(run.tracks[1], f)) == list(getattr(ref.tracks[1], f))
    assert list(run.tracks[0].east_m) != list(ref.tracks[0].east_m)  # while vehicle 0 does avoid


def test_hovering_vehicle_holds_its_position_and_the_run_ends_without_it():
    s = scen([leg(0, 0, 40, 120, 40), {"id": 1, "start": {"north": 60, "east": 0}, "hover": True}])
    r = fast.run(s, 0)
    h = r.tracks[1]
    assert h.t_landed_s is None and not h.completed
    assert max(abs(x - 60.0) for x in h.north_m) < 0.05 and max(abs(x) for x in h.east_m) < 0.05
    assert r.tracks[0].completed
    assert r.sim_time_s == pytest.approx(r.tracks[0].t_landed_s, abs=0.02)


def test_beacon_faults_are_applied():
    clean = fast.run(scen(HEAD_ON), 0)
    lossy = fast.run(scen(HEAD_ON, faults={"beacon_loss": 0.5}), 0)
    assert clean.counters["lost"] == 0 and clean.counters["deliveries"] > 0
    sent_pairs = lossy.counters["deliveries"] + lossy.counters["lost"]
    assert 0.4 < lossy.counters["lost"] / sent_pairs < 0.6
    dup = fast.run(scen(HEAD_ON, faults={"beacon_duplicate": 1.0}), 0)
    # every duplicate reaches the neighbour table, which drops it as a repeated sequence number
    assert dup.counters["table_stale_seq"] == dup.counters["duplicated"] > 0


def test_beacon_delay_shows_in_neighbour_ages():
    from apfd.core import tick
    ages = []
    real_step = tick.step

    def spy(inp, plan, params, own_id):
        ages.extend(n.age_s for n in inp.neighbors)
        return real_step(inp, plan, params, own_id)

    fast.tick.step = spy
    try:
        fast.run(scen(HEAD_ON, faults={"beacon_delay_s": 0.3}), 0)
    finally:
        fast.tick.step = real_step
    assert ages
    # ages are measured from local receipt (as the daemon does): below one beacon period
    # plus a tick, whatever the delay; the delay itself is in the positions, not the ages
    assert max(ages) <= 0.2 + 0.1 + 1e-9


def test_gps_error_moves_what_the_vehicle_believes_not_the_truth_metrics():
    s = scen([leg(0, 0, 0, 100, 0)], faults={"gps_error_m": 5})
    tr = fast.run(s, 4).tracks[0]
    # the vehicle flies to where its GPS says the waypoint is: the truth ends within 5 m + 1 m
    final_err = math.hypot(tr.north_m[-1] - 100.0, tr.east_m[-1])
    assert final_err < 6.5
    assert tr.completed


@pytest.mark.parametrize("preset", ["paper", "safe"])
def test_cutoff_changes_nothing(preset):
    s = scenario.from_dict({"apf": {"preset": preset}, "circle": {"n": 6, "radius_m": 70, "min_spacing_m": 0},
                            "faults": FAULTS})
    a = fast.run(s, 5, max_time_s=60)
    b = fast.run(s, 5, max_time_s=60, cutoff=False)
    assert a.info["cutoff"] and not b.info["cutoff"]
    tracks_equal(a, b)
    assert b.counters["neighbors_passed"] >= a.counters["neighbors_passed"]


def test_time_limit_stops_the_run_and_metrics_flag_the_deadlock():
    s = scen([leg(0, 0, 0, 300, 0)])
    ref = fast.run(s.reference(), 0)
    short = fast.run(s, 0, max_time_s=10.0)
    assert short.info["timed_out"] and short.tracks[0].t_landed_s is None
    rep = metrics.evaluate(short, ref)
    assert rep.vehicles[0].deadlock is True and rep.deadlock
    assert rep.vehicles[0].completed is False


def test_loss_of_separation_is_flagged_on_a_collision_course():
    # Both ignore each other on one exact line: they fly through each other.
    s = scen([leg(0, 0, 0, 150, 0, avoid=False), leg(1, 150, 0, 0, 0, avoid=False)])
    rep = metrics.evaluate(fast.run(s, 0), None, s.separation_m)
    assert rep.loss_of_separation and rep.min_separation_m < 1.0
    # Parallel legs 40 m apart: closest approach is the offset, never a loss.
    s2 = scen([leg(0, 0, 0, 150, 0, avoid=False), leg(1, 150, 40, 0, 40, avoid=False)])
    rep2 = metrics.evaluate(fast.run(s2, 0), None, s2.separation_m)
    assert not rep2.loss_of_separation and rep2.min_separation_m == pytest.approx(40.0, abs=0.2)
