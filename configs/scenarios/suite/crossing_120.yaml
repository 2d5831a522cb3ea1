# Suite: two vehicles crossing at 120 deg: both 250 m from the crossing point at 10 m/s,
# so that they would meet there at the same time. Vehicle 0 flies north; vehicle 1's course
# is turned 120 deg clockwise from it (0 = same course, 180 = head-on).
name: crossing_120
description: "crossing at 120 deg, both 250 m from the crossing, 10 m/s"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: -250, east: 0}, waypoints: [{north: 250, east: 0}]}
  - {id: 1, start: {north: 125.000, east: -216.506}, waypoints: [{north: -125.000, east: 216.506}]}
