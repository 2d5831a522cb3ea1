# Three vehicles at CMAC: vehicles 0 and 1 (avoiding) cross at 90 degrees at the centre,
# vehicle 2 does not avoid (avoid: false, it still beacons) and flies head-on along vehicle
# 0's route, 4 s behind the crossing: a 3-vehicle encounter with a non-cooperative one.
name: sitl_three_noncoop
description: "0 and 1 cross at 90 deg (10 m/s), 2 non-avoiding head-on along 0's route (8 m/s) (CMAC)"
origin: {lat: -35.363261, lon: 149.165230, alt_m: 584}
altitude_m: 10
apf: {preset: safe}
separation_m: 15
vehicles:
  - {id: 0, start: {north: -250, east: 0}, waypoints: [{north: 250, east: 0}]}
  - {id: 1, start: {north: 0, east: -250}, waypoints: [{north: 0, east: 250}]}
  - {id: 2, start: {north: 250, east: 0},  waypoints: [{north: -250, east: 0}], v_max: 8, avoid: false}
