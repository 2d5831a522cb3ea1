# Suite (regression, issue 15): a faster vehicle that does not avoid (avoid: false: it beacons
# with the "not avoiding" flag) overtakes from behind on the very same line. Vehicle 0 (5 m/s)
# must step aside: repulsion from behind points along its course, and before the fix the
# tie-break only looked ahead (real SITL 0.27 m, fast engine 0.00 m).
name: overtake_noncoop
description: "non-avoiding 8 m/s vehicle overtaking a 5 m/s one from 100 m behind, same line"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: 100, east: 0}, waypoints: [{north: 600, east: 0}], v_max: 5}
  - {id: 1, start: {north: 0, east: 0},   waypoints: [{north: 900, east: 0}], v_max: 8, avoid: false}
