"""The supervisor's states and every transition, in one table.

Everything that changes the daemon's state lives here (after h11's ``_state.py``): the
daemon reports *events* (what telemetry, the link, the pilot or a signal did); this table
says which state follows. A failsafe is a row, not an ``if`` in a task. Rows may carry a
guard, the name of a config switch that must be on; a guarded row in ``GUARDED_FIRST``
wins over the plain row for the same (state, event) when its switch is on.
``ACTIONS`` says what the daemon does on entering each state; the daemon has one handler
per action and nothing else decides.

The failsafes, as rows (docs/safety.md has the table with the tests that prove each):

- link lost (no heartbeat, or no fresh position: also an autopilot reboot) -> ``LINK_LOST``
  (stop streaming, never touch the mode); back -> ``HOLDING``, or ``AVOIDING`` if
  ``resume_after_link_loss``; back in a mode that is not ours -> ``PILOT``; back on the
  ground -> ``LANDED``;
- GPS fix lost or degraded -> ``GPS_HOLD``; good again -> ``HOLDING``, or ``AVOIDING`` if
  ``resume_after_gps``;
- the mode changed away from ours (a pilot, or the autopilot's own failsafe) -> ``PILOT``
  (stop streaming at once, never touch the mode); GUIDED again -> ``AVOIDING`` only if
  ``resume_after_pilot``;
- the loop stalled (the watchdog fired), an action failed -> ``FAILSAFE`` (hold);
- found airborne at start: GUIDED -> ``HOLDING`` (or ``AVOIDING`` with ``on_restart:
  resume``, the daemon sends ``AIRBORNE_RESUME`` then); any other mode -> ``PILOT``.
"""

from __future__ import annotations

from enum import Enum


class State(str, Enum):
    CONNECTING = "connecting"
    WAITING_GPS = "waiting_for_gps"
    READY = "ready"
    TAKING_OFF = "taking_off"
    AVOIDING = "avoiding"  # flying the mission in offboard, the controller in charge
    HOLDING = "holding"
    GPS_HOLD = "holding_no_gps"  # GPS lost or degraded: hold, and only this hold may resume on GPS
    LANDING = "landing"
    LANDED = "landed"
    PILOT = "yielded_to_pilot"
    LINK_LOST = "link_lost"
    FAILSAFE = "failsafe"
    PASSIVE = "passive"  # beacon only, never command (safety.mode: passive)
    STOPPED = "stopped"


class Event(str, Enum):
    CONNECTED = "connected"
    GPS_OK = "gps_ok"
    GPS_BAD = "gps_bad"
    START = "start"  # ready on the ground, disarmed, and the mission asks for a takeoff
    AIRBORNE = "airborne"  # at mission altitude (after takeoff), or found airborne in GUIDED
    AIRBORNE_RESUME = "airborne_resume"  # found airborne in GUIDED, on_restart: resume (or shadow)
    AIRBORNE_PILOT = "airborne_pilot"  # found airborne in a mode that is not ours
    MISSION_DONE = "mission_done"
    LANDED = "landed"
    PILOT_OVERRIDE = "pilot_override"  # the mode changed away from ours
    PILOT_HANDBACK = "pilot_handback"  # the pilot selected GUIDED again
    LINK_LOST = "link_lost"
    LINK_BACK = "link_back"
    STOP = "stop"  # SIGTERM / SIGINT
    FAULT = "fault"  # the watchdog fired, or an action failed for good
    PASSIVE = "passive"


S, E = State, Event
# States in which the vehicle may be in the air under our supervision.
FLYING = (S.TAKING_OFF, S.AVOIDING, S.HOLDING, S.GPS_HOLD, S.LANDING, S.FAILSAFE)

# (state, event) -> (next state, guard). A guard names a config switch that must be true.
TRANSITIONS: dict[tuple[State, Event], tuple[State, str | None]] = {
    (S.CONNECTING, E.CONNECTED): (S.WAITING_GPS, None),
    (S.CONNECTING, E.PASSIVE): (S.PASSIVE, None),
    (S.WAITING_GPS, E.GPS_OK): (S.READY, None),
    (S.READY, E.GPS_BAD): (S.WAITING_GPS, None),
    (S.READY, E.LINK_LOST): (S.WAITING_GPS, None),  # on the ground: wait for everything again
    (S.READY, E.START): (S.TAKING_OFF, None),
    (S.READY, E.AIRBORNE): (S.HOLDING, None),  # restarted in flight: never re-arm, hold
    (S.READY, E.AIRBORNE_RESUME): (S.AVOIDING, None),  # restarted in flight, resume mission
    (S.READY, E.AIRBORNE_PILOT): (S.PILOT, None),  # restarted in flight, not ours: yield
    (S.TAKING_OFF, E.AIRBORNE): (S.AVOIDING, None),
    (S.AVOIDING, E.MISSION_DONE): (S.LANDING, "land_at_end"),
    (S.TAKING_OFF, E.GPS_BAD): (S.GPS_HOLD, None),
    (S.AVOIDING, E.GPS_BAD): (S.GPS_HOLD, None),
    (S.GPS_HOLD, E.GPS_OK): (S.HOLDING, None),
    (S.PILOT, E.PILOT_HANDBACK): (S.AVOIDING, "resume_after_pilot"),
    (S.LINK_LOST, E.LINK_BACK): (S.HOLDING, None),
    (S.LINK_LOST, E.PILOT_OVERRIDE): (S.PILOT, None),  # back in a mode not ours
    (S.LINK_LOST, E.LANDED): (S.LANDED, None),  # the autopilot landed it meanwhile
}
GUARDED_FIRST: dict[tuple[State, Event], tuple[State, str]] = {
    (S.LINK_LOST, E.LINK_BACK): (S.AVOIDING, "resume_after_link_loss"),
    (S.GPS_HOLD, E.GPS_OK): (S.AVOIDING, "resume_after_gps"),
}
# Events that apply in many states.
for _s in FLYING:
    TRANSITIONS[(_s, E.PILOT_OVERRIDE)] = (S.PILOT, None)
    TRANSITIONS[(_s, E.LINK_LOST)] = (S.LINK_LOST, None)
    if _s is not S.TAKING_OFF:  # on the ground before the climb is not "landed"
        TRANSITIONS[(_s, E.LANDED)] = (S.LANDED, None)
    if _s is not S.FAILSAFE:
        TRANSITIONS[(_s, E.FAULT)] = (S.FAILSAFE, None)
TRANSITIONS[(S.PILOT, E.LINK_LOST)] = (S.LINK_LOST, None)
TRANSITIONS[(S.PILOT, E.LANDED)] = (S.LANDED, None)
TRANSITIONS[(S.READY, E.FAULT)] = (S.FAILSAFE, None)
for _s in State:
    if _s is not S.STOPPED:
        TRANSITIONS[(_s, E.STOP)] = (S.STOPPED, None)

# The config switches a guard may name (safety.resume_*, mission.land_at_end).
SWITCHES = frozenset({"land_at_end", "resume_after_link_loss", "resume_after_pilot", "resume_after_gps"})


def check_guards(*tables: dict[tuple[State, Event], tuple[State, str | None]]) -> None:
    """Raise if a guard names no known switch: a typo would silently turn a resume off."""
    for table in tables:
        for (state, event), (_, guard) in table.items():
            if guard is not None and guard not in SWITCHES:
                raise ValueError(f"row ({state.value}, {event.value}): guard {guard!r} is not one of "
                                 f"{sorted(SWITCHES)}")


check_guards(TRANSITIONS, GUARDED_FIRST)

# What the daemon does on entering a state.
ACTIONS: dict[State, str] = {
    S.CONNECTING: "none",
    S.WAITING_GPS: "none",
    S.READY: "none",
    S.TAKING_OFF: "arm_and_takeoff",
    S.AVOIDING: "start_offboard",
    S.HOLDING: "hold",  # end the setpoint stream, then BRAKE (retried until accepted)
    S.GPS_HOLD: "hold",
    S.LANDING: "land",
    S.LANDED: "none",
    S.PILOT: "release",  # end the setpoint stream at once, never touch the mode
    S.LINK_LOST: "release",
    S.FAILSAFE: "hold",
    S.PASSIVE: "none",
    S.STOPPED: "hold_if_commanding",
}
# States in which the controller's command goes to the vehicle.
COMMANDING = frozenset({S.AVOIDING})


def next_state(state: State, event: Event, switches: dict[str, bool]) -> State | None:
    """The state after ``event``, or None when the event changes nothing in this state.

    ``switches`` must hold every switch a guard of the matching rows names (KeyError if not):
    a missing switch is a bug, never "off".
    """
    guarded = GUARDED_FIRST.get((state, event))
    if guarded is not None and switches[guarded[1]]:
        return guarded[0]
    row = TRANSITIONS.get((state, event))
    if row is None:
        return None
    target, guard = row
    if guard is not None and not switches[guard]:
        return None
    return target
