# Scenario B of the paper: overtaking. Both UAVs fly north on (almost) the same line; the
# one in front, UAV 0, is the slow one (v_max 5 m/s), UAV 1 (10 m/s) must overtake it.
# Paper preset, test case #1 (timeToReact 15 s); #2 and #3: --set apf.time_to_react=5 / =25.
#
# The paper gives no start gap or leg lengths. Chosen here (docs/paper-reproduction.md):
# - leg lengths so that the reference (no avoidance) times, airborne -> landed on the
#   ArduCopter-default model, land on table 2's: slow 238 m -> 92.8 s (paper 92.74 s),
#   fast 541 m -> 86.7 s (paper 86.75 s);
# - the slow UAV starts 120 m ahead, so that the fast one catches it half-way along the
#   slow one's leg (at about twice the start gap, since it closes at 5 m/s and flies at 10);
# - UAV 1's line is 1 m west of UAV 0's: on one exact line the repulsion acts only along
#   it and the fast UAV trails 50 m behind for ever (the same tie as scenario A); west is
#   the paper's side (figure 6: the fast UAV overtakes "through the left").
name: overtake
description: "Scenario B (paper): overtaking; slow UAV 0 (5 m/s) 120 m ahead, fast UAV 1 (10 m/s) 1 m west"
origin: {lat: 39.4816, lon: -0.3462}
altitude_m: 10
apf: {preset: paper, time_to_react: 15}
faults: {gps_error_m: 0, beacon_loss: 0.0, beacon_delay_s: 0.0}
separation_m: 15
vehicles:
  - {id: 0, start: {north: 120, east: 0},  waypoints: [{north: 358, east: 0}], v_max: 5}
  - {id: 1, start: {north: 0, east: -1},   waypoints: [{north: 541, east: -1}], v_max: 10}
