# Three cooperative vehicles 120 degrees apart on a 200 m circle at CMAC, each flying
# through the centre to the opposite point at 10 m/s: a 3-vehicle encounter for
# tools/sitl_fidelity.
name: sitl_three_way
description: "three vehicles on a 200 m circle, 120 deg apart, all through the centre at 10 m/s (CMAC)"
origin: {lat: -35.363261, lon: 149.165230, alt_m: 584}
altitude_m: 10
apf: {preset: safe}
separation_m: 15
circle: {n: 3, radius_m: 200}
