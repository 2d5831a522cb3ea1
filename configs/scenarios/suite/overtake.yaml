# Suite: overtaking on one exact line: a 5 m/s vehicle 150 m ahead, a 10 m/s one behind.
name: overtake
description: "overtaking on one exact line: slow (5 m/s) 150 m ahead, fast (10 m/s) behind"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: 150, east: 0}, waypoints: [{north: 650, east: 0}], v_max: 5}
  - {id: 1, start: {north: 0, east: 0},   waypoints: [{north: 800, east: 0}]}
