# Monte Carlo encounter 8632 of model default (configs/mc/default.yaml), seed 2026: a cooperative
# loss of separation of `safe` on main a2d38bb: 8 vehicles, beacon delay 0.34 s: in the crowd the repulsion sum was clipped at v_max and the attraction towards one neighbour kept closing on it at 3.8 m/s from 23 m: 14.07 m (fixed by coop_guard_m).
# Regression scenario (tests/test_safe_preset.py). Re-run exactly: apfd-sim configs/scenarios/mc/e8632.yaml --seed 4166524631
name: default-s2026-e8632
description: encounter 8632 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -376.886
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 7.333
  altitude_m: 10.0
  start_altitude_m: 14.614
- id: 1
  start:
    north: -174.686
    east: -443.181
  waypoints:
  - north: 8.471
    east: 54.146
  v_max: 9.109
  altitude_m: 10.0
- id: 2
  start:
    north: 159.037
    east: -333.657
  waypoints:
  - north: -59.734
    east: 66.68
  v_max: 8.426
  altitude_m: 10.0
- id: 3
  start:
    north: 241.96
    east: -387.484
  waypoints:
  - north: -97.858
    east: 107.383
  v_max: 9.371
  altitude_m: 10.0
- id: 4
  start:
    north: -30.365
    east: -280.232
  waypoints:
  - north: 62.543
    east: 89.182
  v_max: 5.775
  altitude_m: 10.0
- id: 5
  start:
    north: -370.927
    east: -95.216
  waypoints:
  - north: 121.608
    east: 8.753
  v_max: 8.022
  altitude_m: 10.0
- id: 6
  start:
    north: -409.186
    east: -51.07
  waypoints:
  - north: 176.33
    east: 29.029
  v_max: 7.928
  altitude_m: 10.0
- id: 7
  start:
    north: -156.592
    east: 312.866
  waypoints:
  - north: 15.452
    east: -52.632
  v_max: 6.647
  altitude_m: 10.0
faults:
  gps_error_m: 0.0
  beacon_loss: 0.0
  beacon_delay_s: 0.335
  beacon_duplicate: 0.026
  beacon_reorder: 0.0
  clock_offset_s: 0.0
separation_m: 15.0
