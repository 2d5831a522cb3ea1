# Monte Carlo encounter 21498 of model default (configs/mc/default.yaml), seed 2026: a cooperative
# loss of separation of `safe` on main 0699b27 and 470ac4c: 6 vehicles, beacon delay 0.48 s: vehicles 0 and 5 flew side by side at 7-9 m/s; the delayed beacons' stale positions turned the line of sight, so each saw its own command moving away while the pair closed at 2.5 m/s: 9.38 m (fixed by judging the pair's closing speed, apf._coop_need_m_s).
# Regression scenario (tests/test_safe_preset.py). Re-run exactly: apfd-sim configs/scenarios/mc/e21498.yaml --seed 1779832379
name: default-s2026-e21498
description: encounter 21498 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -362.362
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 7.771
  altitude_m: 10.0
- id: 1
  start:
    north: 158.118
    east: 186.792
  waypoints:
  - north: -22.485
    east: -85.601
  v_max: 5.563
  altitude_m: 10.0
- id: 2
  start:
    north: 168.445
    east: 244.111
  waypoints:
  - north: -62.617
    east: -125.895
  v_max: 7.673
  altitude_m: 10.0
  start_delay_s: 2.558
- id: 3
  start:
    north: 319.472
    east: 194.994
  waypoints:
  - north: -76.897
    east: 11.183
  v_max: 8.199
  altitude_m: 10.0
- id: 4
  start:
    north: 240.17
    east: -356.778
  waypoints:
  - north: -95.3
    east: 59.304
  v_max: 9.235
  altitude_m: 10.0
- id: 5
  start:
    north: -131.975
    east: 429.35
  waypoints:
  - north: 14.256
    east: -148.336
  v_max: 9.484
  altitude_m: 10.0
faults:
  gps_error_m: 0.0
  beacon_loss: 0.0
  beacon_delay_s: 0.484
  beacon_duplicate: 0.0
  beacon_reorder: 0.0
  clock_offset_s: 0.075
separation_m: 15.0
