# Encounter 1810 of model default (configs/mc/default.yaml), seed 2026: flown on real ArduCopter SITL by
# tools/sitl_fidelity (seed from index.json beside it). Re-run on the fast engine: apfd-sim configs/scenarios/sitl/mc/e1810.yaml --seed 80291514
name: default-s2026-e1810
description: encounter 1810 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -193.68
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 9.772
  altitude_m: 10.0
- id: 1
  start:
    north: 121.912
    east: -154.806
  waypoints:
  - north: -60.731
    east: 9.651
  v_max: 9.055
  altitude_m: 10.0
  avoid: false
- id: 2
  start:
    north: -125.554
    east: 72.294
  waypoints:
  - north: 3.846
    east: -51.962
  v_max: 7.649
  altitude_m: 10.0
  avoid: false
faults:
  gps_error_m: 0.0
  beacon_loss: 0.0
  beacon_delay_s: 0.0
  beacon_duplicate: 0.0
  beacon_reorder: 0.0
  clock_offset_s: 0.0
separation_m: 15.0
