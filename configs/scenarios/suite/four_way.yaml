# Suite: 4-way crossing: from north, east, south and west, 250 m out, each to the opposite side.
name: four_way
description: "4-way crossing: four vehicles 250 m from a common centre, each to the opposite point"
altitude_m: 10
apf: {preset: safe}
vehicles:
  - {id: 0, start: {north: -250, east: 0},  waypoints: [{north: 250, east: 0}]}
  - {id: 1, start: {north: 0, east: -250},  waypoints: [{north: 0, east: 250}]}
  - {id: 2, start: {north: 250, east: 0},   waypoints: [{north: -250, east: 0}]}
  - {id: 3, start: {north: 0, east: 250},   waypoints: [{north: 0, east: -250}]}
