"""The scenario format's per-vehicle altitude, start altitude and start delay (issue 15 §1):
validated with the key named, and flown by the fast engine as written."""

import numpy as np
import pytest

from apfd.config import ConfigError
from apfd.sim import fast, metrics, scenario


def leg(vid, n0, e0, n1, e1, **kw):
    return {"id": vid, "start": {"north": n0, "east": e0}, "waypoints": [{"north": n1, "east": e1}], **kw}


def scen(vehicles, **top):
    return scenario.from_dict({"apf": {"preset": "paper"}, **top, "vehicles": vehicles})


def test_fields_load_and_default():
    s = scen([leg(0, 0, 0, 100, 0), leg(1, 0, 50, 100, 50, altitude_m=25, start_altitude_m=40, start_delay_s=3)],
             altitude_m=12)
    v0, v1 = s.vehicles
    assert (v0.altitude_m, v0.start_altitude_m, v0.start_delay_s) == (None, None, 0.0)
    assert (s.altitude_for(v0), s.start_altitude_for(v0)) == (12.0, 12.0)
    assert (s.altitude_for(v1), s.start_altitude_for(v1), v1.start_delay_s) == (25.0, 40.0, 3.0)


@pytest.mark.parametrize("key,value", [("altitude_m", 0), ("altitude_m", 900), ("start_altitude_m", -5),
                                       ("start_delay_s", -1), ("start_delay_s", "soon"), ("altitude_m", True)])
def test_bad_values_name_the_key(key, value):
    with pytest.raises(ConfigError) as exc:
        scen([leg(0, 0, 0, 100, 0, **{key: value})])
    assert any(f"vehicles[0].{key}" in p and "expected" in p for p in exc.value.problems)


def test_engine_flies_the_vehicle_altitudes():
    s = scen([leg(0, 0, 0, 120, 0, altitude_m=30, start_altitude_m=10), leg(1, 0, 300, 120, 300, altitude_m=15)])
    r = fast.run(s, seed=1)
    t0, t1 = r.tracks[0], r.tracks[1]
    assert t0.down_m[0] == pytest.approx(-10.0, abs=0.2)  # airborne at its start altitude at t = 0
    assert min(t0.down_m) == pytest.approx(-30.0, abs=1.5)  # climbed to its mission altitude on the way
    assert min(t1.down_m) == pytest.approx(-15.0, abs=0.5)


def test_start_delay_holds_then_flies_and_times_count_from_its_start():
    base = [leg(0, 0, 0, 120, 0), leg(1, 0, 300, 120, 300)]
    delayed = [leg(0, 0, 0, 120, 0), leg(1, 0, 300, 120, 300, start_delay_s=8)]
    a, b = fast.run(scen(base), seed=2), fast.run(scen(delayed), seed=2)
    tb = b.tracks[1]
    t = np.frombuffer(tb.t_s, dtype=np.float64)
    north = np.frombuffer(tb.north_m, dtype=np.float64)
    assert np.all(np.abs(north[t < 7.9]) < 0.1)  # hovers at its start until 8 s
    assert north[-1] > 100
    assert tb.t_start_s == 8.0
    # The same leg: about the same flight time, counted from its own start.
    assert tb.total_time_s == pytest.approx(a.tracks[1].total_time_s, abs=1.0)
    rep = metrics.evaluate(b, b, 15.0)
    assert not any(v.deadlock for v in rep.vehicles)


def test_vertical_separation_counts_in_the_3d_distance():
    # Head-on at the same point but 30 m apart in altitude, nobody avoiding: no loss of separation.
    vs = [leg(0, 0, 0, 200, 0, avoid=False, altitude_m=10), leg(1, 200, 0, 0, 0, avoid=False, altitude_m=40)]
    rep = metrics.evaluate(fast.run(scen(vs), seed=0), None, 15.0)
    assert rep.min_separation_m == pytest.approx(30.0, abs=1.0)
    assert not rep.loss_of_separation


def test_stack_engine_refuses_what_it_cannot_fly():
    from apfd.sim import stack
    with pytest.raises(ConfigError, match="start_delay_s"):
        stack.plan_from_scenario(scen([leg(0, 0, 0, 100, 0, start_delay_s=2)]))
