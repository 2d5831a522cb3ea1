# The default encounter model (issue 15): what `apfd-mc configs/mc/default.yaml` samples.
#
# Every factor below is a distribution, written one of three ways:
#   5                        always 5
#   [0, 50]                  uniform between 0 and 50
#   {p: 0.3, range: [0, 5]}  with probability 0.3 uniform in [0, 5], else 0
#                            ({p, value: X} for a fixed value, `otherwise: Y` instead of 0)
# Vehicle 0 is the "own" vehicle: it always flies and always avoids. The others are
# intruders. Each encounter is kept short (the CPA about half a minute after the start, the
# destination 80 m past it) so that 20 000 encounters x 3 presets fit in an hour on 2 cores;
# what the controller needs is its reaction horizon before the CPA (time_to_react 15 s, the
# closing gate's 300 m at 20 m/s closing speed), and that is there.

name: default
description: "2-8 multirotors, every crossing angle, cooperative and not, with GPS and beacon faults"

# Below this true 3-D distance between two airborne vehicles is a loss of separation (m).
separation_m: 15

# How many vehicles one encounter has: {count: weight} (weights are normalised).
vehicle_count: {2: 0.82, 3: 0.08, 4: 0.04, 5: 0.03, 6: 0.01, 8: 0.02}

geometry:
  # Each intruder's course, turned this far left or right (50/50) of the own course (deg):
  # 0 = the same course (overtaking or being overtaken), 90 = crossing, 180 = head-on.
  crossing_angle_deg: [0, 180]
  # Horizontal distance between the own vehicle and the intruder at their unmitigated
  # closest point of approach (m): 0 = a collision course. Beyond 40 m no preset needs to act much.
  miss_distance_m: [0, 40]
  # From the start to the own vehicle's unmitigated CPA (s).
  time_to_cpa_s: [18, 26]
  # The third vehicle on: its own CPA time, this much after the own vehicle's (s).
  cpa_jitter_s: [-6, 6]

# Encounters whose vehicles would start closer than this are first stretched in time
# (time_to_cpa_s x 1.5 per step, up to max_time_to_cpa_s), then drawn again (m, s).
min_start_separation_m: 50
max_time_to_cpa_s: 60
# Every route ends this far past its CPA point (m): past d0 (58 m), so the CPA is flown at
# full speed, and no longer (legs cost simulated time).
leg_after_cpa_m: 65
# Destinations of different vehicles are at least this far apart (m), except where drawn
# as neighbouring (destinations.neighbouring below): an intruder whose destination would
# fall closer flies on past its CPA (25 m steps). Above safe's 40 m reaction radius.
min_destination_separation_m: 50

speeds:
  # Each vehicle's v_max, which is also its cruise speed (eq. 1 beyond d0) (m/s).
  # Intruder / own speed ratios therefore range 0.5 .. 2.
  v_max_m_s: [5, 10]

altitude:
  # The own vehicle's mission altitude (m above the origin).
  mission_m: 10
  # Each intruder's mission altitude relative to the own one (m); never below 5 m.
  offset_m: {p: 0.2, range: [-5, 15]}
  # A climbing or descending vehicle: it starts this far from its mission altitude and
  # climbs or descends to it while it flies (m; per vehicle, the own one included).
  climb_m: {p: 0.1, range: [-5, 10]}

kinds:
  # Probability that an intruder beacons but does not avoid (avoid: false).
  noncooperative: 0.1
  # Probability that an intruder hovers at its CPA point (on or near the own route).
  hover: 0.03
  # An intruder that hovers at its start this long before it sets off (s); its start is
  # moved so that it still reaches its CPA point on time.
  start_delay_s: {p: 0.1, range: [0, 8]}

destinations:
  # Probability that an intruder's destination is near the own one (neighbouring landing
  # spots: the swarm returning home), gap_m away in a random direction (m).
  neighbouring: 0.05
  gap_m: [0, 40]

# One draw per encounter, the same for every vehicle (see apfd.sim.scenario.Faults).
faults:
  gps_error_m: {p: 0.5, range: [0, 5]}        # GPS error radius (m)
  beacon_loss: {p: 0.3, range: [0, 0.5]}      # probability that one beacon misses one receiver
  beacon_delay_s: {p: 0.2, range: [0, 0.5]}   # every beacon arrives this much later (s)
  beacon_duplicate: {p: 0.1, range: [0, 0.2]} # probability that a beacon arrives twice
  beacon_reorder: {p: 0.1, range: [0, 0.2]}   # probability that a beacon is held back 0.2-0.5 s
  clock_offset_s: {p: 0.2, range: [0, 0.5]}   # senders' clocks differ by +- this (s)
