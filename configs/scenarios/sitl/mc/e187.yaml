# Encounter 187 of model default (configs/mc/default.yaml), seed 2026: flown on real ArduCopter SITL by
# tools/sitl_fidelity (seed from index.json beside it). Re-run on the fast engine: apfd-sim configs/scenarios/sitl/mc/e187.yaml --seed 18859211
name: default-s2026-e187
description: encounter 187 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -129.091
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 6.725
  altitude_m: 10.0
- id: 1
  start:
    north: -3.01
    east: -152.282
  waypoints:
  - north: -8.794
    east: 58.643
  v_max: 7.683
  altitude_m: 10.0
  avoid: false
faults:
  gps_error_m: 0.182
  beacon_loss: 0.0
  beacon_delay_s: 0.0
  beacon_duplicate: 0.0
  beacon_reorder: 0.0
  clock_offset_s: 0.0
separation_m: 15.0
