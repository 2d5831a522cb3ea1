# Suite: near head-on (155 deg), courses offset so that each has the other on its right: flown
# straight they pass right side to right side, 36 m apart. Giving way to the right (feature 1's
# rule for a tie) made both cross the other's track instead (Monte Carlo encounter 401 of the
# default model, seed 2026, whose geometry this is: 14.3 m; encounter 2955 alike: 13.8 m).
name: offset_head_on
description: "near head-on (155 deg) passing right side to right side 36 m apart, 6 m/s"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: -116.486, east: 0.0},   waypoints: [{north: 65.0, east: 0.0}],     v_max: 6.332}
  - {id: 1, start: {north: 94.747, east: 84.229},  waypoints: [{north: -66.532, east: 7.245}], v_max: 6.17}
