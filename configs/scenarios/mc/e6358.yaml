# Monte Carlo encounter 6358 of model default (configs/mc/default.yaml), seed 2026: a cooperative
# loss of separation of `safe` on main a2d38bb: 8 vehicles: giving way to the right across the others' tracks: 6.7 m (fixed by tie_break_coop_turn_m_s).
# Regression scenario (tests/test_safe_preset.py). Re-run exactly: apfd-sim configs/scenarios/mc/e6358.yaml --seed 1822177116
name: default-s2026-e6358
description: encounter 6358 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -227.542
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 5.117
  altitude_m: 10.0
- id: 1
  start:
    north: -151.189
    east: -229.379
  waypoints:
  - north: 16.104
    east: 48.377
  v_max: 5.849
  altitude_m: 10.0
- id: 2
  start:
    north: -279.842
    east: 198.58
  waypoints:
  - north: 4.431
    east: -45.625
  v_max: 7.31
  altitude_m: 21.02
- id: 3
  start:
    north: 278.0
    east: 134.613
  waypoints:
  - north: -91.058
    east: 18.284
  v_max: 8.133
  altitude_m: 10.0
- id: 4
  start:
    north: 425.542
    east: -47.199
  waypoints:
  - north: -161.802
    east: 14.594
  v_max: 9.663
  altitude_m: 10.0
- id: 5
  start:
    north: 294.118
    east: -201.712
  waypoints:
  - north: -54.503
    east: 64.627
  v_max: 9.137
  altitude_m: 10.0
- id: 6
  start:
    north: 182.21
    east: -288.693
  waypoints:
  - north: 1.25
    east: 105.417
  v_max: 7.17
  altitude_m: 9.786
- id: 7
  start:
    north: -285.868
    east: -6.002
  waypoints:
  - north: 108.627
    east: -34.534
  v_max: 6.407
  altitude_m: 10.0
faults:
  gps_error_m: 0.0
  beacon_loss: 0.497
  beacon_delay_s: 0.0
  beacon_duplicate: 0.0
  beacon_reorder: 0.0
  clock_offset_s: 0.0
separation_m: 15.0
