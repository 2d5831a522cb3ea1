# Suite: a non-cooperative intruder: vehicle 1 flies head-on along vehicle 0's route and
# does not avoid (avoid: false; it still beacons). Vehicle 0 alone must get out of the way.
name: intruder
description: "head-on intruder that does not avoid (avoid: false), 500 m, both 10 m/s"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: 0, east: 0},   waypoints: [{north: 500, east: 0}]}
  - {id: 1, start: {north: 500, east: 0}, waypoints: [{north: 0, east: 0}], avoid: false}
