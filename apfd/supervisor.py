"""The supervisor's states and every transition, in one table.

Everything that changes the daemon's state lives here (after h11's ``_state.py``): the
daemon reports *events*; this table says which state follows. A failsafe is a row, not an
``if`` in a task. Rows may carry a guard, the name of a config switch that must be on.
``ACTIONS`` says what the daemon does on entering each state; the daemon has one handler
per action and nothing else decides.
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
    START = "start"  # ready, and the mission asks for a takeoff
    AIRBORNE = "airborne"  # at mission altitude (after takeoff, or found airborne at start)
    AIRBORNE_RESUME = "airborne_resume"  # found airborne at start, on_restart: resume
    MISSION_DONE = "mission_done"
    LANDED = "landed"
    PILOT_OVERRIDE = "pilot_override"  # the mode changed away from ours
    PILOT_HANDBACK = "pilot_handback"  # the pilot selected GUIDED again
    LINK_LOST = "link_lost"
    LINK_BACK = "link_back"
    STOP = "stop"  # SIGTERM / SIGINT
    FAULT = "fault"  # a task died, the watchdog fired, or a command failed for good
    PASSIVE = "passive"


S, E = State, Event
FLYING = (S.TAKING_OFF, S.AVOIDING, S.HOLDING, S.LANDING)

# (state, event) -> (next state, guard). A guard names a config switch that must be true.
TRANSITIONS: dict[tuple[State, Event], tuple[State, str | None]] = {
    (S.CONNECTING, E.CONNECTED): (S.WAITING_GPS, None),
    (S.CONNECTING, E.PASSIVE): (S.PASSIVE, None),
    (S.WAITING_GPS, E.GPS_OK): (S.READY, None),
    (S.READY, E.GPS_BAD): (S.WAITING_GPS, None),
    (S.READY, E.START): (S.TAKING_OFF, None),
    (S.READY, E.AIRBORNE): (S.HOLDING, None),  # restarted in flight: never re-arm, hold
    (S.READY, E.AIRBORNE_RESUME): (S.AVOIDING, None),  # restarted in flight, resume mission
    (S.TAKING_OFF, E.AIRBORNE): (S.AVOIDING, None),
    (S.AVOIDING, E.MISSION_DONE): (S.LANDING, "land_at_end"),
    (S.AVOIDING, E.GPS_BAD): (S.HOLDING, None),
    (S.HOLDING, E.GPS_OK): (S.AVOIDING, "resume_after_gps"),
    (S.LANDING, E.LANDED): (S.LANDED, None),
    (S.HOLDING, E.LANDED): (S.LANDED, None),
    (S.AVOIDING, E.LANDED): (S.LANDED, None),
    (S.PILOT, E.PILOT_HANDBACK): (S.AVOIDING, "resume_after_pilot"),
    (S.PILOT, E.LANDED): (S.LANDED, None),
    (S.LINK_LOST, E.LINK_BACK): (S.HOLDING, None),
    (S.FAILSAFE, E.LANDED): (S.LANDED, None),
}
# Link back with resume configured: the guarded row wins over the plain one above.
GUARDED_FIRST: dict[tuple[State, Event], tuple[State, str]] = {
    (S.LINK_LOST, E.LINK_BACK): (S.AVOIDING, "resume_after_link_loss"),
}
# Events that apply in many states.
for _s in FLYING:
    TRANSITIONS[(_s, E.PILOT_OVERRIDE)] = (S.PILOT, None)
for _s in (*FLYING, S.PILOT, S.READY, S.WAITING_GPS):
    TRANSITIONS[(_s, E.LINK_LOST)] = (S.LINK_LOST, None)
for _s in (*FLYING, S.READY, S.WAITING_GPS):
    TRANSITIONS[(_s, E.FAULT)] = (S.FAILSAFE, None)
for _s in State:
    if _s is not S.STOPPED:
        TRANSITIONS[(_s, E.STOP)] = (S.STOPPED, None)

# What the daemon does on entering a state.
ACTIONS: dict[State, str] = {
    S.CONNECTING: "none",
    S.WAITING_GPS: "none",
    S.READY: "none",
    S.TAKING_OFF: "arm_and_takeoff",
    S.AVOIDING: "start_offboard",
    S.HOLDING: "hold",  # stop offboard streaming, BRAKE/LOITER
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
    """The state after ``event``, or None when the event changes nothing in this state."""
    guarded = GUARDED_FIRST.get((state, event))
    if guarded is not None and switches.get(guarded[1], False):
        return guarded[0]
    row = TRANSITIONS.get((state, event))
    if row is None:
        return None
    target, guard = row
    if guard is not None and not switches.get(guard, False):
        return None
    return target
