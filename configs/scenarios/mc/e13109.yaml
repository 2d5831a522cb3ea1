# Monte Carlo encounter 13109 of model default (configs/mc/default.yaml), seed 2026: a cooperative
# loss of separation of `safe` on main 0699b27: 6 vehicles, no faults (beacon reorder 0.089): a crowd pressed vehicles 3 and 4 together, closing at 6.6 m/s at 24 m, and coop_guard_m's stop began too late for that speed: 13.18 m (fixed by coop_brake_m_s2).
# Regression scenario (tests/test_safe_preset.py). Re-run exactly: apfd-sim configs/scenarios/mc/e13109.yaml --seed 2448947672
name: default-s2026-e13109
description: encounter 13109 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -133.175
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 5.997
  altitude_m: 10.0
- id: 1
  start:
    north: -28.287
    east: -133.538
  waypoints:
  - north: -2.425
    east: 53.623
  v_max: 5.559
  altitude_m: 10.0
- id: 2
  start:
    north: 124.672
    east: 162.671
  waypoints:
  - north: 21.954
    east: -78.632
  v_max: 7.165
  altitude_m: 10.0
- id: 3
  start:
    north: -108.794
    east: 59.935
  waypoints:
  - north: 83.443
    east: -52.232
  v_max: 5.063
  altitude_m: 11.418
- id: 4
  start:
    north: 48.51
    east: -157.423
  waypoints:
  - north: 40.437
    east: 90.095
  v_max: 7.664
  altitude_m: 10.0
- id: 5
  start:
    north: -55.162
    east: 127.693
  waypoints:
  - north: 100.097
    east: -114.946
  v_max: 5.449
  altitude_m: 19.175
faults:
  gps_error_m: 0.0
  beacon_loss: 0.0
  beacon_delay_s: 0.0
  beacon_duplicate: 0.0
  beacon_reorder: 0.089
  clock_offset_s: 0.0
separation_m: 15.0
