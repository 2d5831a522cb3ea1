"""In-flight faults on the full stack, all at once: 30 % beacon loss, 300 ms delay, 20 %
duplicated, 20 % reordered, 5 m GPS error, clocks 4 s apart (±2 s), with the `safe` preset
and the freshness window on. One real-time run per geometry (head-on, crossing), short legs.
"""

from __future__ import annotations

import pytest
from daemon_harness import report_metric

from fakeap_fixtures import REPO
from apfd.shell import flightlog
from apfd.sim import metrics, scenario, stack

FAULTS = ("faults.beacon_loss=0.3", "faults.beacon_delay_s=0.3", "faults.beacon_duplicate=0.2",
          "faults.beacon_reorder=0.2", "faults.gps_error_m=5", "faults.clock_offset_s=2", "apf.preset=safe")
GEOMETRIES = {
    # configs/scenarios/head_on.yaml (scenario A, 1 m lateral offset) with 200 m legs.
    "head_on": ("configs/scenarios/head_on.yaml",
                ("vehicles.0.waypoints.0.north=200", "vehicles.1.start.north=200")),
    # configs/scenarios/suite/crossing_090.yaml with both 120 m from the crossing point.
    "crossing": ("configs/scenarios/suite/crossing_090.yaml",
                 ("vehicles.0.start.north=-120", "vehicles.0.waypoints.0.north=120",
                  "vehicles.1.start.east=-120", "vehicles.1.waypoints.0.east=120")),
}
# Replay protection's freshness window on: the ±2 s clock offsets must stay inside it.
BASE = {"beacon": {"freshness_s": 10.0}}


@pytest.mark.slow
@pytest.mark.parametrize("geometry", list(GEOMETRIES))
def test_combined_faults_keep_separation_with_the_safe_preset(tmp_path, geometry):
    path, legs = GEOMETRIES[geometry]
    scen = scenario.load(REPO / path, (*legs, *FAULTS))
    result = stack.run_scenario(scen, seed=1, out_dir=tmp_path, with_reference=False, start_delay_s=25,
                                base_config=BASE)
    report = metrics.evaluate(result, None, 15.0)
    counters = {}
    for vid in (0, 1):
        recs = flightlog.read_dir(tmp_path / "avoid" / f"flightlogs-{vid}")
        counters[vid] = next(r for r in recs if r["kind"] == "stop")["counters"]
    report_metric(f"faults_{geometry}", {
        "min_separation_m": report.min_separation_m,
        "times_s": {v.id: v.total_time_s for v in report.vehicles},
        "rx": {vid: {k: c.get(k, 0) for k in ("table_accepted", "rx_stale_seq", "rx_too_old", "table_expired")}
               for vid, c in counters.items()},
    })
    assert result.info["failed_daemons"] == {}, result.info
    assert all(t.completed for t in result.tracks.values())
    assert report.min_separation_m > 15.0, f"{geometry}: min separation {report.min_separation_m:.1f} m"
    for vid, c in counters.items():
        assert c.get("rx_stale_seq", 0) > 0  # duplicates and reordered beacons arrived and were dropped
        assert c.get("rx_too_old", 0) == 0  # 4 s of clock offset plus delay stays inside the 10 s window
        assert c["table_accepted"] > 50  # and the rest got through
