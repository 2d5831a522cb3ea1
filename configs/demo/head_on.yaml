# The demo: the paper's scenario A (head-on over 500 m, both at 10 m/s, timeToReact 15 s),
# flown by two real apfd daemons against two fake ArduCopters, in real time.
# `make demo` runs it with tools/demo.py; `apfd-sim configs/demo/head_on.yaml --engine stack`
# does the same with the simulator's table.
name: demo_head_on
description: scenario A (head-on, 500 m, 10 m/s), timeToReact 15 s
origin: {lat: 39.4816, lon: -0.3462}
altitude_m: 10
apf: {preset: safe, time_to_react: 15}
vehicles:
  - {id: 0, start: {north: 0, east: 0}, waypoints: [{north: 500, east: 0}]}
  - {id: 1, start: {north: 500, east: 0}, waypoints: [{north: 0, east: 0}]}
