# Head-on between two SITL vehicles, this is vehicle 2 (SITL instance 1). docs/sitl.md, section 3.
#
#   sim_vehicle.py -v ArduCopter -I 1 --sysid 2 --use-dir ~/sitl/1 \
#       --custom-location=-35.363261,149.170732,584,270 --console
#   apfd --config configs/sitl/head_on-1.yaml --sitl --instance 1 --set mission.start_time_unix_s=$START
#
# (or, without SITL: apfd-fakeap --sitl --instance 1 --home=-35.363261,149.170732,584,270)
# The two files differ only in the vehicle and the waypoint: each flies to the other's home
# at 10 m, 500 m along an east-west line, so they meet head-on halfway. Give both the same
# mission.start_time_unix_s (after both are airborne) so that they set off together.

vehicle: {id: 2, connection: "udpin://0.0.0.0:14560"}   # --sitl --instance 1 sets both anyway
mission:
  altitude_m: 10
  takeoff: true
  land_at_end: true
  exit_after_landing: true
  waypoints: [{lat: -35.363261, lon: 149.165230}]   # instance 0's home, 500 m west
apf: {preset: safe, v_max: 10.0, d0: 58.0, ds: 15.0, alpha: 0.04, time_to_react: 15.0, rate_hz: 10}
beacon:
  rate_hz: 5
  port: 47800               # both vehicles on one port: each hears the other on loopback
  address: 127.255.255.255
  # !!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!
  # !! UNAUTHENTICATED BEACONS. SITL / LOOPBACK ONLY. NEVER COPY THIS INTO A FIELD CONFIG. !!
  # !! Without a key anyone on the network can inject fake neighbours and steer the      !!
  # !! vehicle. Real vehicles use a swarm key (configs/pi.yaml, tools/install-pi).        !!
  # !!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!
  require_key: false
  neighbor_timeout_s: 3.0
log: {dir: ./flightlogs, format: auto}
