"""When each failsafe fires (apfd.core.observe) and what follows (the table), on a fake clock.

The same decisions the full-stack tests in test_failsafes.py prove through MAVSDK and the fake
autopilot, here in milliseconds: a telemetry snapshot per 10 Hz tick, the observer's events
fed through :func:`apfd.core.supervisor.next_state`, exactly as the daemon does.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from apfd.core.beacon import Status
from apfd.core.observe import (GPS_RECOVER_S, MODE_SETTLE_S, ObserverMemory, SafetyRules, TelemetrySnapshot,
                               beacon_flags, found_airborne, gps_ok, observe, position_usable)
from apfd.core.supervisor import Event, State, next_state

RULES = SafetyRules(telemetry_timeout_s=1.0, min_gps_fix=3, min_satellites=6, max_gps_error_m=10.0)
ALL_OFF = {"land_at_end": True, "resume_after_link_loss": False, "resume_after_pilot": False,
           "resume_after_gps": False}
# Flying in GUIDED, good GPS, fresh telemetry.
FLYING = TelemetrySnapshot(connected=True, position_age_s=0.05, position_finite=True, gps_fix=3, satellites=10,
                           gps_h_acc_m=1.5, global_position_ok=True, home_known=True, status_known=True,
                           armed=True, in_air=True, in_air_age_s=0.2, flight_mode="OFFBOARD", takeoff_sent=True)
ON_GROUND = replace(FLYING, armed=False, in_air=False, flight_mode="HOLD", takeoff_sent=False)
STALE = replace(FLYING, position_age_s=2.0)
NO_FIX = replace(FLYING, gps_fix=1)
PERIOD_S = 0.1


class Sim:
    """The daemon's loop without the daemon: one observe() per tick, events through the table."""

    def __init__(self, state: State, rules: SafetyRules = RULES, switches: dict | None = None,
                 t_s: float = 100.0, memory: ObserverMemory | None = None) -> None:
        self.state, self.rules, self.t_s = state, rules, t_s
        self.switches = {**ALL_OFF, **(switches or {})}
        self.memory = (memory or ObserverMemory()).entered(t_s)
        self.events: list[Event] = []
        self.states = [state]
        self.entered_s = [t_s]  # when each of ``states`` was entered

    def tick(self, tel: TelemetrySnapshot) -> tuple[Event, ...]:
        self.t_s += PERIOD_S
        events, self.memory = observe(tel, self.state, self.memory, self.rules, self.t_s)
        for event in events:
            self.events.append(event)
            target = next_state(self.state, event, self.switches)
            if target is not None and target is not self.state:
                self.state = target
                self.states.append(target)
                self.entered_s.append(self.t_s)
                self.memory = self.memory.entered(self.t_s)
        return events

    def run(self, tel: TelemetrySnapshot, seconds: float) -> None:
        for _ in range(round(seconds / PERIOD_S)):
            self.tick(tel)


# --- link ---------------------------------------------------------------------------------

def test_one_stale_tick_is_not_a_link_loss_two_are():
    sim = Sim(State.AVOIDING)
    assert sim.tick(STALE) == ()
    assert sim.tick(FLYING) == ()  # fresh again: the count starts over
    assert sim.tick(STALE) == ()
    assert sim.tick(STALE) == (Event.LINK_LOST,)
    assert sim.state is State.LINK_LOST


def test_disconnect_counts_as_stale():
    sim = Sim(State.HOLDING)
    sim.run(replace(FLYING, connected=False, flight_mode="HOLD"), 0.2)
    assert sim.state is State.LINK_LOST


@pytest.mark.parametrize(("resume", "back"), [(False, State.HOLDING), (True, State.AVOIDING)])
def test_link_back_holds_or_resumes_when_configured(resume, back):
    sim = Sim(State.AVOIDING, switches={"resume_after_link_loss": resume})
    sim.run(STALE, 4.0)
    assert sim.state is State.LINK_LOST
    sim.tick(FLYING)
    assert sim.state is back


def test_link_back_in_a_mode_not_ours_yields_and_back_on_the_ground_is_landed():
    sim = Sim(State.LINK_LOST)
    sim.tick(replace(FLYING, flight_mode="RTL"))
    assert sim.state is State.PILOT
    sim = Sim(State.LINK_LOST)
    sim.tick(replace(ON_GROUND, in_air_age_s=0.5))
    assert sim.state is State.LANDED


def test_link_back_in_shadow_is_ours_whatever_the_mode():
    sim = Sim(State.LINK_LOST, rules=replace(RULES, shadow=True))
    sim.tick(replace(FLYING, flight_mode="POSCTL"))
    assert sim.events == [Event.LINK_BACK]


def test_a_late_tick_judges_nothing():
    # After a stall the telemetry backlog is still queued: stale-looking, but not a loss.
    sim = Sim(State.AVOIDING)
    for _ in range(5):
        assert sim.tick(replace(STALE, lateness_s=0.6)) == ()
    assert sim.memory.stale_ticks == 0


def test_on_the_ground_ready_a_link_loss_waits_for_gps_again():
    sim = Sim(State.READY, memory=ObserverMemory(first_decision=False))
    sim.run(replace(STALE, armed=False, in_air=False), 0.2)
    assert sim.state is State.WAITING_GPS


# --- GPS ----------------------------------------------------------------------------------

def test_gps_rules():
    assert gps_ok(FLYING, RULES)
    assert not gps_ok(NO_FIX, RULES)
    assert not gps_ok(replace(FLYING, satellites=5), RULES)
    assert not gps_ok(replace(FLYING, gps_h_acc_m=10.5), RULES)
    assert gps_ok(replace(FLYING, gps_h_acc_m=math.nan), RULES)  # not reported: the fix decides
    assert not gps_ok(replace(FLYING, global_position_ok=False), RULES)
    assert not gps_ok(replace(FLYING, position_finite=False), RULES)
    # Beaconing needs less: a usable position, whatever the satellites or accuracy.
    assert position_usable(replace(FLYING, satellites=4, gps_h_acc_m=30.0), RULES)
    assert not position_usable(replace(FLYING, position_age_s=1.0), RULES)  # strictly fresher


def test_gps_loss_holds_and_needs_three_good_seconds_to_end_the_gps_hold():
    sim = Sim(State.AVOIDING)
    sim.tick(NO_FIX)
    assert sim.state is State.GPS_HOLD
    sim.run(replace(NO_FIX, flight_mode="HOLD"), 4.0)
    assert sim.state is State.GPS_HOLD
    back = replace(FLYING, flight_mode="HOLD")
    sim.run(back, GPS_RECOVER_S - 0.2)
    assert sim.state is State.GPS_HOLD  # not good for long enough yet
    sim.run(back, 0.4)
    assert sim.state is State.HOLDING  # a plain hold: no resume by default
    assert sim.events == [Event.GPS_BAD, Event.GPS_OK]


def test_gps_degraded_holds_then_resumes_when_configured():
    sim = Sim(State.AVOIDING, switches={"resume_after_gps": True})
    sim.tick(replace(FLYING, gps_h_acc_m=15.0))
    assert sim.state is State.GPS_HOLD
    sim.run(replace(FLYING, flight_mode="HOLD", gps_h_acc_m=15.0), 2.0)
    sim.tick(replace(FLYING, flight_mode="HOLD"))
    good_since = sim.t_s
    sim.run(replace(FLYING, flight_mode="HOLD"), 4.0)
    assert sim.state is State.AVOIDING
    assert GPS_RECOVER_S - 1e-9 <= sim.entered_s[-1] - good_since <= GPS_RECOVER_S + PERIOD_S + 1e-9
    assert sim.events == [Event.GPS_BAD, Event.GPS_OK]


def test_a_bad_gps_tick_restarts_the_recovery_clock():
    sim = Sim(State.GPS_HOLD, switches={"resume_after_gps": True})
    hold = replace(FLYING, flight_mode="HOLD")
    sim.run(hold, 2.5)
    sim.tick(replace(hold, gps_fix=2))
    sim.run(hold, 2.5)
    assert sim.state is State.GPS_HOLD
    sim.run(hold, 0.7)
    assert sim.state is State.AVOIDING


def test_gps_bad_while_holding_for_another_reason_changes_nothing():
    sim = Sim(State.HOLDING)
    sim.run(replace(NO_FIX, flight_mode="HOLD"), 2.0)
    assert sim.events == []


# --- the pilot ----------------------------------------------------------------------------

def test_mode_change_while_avoiding_yields_at_once_once_settled():
    sim = Sim(State.AVOIDING)
    sim.tick(FLYING)  # GUIDED shows: settled
    assert sim.tick(replace(FLYING, flight_mode="POSCTL")) == (Event.PILOT_OVERRIDE,)
    assert sim.state is State.PILOT


def test_a_mode_not_yet_settled_gets_the_settle_time():
    sim = Sim(State.AVOIDING)
    loiter = replace(FLYING, flight_mode="HOLD")  # our GUIDED request not in HEARTBEAT yet
    sim.run(loiter, MODE_SETTLE_S - 0.1)
    assert sim.state is State.AVOIDING
    sim.run(loiter, 0.3)
    assert sim.state is State.PILOT


def test_taking_off_no_override_before_the_takeoff_is_sent():
    sim = Sim(State.TAKING_OFF)
    sim.run(replace(ON_GROUND, armed=True, flight_mode="HOLD"), 2 * MODE_SETTLE_S)
    assert sim.events == []
    sim.run(replace(ON_GROUND, armed=True, flight_mode="HOLD", takeoff_sent=True), MODE_SETTLE_S + 0.2)
    assert sim.events == [Event.PILOT_OVERRIDE]


@pytest.mark.parametrize(("resume", "after"), [(False, State.PILOT), (True, State.AVOIDING)],
                         ids=["stays_yielded", "resumes"])
def test_pilot_hands_back_guided_resumes_only_when_configured(resume, after):
    sim = Sim(State.AVOIDING, switches={"resume_after_pilot": resume})
    sim.tick(FLYING)
    sim.tick(replace(FLYING, flight_mode="HOLD"))
    assert sim.state is State.PILOT
    sim.run(replace(FLYING, flight_mode="HOLD"), 1.0)
    sim.run(FLYING, 1.0)  # GUIDED again
    assert sim.state is after


def test_shadow_never_yields_on_a_mode():
    sim = Sim(State.AVOIDING, rules=replace(RULES, shadow=True))
    sim.run(replace(FLYING, flight_mode="POSCTL"), 5.0)
    assert sim.events == []


def test_landed_while_flying_but_not_before_the_climb():
    sim = Sim(State.AVOIDING)
    sim.tick(replace(ON_GROUND, flight_mode="OFFBOARD"))
    assert sim.state is State.LANDED
    sim = Sim(State.TAKING_OFF)
    sim.run(replace(ON_GROUND, flight_mode="OFFBOARD"), 1.0)
    assert sim.events == []
    # An in-air report older than 5 s does not prove a landing.
    sim = Sim(State.HOLDING)
    sim.tick(replace(ON_GROUND, flight_mode="HOLD", in_air_age_s=6.0))
    assert sim.state is State.HOLDING


# --- the loop stalls -----------------------------------------------------------------------

def test_watchdog_fire_is_a_fault_only_while_commanding():
    sim = Sim(State.AVOIDING)
    assert sim.tick(replace(FLYING, watchdog_fired=True)) == (Event.FAULT,)
    assert sim.state is State.FAILSAFE
    sim = Sim(State.HOLDING)
    assert sim.tick(replace(FLYING, flight_mode="HOLD", watchdog_fired=True)) == ()


def test_nothing_is_observed_in_idle_states():
    for state in (State.CONNECTING, State.STOPPED, State.PASSIVE, State.LANDED):
        sim = Sim(state)
        sim.run(replace(STALE, watchdog_fired=True), 1.0)
        sim.run(FLYING, 1.0)
        assert sim.events == [], state


# --- start: waiting for GPS, then the start decision ----------------------------------------

def test_waiting_for_gps_until_fix_home_and_status_are_known():
    for missing in ({"home_known": False}, {"status_known": False}, {"gps_fix": 2}, {"position_age_s": 2.0}):
        sim = Sim(State.WAITING_GPS)
        sim.run(replace(ON_GROUND, **missing), 1.0)
        assert sim.state is State.WAITING_GPS, missing
    sim = Sim(State.WAITING_GPS)
    sim.tick(ON_GROUND)
    assert sim.state is State.READY


def test_ready_on_the_ground_takes_off_from_the_first_decision_only():
    sim = Sim(State.READY)
    sim.tick(ON_GROUND)
    assert sim.events == [Event.START] and sim.state is State.TAKING_OFF
    again = Sim(State.READY, memory=ObserverMemory(first_decision=False))
    again.run(ON_GROUND, 2.0)  # after a landing: never a second takeoff
    assert again.events == []


def test_ready_never_takes_off_over_a_pilots_arming_nor_without_takeoff_nor_in_shadow():
    for tel, rules in ((replace(ON_GROUND, armed=True), RULES), (ON_GROUND, replace(RULES, takeoff=False)),
                       (ON_GROUND, replace(RULES, shadow=True)),
                       (ON_GROUND, replace(RULES, mission_interrupted=True))):
        sim = Sim(State.READY, rules=rules)
        sim.run(tel, 1.0)
        assert Event.START not in sim.events


@pytest.mark.parametrize(("mode", "rules", "event", "state"), [
    ("OFFBOARD", RULES, Event.AIRBORNE, State.HOLDING),
    ("OFFBOARD", replace(RULES, resume_on_restart=True), Event.AIRBORNE_RESUME, State.AVOIDING),
    ("POSCTL", replace(RULES, resume_on_restart=True), Event.AIRBORNE_PILOT, State.PILOT),
    ("POSCTL", replace(RULES, shadow=True), Event.AIRBORNE_RESUME, State.AVOIDING),
])
def test_restart_found_airborne(mode, rules, event, state):
    sim = Sim(State.READY, rules=rules)
    tel = replace(FLYING, flight_mode=mode)
    assert found_airborne(tel, sim.state, sim.memory)
    sim.tick(tel)
    assert sim.events == [event] and sim.state is state


def test_pilot_takes_off_and_we_take_over_once_airborne_in_guided():
    sim = Sim(State.READY, rules=replace(RULES, takeoff=False))
    sim.run(ON_GROUND, 0.5)
    sim.run(replace(FLYING, flight_mode="POSCTL"), 0.5)  # the pilot flies it up
    assert sim.state is State.READY
    sim.tick(FLYING)  # and selects GUIDED
    assert sim.events == [Event.AIRBORNE_RESUME] and sim.state is State.AVOIDING
    assert not found_airborne(FLYING, State.READY, sim.memory)  # not a restart: progress from 0


def test_ready_gps_bad_waits_for_gps_again():
    sim = Sim(State.READY)
    sim.tick(replace(ON_GROUND, satellites=3))
    assert sim.state is State.WAITING_GPS


# --- what our beacon says about us ----------------------------------------------------------

def test_beacon_flags_while_avoiding_and_manoeuvring():
    f = beacon_flags(FLYING, State.AVOIDING, RULES, steering=True, manoeuvring=True)
    assert f == Status.ARMED | Status.IN_AIR | Status.GPS_OK | Status.AVOIDING


@pytest.mark.parametrize("state", [s for s in State if s is not State.AVOIDING])
def test_beacon_says_not_avoiding_whenever_our_controller_is_not_steering(state):
    assert beacon_flags(FLYING, state, RULES, steering=True, manoeuvring=True) & Status.PILOT
    assert not beacon_flags(FLYING, state, RULES, steering=True, manoeuvring=True) & Status.AVOIDING


def test_beacon_flags_passive_shadow_or_avoidance_off_and_holds():
    assert beacon_flags(FLYING, State.AVOIDING, RULES, steering=False, manoeuvring=True) & Status.PILOT
    for state in (State.HOLDING, State.GPS_HOLD, State.FAILSAFE):
        assert beacon_flags(FLYING, state, RULES, steering=True, manoeuvring=False) & Status.HOLDING
    ground = beacon_flags(replace(ON_GROUND, gps_fix=2), State.READY, RULES, steering=True, manoeuvring=False)
    assert ground == Status.LANDED | Status.PILOT
