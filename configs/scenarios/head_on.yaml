# Scenario A of the paper: head-on. Two UAVs on one north-south line, 500 m apart, each
# flying to the other's start at v_max = 10 m/s, paper preset, test case #1 (timeToReact 15 s).
# Test cases #2 and #3: --set apf.time_to_react=5 / =25.
#
# Lateral offset: UAV 1's leg is 1 m east of UAV 0's. In an exactly symmetric head-on the
# paper's repulsion acts only along the line and the two UAVs stand off 25 m apart for ever
# (docs/paper-reproduction.md); the paper's simulator had something lateral that broke the
# tie (its UAVs "neatly deviate"). 1 m is the smallest offset that stands for it; with
# `--set vehicles.1.start.east=0 --set vehicles.1.waypoints.0.east=0` you get the exact symmetry.
name: head_on
description: "Scenario A (paper): head-on, 500 m, both 10 m/s; leg of UAV 1 offset 1 m east"
origin: {lat: 39.4816, lon: -0.3462}
altitude_m: 10
apf: {preset: paper, time_to_react: 15}
faults: {gps_error_m: 0, beacon_loss: 0.0, beacon_delay_s: 0.0}
separation_m: 15
vehicles:
  - {id: 0, start: {north: 0, east: 0},   waypoints: [{north: 500, east: 0}]}
  - {id: 1, start: {north: 500, east: 1}, waypoints: [{north: 0, east: 1}], v_max: 10, avoid: true}
