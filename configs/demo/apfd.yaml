# Daemon settings shared by the demo's vehicles. tools/demo.py adds, per vehicle, the id, the
# MAVLink port of its fake autopilot, the beacon port, the waypoints and a fresh swarm key.
# Everything stays on loopback: beacons to 127.255.255.255, MAVLink on 127.0.0.1.
vehicle: {connect_timeout_s: 30}
mission: {altitude_m: 10, takeoff: true, land_at_end: true, exit_after_landing: true}
apf: {preset: safe, rate_hz: 10}
beacon: {rate_hz: 5, address: 127.255.255.255, neighbor_timeout_s: 3.0}
log: {format: json}
safety: {arm_timeout_s: 30}
