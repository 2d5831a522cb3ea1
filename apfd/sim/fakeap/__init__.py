"""apfd-fakeap: a fake ArduCopter that speaks MAVLink 2 over UDP, one process per vehicle.

It flies the shared model (:mod:`apfd.sim.model`) and talks like ArduCopter SITL behind
MAVProxy, so that MAVSDK 4.x (and ``apfd``) cannot tell the difference for what apfd does.
The package: :mod:`~apfd.sim.fakeap.autopilot` (the brain, sans I/O: state and physics) with
:mod:`~apfd.sim.fakeap.protocol` (MAVLink in), :mod:`~apfd.sim.fakeap.telemetry` (MAVLink out),
:mod:`~apfd.sim.fakeap.faults` (fault injection), :mod:`~apfd.sim.fakeap.control` (the control
requests); :mod:`~apfd.sim.fakeap.main` is the socket loop, the CLI and the truth file.

Usage
-----
::

    apfd-fakeap --out 127.0.0.1:14550 --sysid 1 [--home LAT,LON,ALT[,YAW]]
                [--start-north M --start-east M] [--gps-error-m R] [--seed N]
                [--ekf-delay-s S] [--gps-fix-delay-s S] [--rate-hz 50]
                [--initial-mode STABILIZE] [--ekf-failsafe-s S]
                [--truth FILE] [--control PORT] [--bind HOST:PORT]
    apfd-fakeap --sitl [--instance N]          # SITL's ports, ids and start-up delays

``--out HOST:PORT`` (also ``udpout:HOST:PORT`` / ``udp:HOST:PORT``): where MAVLink goes, like
SITL's ``--serial0 udpclient:`` or MAVProxy's ``--out``; the GCS listens there
(MAVSDK ``udpin://0.0.0.0:PORT``). Replies also go to any address that sends us MAVLink.
``--bind`` is the fake's own socket (default ``127.0.0.1:0``).
``--home`` is the mission origin and SITL-style home (AMSL metres, yaw in degrees, default
SITL's CMAC ``-35.363261,149.165230,584,353``); the vehicle starts ``--start-north`` /
``--start-east`` metres from it on the ground, so several vehicles can share one origin.
``--sitl`` sets, unless given explicitly: ``--out 127.0.0.1:14550+10·N``, ``--sysid N+1``,
``--ekf-delay-s 35``, ``--gps-fix-delay-s 4`` (GLOBAL_POSITION_INT lat/lon read 0 until
the fix). All personalities start in STABILIZE, as ArduCopter does.

On start it prints one JSON line on stdout and flushes it::

    {"event": "ready", "sysid": 1, "mavlink": ["127.0.0.1", 40123],
     "out": ["127.0.0.1", 14550], "control_port": 40124, "pid": 1234}

SIGTERM / SIGINT end it cleanly (exit 0); bad arguments exit 2.

What it speaks (ArduCopter-like)
--------------------------------
* HEARTBEAT at 1 Hz from component 1: type 2, autopilot 3, base_mode custom-mode bit (+128
  when armed), custom_mode = the ArduCopter mode number.
* Nothing else until asked: SET_MESSAGE_INTERVAL (interval µs; -1 stops; 0 = 1 Hz; capped
  at 50 Hz) or REQUEST_MESSAGE (once) for SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE,
  ATTITUDE_QUATERNION, LOCAL_POSITION_NED (about where the vehicle started, the EKF origin),
  GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN, VFR_HUD, BATTERY_STATUS, AUTOPILOT_VERSION,
  HOME_POSITION, EXTENDED_SYS_STATE and ADSB_VEHICLE; other ids get M.MAV_RESULT_FAILED.
  Home exists once the position estimate is ready and moves to where the vehicle arms;
  HOME_POSITION is also sent by itself when that happens (MAVSDK's ``subscribe_home`` only
  fires on change).
* SYS_STATUS: sensors present/enabled; GPS healthy with a fix; AHRS and the pre-arm bit
  0x10000000 healthy only once the position estimate is ready.
* COMMAND_LONG / COMMAND_INT, acknowledged to the sender: ARM_DISARM (refused with
  STATUSTEXT "PreArm: Need 3D Fix" / "PreArm: Need Position Estimate" until
  ``--ekf-delay-s`` after boot; force with param2 21196; disarm in flight refused),
  DO_SET_MODE (param2 = mode; GUIDED, LOITER, RTL, BRAKE, POSHOLD need the position
  estimate), NAV_TAKEOFF (param7 m, GUIDED and armed), NAV_LAND, NAV_RETURN_TO_LAUNCH,
  SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, GET_HOME_POSITION,
  REQUEST_AUTOPILOT_CAPABILITIES, PREFLIGHT_REBOOT_SHUTDOWN (disarmed only); anything else
  M.MAV_RESULT_UNSUPPORTED. SET_MODE is honoured too; TIMESYNC answered.
* SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, LOCAL_OFFSET_NED, BODY_* rotated by yaw) and
  SET_POSITION_TARGET_GLOBAL_INT, velocity (+ optional yaw) type masks such as 0x09C7: fed
  to the model in GUIDED, dropped after GUID_TIMEOUT (3 s). Position targets are counted and
  ignored (not modelled).

Fault injection and truth: the control socket
---------------------------------------------
``--control PORT`` binds UDP ``127.0.0.1:PORT`` (0 = any free port, printed in the ready
line). One JSON object per datagram, one JSON reply to the sender:
``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``; an ``"id"`` in the request is
echoed. Commands:

``{"cmd": "set_mode", "mode": 5}``  (number or name)
    a pilot mode change, as from the RC: shows in the next HEARTBEAT.
``{"cmd": "link_silence", "seconds": 5}``
    send nothing and drop all input for N s; the vehicle flies on (its setpoint times out).
``{"cmd": "gps_loss", "seconds": N}``  (0 ends it)
    GPS_RAW_INT fix_type 1 and 0 satellites, SYS_STATUS GPS/AHRS/pre-arm unhealthy, no
    arming, no entry into position modes; the reported position drifts at 0.5 m/s in a
    random direction until the fix returns. With ``--ekf-failsafe-s S`` > 0 a vehicle in a
    position mode switches to LAND after S s without GPS (ArduCopter's EKF failsafe).
``{"cmd": "gps_degrade", "error_m": X}``
    set the GPS error radius (0 = perfect); the wander continues scaled.
``{"cmd": "reboot"}``
    the autopilot process restarts: 2 s of silence, then time_boot_ms restarts and every
    stream is off again (must be re-requested). On the ground it comes back disarmed, in
    its initial mode, with the EKF delay and home to do again. In the air the vehicle cannot
    vanish, so the choice here is: it comes back still armed and flying, in BRAKE holding
    position, with its position estimate and home kept, and the old setpoint dropped.
``{"cmd": "adsb", "icao": 123, "north_m": .., "east_m": .., "alt_m": .., "vn_m_s": .., "ve_m_s": ..}``
    add or update a non-cooperative ADS-B vehicle (``alt_m`` AMSL, or ``down_m`` instead;
    optional ``vd_m_s``, ``callsign``, ``emitter_type``, ``squawk``). It flies a constant
    velocity. ADSB_VEHICLE messages (one per vehicle) are sent only at the rate asked for
    message id 246 by SET_MESSAGE_INTERVAL (as ArduPilot forwards at SRx_ADSB, default 0),
    e.g. MAVSDK ``transponder.set_rate_transponder(2)``.
``{"cmd": "adsb_remove", "icao": 123}``  (or ``"all"``)
``{"cmd": "truth"}``  ->  ``{"ok": true, "truth": {<a truth line>}}``
``{"cmd": "status"}``  ->  mode, mode_name, armed, landed, position_ok, gps_fix, gps_lost,
    gps_error_m, silent, streams ({name: Hz}), adsb (icaos), counters.
``{"cmd": "shutdown"}``  exit cleanly.

:class:`apfd.sim.control.FakeApControl` is the client.

Truth file
----------
``--truth FILE`` writes the TRUE state (not the GPS one) at 10 Hz, one JSON object per
line, line-buffered (a reader sees whole lines)::

    {"t_s": 1718000000.123, "sysid": 1, "north_m": 12.3, "east_m": -4.0, "down_m": -10.0,
     "lat": -35.36, "lon": 149.16, "alt_m": 594.0, "vn_m_s": 9.9, "ve_m_s": 0.0, "vd_m_s": 0.0,
     "mode": 4, "armed": true, "landed": false}

``t_s`` is Unix wall time (compare files from several vehicles by it); NED is about
``--home``; ``alt_m`` is AMSL; ``mode`` is the ArduCopter number. Truth is written during
link silence and reboots too.
"""

from apfd.sim.fakeap.autopilot import FakeApConfig, FakeAutopilot

__all__ = ["FakeApConfig", "FakeAutopilot"]
