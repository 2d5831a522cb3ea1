# Suite: a vehicle hovers on the route (it beacons its position and zero speed, and does not
# move: eq. 2 gates on the neighbour's speed, so the paper's method never reacts to it).
name: hover_on_route
description: "a vehicle hovering half-way along the route of another"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: 0, east: 0},   waypoints: [{north: 500, east: 0}]}
  - {id: 1, start: {north: 250, east: 0}, hover: true}
