# Encounter 142 of model default (configs/mc/default.yaml), seed 2026: flown on real ArduCopter SITL by
# tools/sitl_fidelity (seed from index.json beside it). Re-run on the fast engine: apfd-sim configs/scenarios/sitl/mc/e142.yaml --seed 436984156
name: default-s2026-e142
description: encounter 142 of model default, seed 2026
apf:
  preset: safe
vehicles:
- id: 0
  start:
    north: -136.826
    east: 0.0
  waypoints:
  - north: 65.0
    east: 0.0
  v_max: 7.803
  altitude_m: 10.0
- id: 1
  start:
    north: 12.05
    east: -155.331
  waypoints:
  - north: -5.165
    east: 64.712
  v_max: 9.004
  altitude_m: 10.0
  avoid: false
faults:
  gps_error_m: 2.813
  beacon_loss: 0.0
  beacon_delay_s: 0.0
  beacon_duplicate: 0.0
  beacon_reorder: 0.0
  clock_offset_s: 0.0
separation_m: 15.0
