# apfd against ArduPilot SITL (or the fake autopilot's SITL personality), one vehicle:
#
#   sim_vehicle.py -v ArduCopter -I N --use-dir ~/sitl/N      # or: apfd-fakeap --sitl --instance N
#   apfd --config configs/sitl.yaml --sitl --instance N
#
# --sitl --instance N sets vehicle.connection (udpin://0.0.0.0:14550+10N), vehicle.id (N+1),
# vehicle.connect_timeout_s (120), beacon.address (127.255.255.255) and safety.arm_timeout_s
# (180) on top of this file; --set KEY=VALUE overrides anything after that. See docs/sitl.md.
#
# A short smoke mission: take off to 10 m, fly 30 m north, land there, exit 0. Expect about
# 40 s of "PreArm: Need Position Estimate" first while SITL's EKF settles; apfd keeps
# retrying the arm until it is accepted.

mission:
  altitude_m: 10
  takeoff: true             # in SITL apfd arms and takes off itself
  land_at_end: true
  exit_after_landing: true
  arrival_radius_m: 1.0
  waypoints:
    - {north: 30, east: 0}  # metres from home

apf: {preset: safe, rate_hz: 10}

beacon:
  rate_hz: 5
  port: 47800
  address: 127.255.255.255  # loopback broadcast: every apfd on this machine hears every other
  # !!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!
  # !! UNAUTHENTICATED BEACONS. SITL / LOOPBACK ONLY. NEVER COPY THIS INTO A FIELD CONFIG. !!
  # !! Without a key anyone on the network can inject fake neighbours and steer the      !!
  # !! vehicle. Real vehicles use a swarm key (configs/pi.yaml, tools/install-pi).        !!
  # !!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!
  require_key: false
  neighbor_timeout_s: 3.0

log:
  dir: ./flightlogs
  format: auto              # console on a terminal, JSON lines otherwise

safety:
  arm_timeout_s: 180        # --sitl sets this too; kept here so the file says it
