# Monte Carlo encounter 14276 of model default (configs/mc/default.yaml), seed 2026: a cooperative
# loss of separation of `safe` on main 0699b27: 6 vehicles, beacon loss 0.003: vehicles 0 and 3 crossing at 8.4 m/s closing from 33 m, each pushed across the other's way by the crowd; stopping at coop_guard_m came too late: 14.74 m (fixed by coop_brake_m_s2).
# Regression scenario (tests/test_safe_preset.py). Re-run exactly: apfd-sim configs/scenarios/mc/e14276.yaml --seed 1701113425
name: default-s2026-e14276
description: encounter 14276 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -172.284
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 7.61
  altitude_m: 10.0
- id: 1
  start:
    north: 59.197
    east: 178.423
  waypoints:
  - north: -38.469
    east: -41.349
  v_max: 7.925
  altitude_m: 15.623
  start_delay_s: 0.432
- id: 2
  start:
    north: 254.957
    east: -103.675
  waypoints:
  - north: -16.726
    east: 32.473
  v_max: 8.603
  altitude_m: 9.175
- id: 3
  start:
    north: 95.685
    east: -123.757
  waypoints:
  - north: 4.964
    east: 91.22
  v_max: 6.961
  altitude_m: 10.0
- id: 4
  start:
    north: -92.595
    east: 25.859
  waypoints:
  - north: 79.054
    east: -52.627
  v_max: 5.405
  altitude_m: 21.239
  start_altitude_m: 27.636
- id: 5
  start:
    north: -53.502
    east: -68.842
  waypoints:
  - north: 101.517
    east: 61.32
  v_max: 6.49
  altitude_m: 10.0
  start_delay_s: 4.432
faults:
  gps_error_m: 0.0
  beacon_loss: 0.003
  beacon_delay_s: 0.0
  beacon_duplicate: 0.0
  beacon_reorder: 0.0
  clock_offset_s: 0.0
separation_m: 15.0
