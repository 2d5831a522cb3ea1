# Issue 15's first hole, the non-cooperative overtake: the own vehicle (avoiding, 5 m/s) flies
# north; a vehicle that does not avoid (avoid: false, it still beacons) at 8 m/s starts
# 100 m behind it on the same line and catches it up about 33 s after the start. Measured on
# ArduCopter SITL before the fix (notes/ardupilot-sitl.md): 0.27 m with `safe`.
name: sitl_overtake_noncoop
description: "own 5 m/s, non-avoiding intruder 8 m/s from 100 m behind on the same line (CMAC)"
origin: {lat: -35.363261, lon: 149.165230, alt_m: 584}
altitude_m: 10
apf: {preset: safe}
separation_m: 15
vehicles:
  - {id: 0, start: {north: 100, east: 0}, waypoints: [{north: 450, east: 0}], v_max: 5}
  - {id: 1, start: {north: 0, east: 0},   waypoints: [{north: 600, east: 0}], v_max: 8, avoid: false}
