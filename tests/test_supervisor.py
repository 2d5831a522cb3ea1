"""The supervisor table: the happy path, every failsafe row, and guards."""

import pytest

from apfd.core.supervisor import (ACTIONS, COMMANDING, GUARDED_FIRST, SWITCHES, TRANSITIONS, Event, State,
                                  check_guards, next_state)

ALL_OFF = {"land_at_end": True, "resume_after_link_loss": False, "resume_after_pilot": False,
           "resume_after_gps": False}


def walk(events, switches=ALL_OFF, start=State.CONNECTING):
    state = start
    for ev in events:
        nxt = next_state(state, ev, switches)
        if nxt is not None:
            state = nxt
    return state


def test_happy_path():
    path = [Event.CONNECTED, Event.GPS_OK, Event.START, Event.AIRBORNE, Event.MISSION_DONE, Event.LANDED]
    assert walk(path) is State.LANDED


def test_mission_done_without_land_at_end_keeps_flying():
    sw = {**ALL_OFF, "land_at_end": False}
    assert walk([Event.CONNECTED, Event.GPS_OK, Event.START, Event.AIRBORNE, Event.MISSION_DONE], sw) is State.AVOIDING


def test_pilot_override_from_every_flying_state_and_no_handback_by_default():
    for s in (State.TAKING_OFF, State.AVOIDING, State.HOLDING, State.LANDING):
        assert next_state(s, Event.PILOT_OVERRIDE, ALL_OFF) is State.PILOT
    assert next_state(State.PILOT, Event.PILOT_HANDBACK, ALL_OFF) is None
    assert next_state(State.PILOT, Event.PILOT_HANDBACK, {**ALL_OFF, "resume_after_pilot": True}) is State.AVOIDING


def test_link_loss_and_return():
    assert next_state(State.AVOIDING, Event.LINK_LOST, ALL_OFF) is State.LINK_LOST
    assert next_state(State.LINK_LOST, Event.LINK_BACK, ALL_OFF) is State.HOLDING
    assert next_state(State.LINK_LOST, Event.LINK_BACK, {**ALL_OFF, "resume_after_link_loss": True}) is State.AVOIDING


def test_gps_loss_holds():
    # A GPS hold is its own state, so that only it (not a link-loss or restart hold) resumes on GPS.
    assert next_state(State.AVOIDING, Event.GPS_BAD, ALL_OFF) is State.GPS_HOLD
    assert next_state(State.GPS_HOLD, Event.GPS_OK, ALL_OFF) is State.HOLDING
    assert next_state(State.GPS_HOLD, Event.GPS_OK, {**ALL_OFF, "resume_after_gps": True}) is State.AVOIDING
    assert next_state(State.HOLDING, Event.GPS_OK, {**ALL_OFF, "resume_after_gps": True}) is None


def test_restart_in_flight_never_takes_off_again():
    assert next_state(State.READY, Event.AIRBORNE, ALL_OFF) is State.HOLDING
    assert next_state(State.READY, Event.AIRBORNE_RESUME, ALL_OFF) is State.AVOIDING
    assert next_state(State.HOLDING, Event.START, ALL_OFF) is None


def test_stop_from_everywhere_and_fault_holds():
    for s in State:
        if s is not State.STOPPED:
            assert next_state(s, Event.STOP, ALL_OFF) is State.STOPPED
    assert next_state(State.AVOIDING, Event.FAULT, ALL_OFF) is State.FAILSAFE
    assert ACTIONS[State.FAILSAFE] == "hold"


def test_only_avoiding_commands_and_every_state_has_an_action():
    assert COMMANDING == {State.AVOIDING}
    assert set(ACTIONS) == set(State)
    assert all(isinstance(k[0], State) and isinstance(k[1], Event) for k in TRANSITIONS)


def test_every_guard_names_a_known_switch():
    guards = {g for _, g in [*TRANSITIONS.values(), *GUARDED_FIRST.values()] if g is not None}
    assert guards == SWITCHES
    check_guards(TRANSITIONS, GUARDED_FIRST)


def test_a_misspelt_guard_is_refused_not_read_as_off():
    with pytest.raises(ValueError, match="resume_after_pilott"):
        check_guards({(State.PILOT, Event.PILOT_HANDBACK): (State.AVOIDING, "resume_after_pilott")})


def test_a_missing_switch_is_an_error_not_off():
    with pytest.raises(KeyError):
        next_state(State.PILOT, Event.PILOT_HANDBACK, {"land_at_end": True})
    with pytest.raises(KeyError):
        next_state(State.LINK_LOST, Event.LINK_BACK, {})
