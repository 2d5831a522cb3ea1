# Encounter 160 of model default (configs/mc/default.yaml), seed 2026: flown on real ArduCopter SITL by
# tools/sitl_fidelity (seed from index.json beside it). Re-run on the fast engine: apfd-sim configs/scenarios/sitl/mc/e160.yaml --seed 1136783936
name: default-s2026-e160
description: encounter 160 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -189.609
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 9.094
  altitude_m: 10.0
- id: 1
  start:
    north: 99.474
    east: 188.361
  waypoints:
  - north: -44.739
    east: -37.803
  v_max: 9.815
  altitude_m: 24.227
- id: 2
  start:
    north: 185.99
    east: 190.997
  waypoints:
  - north: -63.007
    east: -104.627
  v_max: 8.26
  altitude_m: 18.42
  avoid: false
faults:
  gps_error_m: 3.885
  beacon_loss: 0.0
  beacon_delay_s: 0.0
  beacon_duplicate: 0.13
  beacon_reorder: 0.0
  clock_offset_s: 0.0
separation_m: 15.0
