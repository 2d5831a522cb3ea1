# Suite: exactly symmetric head-on (no lateral offset): nothing but the controller breaks the tie.
name: head_on
description: "head-on on one exact line, 500 m, both 10 m/s"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: 0, east: 0},   waypoints: [{north: 500, east: 0}]}
  - {id: 1, start: {north: 500, east: 0}, waypoints: [{north: 0, east: 0}]}
