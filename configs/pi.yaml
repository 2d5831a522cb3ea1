# apfd on a drone's Raspberry Pi, wired to the flight controller's TELEM2 UART.
#
# tools/install-pi copies this file to /etc/apfd/apfd.yaml once (it never overwrites
# an edited one; the fresh template is also left at /etc/apfd/apfd.yaml.dist).
# Check an edited file before restarting the service:
#     /opt/apfd/venv/bin/apfd --config /etc/apfd/apfd.yaml --check
# Walkthrough: docs/raspberry-pi.md.
#
# ---------------------------------------------------------------------------------------
# Flight controller (ArduCopter 4.x) parameters, set once with a ground station:
#
#   SERIAL2_PROTOCOL = 2     MAVLink 2 on TELEM2 (SERIAL2).
#   SERIAL2_BAUD     = 921   921600 baud; must match the URL below.
#   BRD_SER2_RTSCTS  = 0     no flow control: the Pi's UART (GPIO 14/15) is wired TX/RX/GND
#                            only. The default 2 ("auto") can misdetect and stall the port.
#                            (1 only if you also wired CTS/RTS.)
#   SR2_*            = 0     no fixed stream rates on this port: apfd asks for exactly the
#                            messages it needs (SET_MESSAGE_INTERVAL, again after every
#                            reconnect or autopilot reboot). Non-zero values only add load.
#   GUID_TIMEOUT     = 3     (default) seconds after which GUIDED drops a velocity setpoint
#                            that was not refreshed. apfd refreshes it at 20 Hz; when apfd
#                            dies, the vehicle stops within this time. Keep it <= 3.
#   SYSID_MYGCS      = 255   (default) ArduPilot treats heartbeats from this system id as
#                            "the GCS". apfd sends its heartbeats as 255 too (the config key
#                            vehicle.mavlink_system_id, default 255), so apfd counts as a GCS.
#                            Newer firmware may call this MAV_GCS_SYSID.
#   FS_GCS_ENABLE    = 1     GCS failsafe: RTL (or 5 = Land) when no heartbeat from
#                            SYSID_MYGCS for FS_GCS_TIMEOUT (default 5 s). With apfd as the
#                            GCS this is "apfd died while flying". Note: a ground station
#                            that also uses id 255 keeps the failsafe quiet while *it* is
#                            linked; give the ground station another id if you want this
#                            failsafe to watch apfd alone.
#   FS_OPTIONS       = 16    (default) bit 4: continue in pilot-controlled modes on a GCS
#                            failsafe, so a dead apfd never takes the sticks from a pilot
#                            flying Loiter. Leave bit 2 ("continue in Guided on RC
#                            failsafe") OFF: a lost RC link must still bring it home.
#   FS_THR_ENABLE    = 1     radio failsafe RTL (FS_THR_VALUE below your receiver's
#                            failsafe throttle PWM, default 975).
#   BATT_FS_LOW_ACT  = 2     battery failsafe: RTL at BATT_LOW_VOLT / BATT_LOW_MAH,
#   BATT_FS_CRT_ACT  = 1     and Land at BATT_CRT_VOLT / BATT_CRT_MAH (set those for
#                            your pack; 0 disables the check).
#   WPNAV_SPEED etc.         untouched: apfd sends velocities, not waypoints; v_max below
#                            bounds them.
#
# Raspberry Pi side (details in docs/raspberry-pi.md):
#   - 64-bit Raspberry Pi OS (Bookworm, arm64). MAVSDK 4 ships no armv7 (32-bit) wheel:
#     apfd cannot be installed on a 32-bit OS, even on a Pi with a 64-bit CPU.
#   - /boot/firmware/config.txt: enable_uart=1, and on a Pi 3/4 dtoverlay=disable-bt so
#     that /dev/serial0 is the PL011 UART (ttyAMA0) rather than the mini UART (ttyS0),
#     whose baud rate follows the core clock and is unreliable at 921600.
#   - No serial console on the UART: raspi-config -> Interface Options -> Serial Port ->
#     login shell: No, serial hardware: Yes. A console there floods the autopilot.
# ---------------------------------------------------------------------------------------

vehicle:
  # Unique per drone: the beacon sender id the other drones see. 1..65535.
  id: 1
  # MAVSDK URL: serial://DEVICE:BAUD. /dev/serial0 is the Pi's primary UART (a symlink
  # to ttyAMA0 or ttyS0); a USB link to the flight controller is /dev/ttyACM0.
  connection: "serial:///dev/serial0:921600"

mission:
  altitude_m: 10
  # On a real drone the pilot takes off; apfd takes over in GUIDED.
  takeoff: false
  land_at_end: false
  # Waypoints: {lat: DEG, lon: DEG} or {north: M, east: M} from home, e.g.
  #   waypoints: [{lat: 39.4816, lon: -0.3462}, {north: 100, east: 0}]
  waypoints: []

apf:
  # safe: the preset that keeps separation (paper: the method as printed).
  preset: safe
  v_max: 10.0          # m/s, the largest commanded speed
  d0: 58.0             # m, repulsion starts inside this distance
  ds: 15.0             # m, the separation that must never be lost
  alpha: 0.04          # 1/m, repulsion gain
  time_to_react: 15.0  # s, neighbours closer than this in time are considered
  rate_hz: 10          # control ticks per second (systemd's watchdog watches them)

beacon:
  rate_hz: 5
  port: 47800
  # On the drones' shared Wi-Fi/LAN: this multicast group (administratively scoped,
  # stays on the local network). Every drone must use the same group, port and key.
  address: "239.255.47.80"
  # The local address to join the group on; 0.0.0.0 lets the kernel pick the interface
  # of the default route. Set the Pi's Wi-Fi address if it has several interfaces.
  interface: "0.0.0.0"
  # Made by tools/install-pi (32 random bytes, hex, owner apfd, mode 0400). Copy the
  # same file to every drone: tools/install-pi --key FILE.
  key_file: /etc/apfd/swarm.key
  neighbor_timeout_s: 3.0

log:
  # Flight logs (JSONL). systemd/apfd.service makes exactly this directory writable
  # (LogsDirectory=apfd, ReadWritePaths=/var/log/apfd); change both together.
  dir: /var/log/apfd
  # auto: JSON lines under systemd (journald), colour on a terminal.
  format: auto

# First flights: compute and log every command, send none, with
#   safety: {mode: shadow}
# or `--shadow` on the command line (see docs/raspberry-pi.md, "First flight").
