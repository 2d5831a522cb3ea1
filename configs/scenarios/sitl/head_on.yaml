# The exact head-on of docs/sitl.md section 3 as a scenario file (for tools/sitl_fidelity and
# apfd-sim): two vehicles 500 m apart on one east-west line at CMAC, each flying to the
# other's home at 10 m and 10 m/s. No lateral offset: this is the exact symmetry that
# head_on-0.yaml / head_on-1.yaml fly by hand (safe measured 45.5 m on ArduCopter SITL).
name: sitl_head_on
description: "exact head-on, 500 m east-west at CMAC, both 10 m/s (the configs/sitl/head_on-*.yaml flight)"
origin: {lat: -35.363261, lon: 149.165230, alt_m: 584}
altitude_m: 10
apf: {preset: safe, v_max: 10.0, d0: 58.0, ds: 15.0, alpha: 0.04, time_to_react: 15.0}
separation_m: 15
vehicles:
  - {id: 0, start: {north: 0, east: 0},   waypoints: [{north: 0, east: 500}]}
  - {id: 1, start: {north: 0, east: 500}, waypoints: [{north: 0, east: 0}]}
