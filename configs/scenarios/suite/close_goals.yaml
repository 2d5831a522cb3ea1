# Suite (regression, issue 15): two vehicles whose destinations are closer than ds (10 m
# apart, ds = 15 m), arriving from opposite sides, as a swarm returning to neighbouring
# landing spots. Before the fix they circled each other for ever and neither landed.
name: close_goals
description: "two vehicles landing on spots 10 m apart, arriving head-on"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: -300, east: 0}, waypoints: [{north: 0, east: -5}]}
  - {id: 1, start: {north: 300, east: 0},  waypoints: [{north: 0, east: 5}]}
