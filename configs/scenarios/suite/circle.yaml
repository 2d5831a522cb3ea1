# Suite: N vehicles evenly on a circle, each flying to the opposite point (all meet at the
# centre). 8 by default; for benchmarks --set circle.n=2|16|64|256: the radius grows so
# that neighbours on the circle start at least min_spacing_m apart.
name: circle
description: "vehicles on a circle swapping to the opposite point"
altitude_m: 10
apf: {preset: safe}
circle: {n: 8, radius_m: 200, min_spacing_m: 40}
