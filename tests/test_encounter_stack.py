"""Two real daemons on a short encounter: they hear each other, repulsion shows, both land.

Real apfd processes, real MAVSDK, fake ArduCopters, beacons over loopback broadcast (with
the demo's authentication: a fresh key per run). The geometry (head-on, legs 10 m apart)
is one where the paper's method keeps them well over 15 m apart (about 34 m in the fast
engine), so the assertion tests the stack, not the method's known weakness.
"""

import pytest

from apfd.shell import flightlog
from apfd.sim import metrics, scenario, stack

SCENARIO = {
    "name": "short_encounter",
    "altitude_m": 10,
    "apf": {"preset": "paper", "time_to_react": 15},
    "vehicles": [
        {"id": 0, "start": {"north": 0, "east": 0}, "waypoints": [{"north": 200, "east": 0}]},
        {"id": 1, "start": {"north": 200, "east": 10}, "waypoints": [{"north": 0, "east": 10}]},
    ],
}


@pytest.mark.slow
def test_two_daemons_see_each_other_repel_and_land(tmp_path):
    scen = scenario.from_dict(SCENARIO)
    result = stack.run_scenario(scen, seed=0, out_dir=tmp_path, with_reference=False, start_delay_s=25)
    assert result.info["failed_daemons"] == {}, result.info
    report = metrics.evaluate(result, None, 15.0)
    assert all(t.completed for t in result.tracks.values()), [t.t_landed_s for t in result.tracks.values()]
    assert report.min_separation_m > 15.0
    for vid in (0, 1):
        logs = flightlog.log_files(tmp_path / "avoid" / f"flightlogs-{vid}")
        ticks = [r for p in logs for r in flightlog.read(p) if r["kind"] == "tick" and r["state"] == "avoiding"]
        heard = [t for t in ticks if any(n["sender_id"] == 1 - vid for n in t["neighbors"])]
        repelled = [t for t in ticks if any(n["gated_in"] and abs(n["repulsion"][0]) > 0.5
                                            for n in t["out"]["diag"]["neighbors"])]
        assert len(heard) > 0.8 * len(ticks)  # the other's beacons arrive (authenticated)
        assert len(repelled) > 20  # and push: eq. 3 in the commands actually sent
        assert all(t["sent"] for t in repelled)
