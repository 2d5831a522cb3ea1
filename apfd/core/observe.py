"""When an event fires: what telemetry shows at a tick, turned into events for the state table.

Pure (time is an argument). The daemon calls :func:`observe` once per control tick with a
:class:`TelemetrySnapshot`; the events it returns go to :func:`apfd.core.supervisor.next_state`,
which alone says what they mean. :class:`ObserverMemory` is what the observer remembers
between ticks (stale-tick count, since when GPS is good, whether the mode has settled, whether
the start has been decided); the daemon hands it back in on the next tick and renews it with
:meth:`ObserverMemory.entered` on every state change.

Modes are MAVSDK's names for ArduCopter's (GUIDED -> OFFBOARD, BRAKE/LOITER -> HOLD): any
mode outside :data:`EXPECTED_MODES` of the state is the pilot's (or the autopilot's own
failsafe's), and we yield.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from apfd.core.beacon import Status
from apfd.core.supervisor import COMMANDING, Event, State

# Modes the vehicle should show in each state; any other mode is the pilot's: we yield.
EXPECTED_MODES: dict[State, frozenset[str]] = {
    State.TAKING_OFF: frozenset({"OFFBOARD", "TAKEOFF"}),
    State.AVOIDING: frozenset({"OFFBOARD"}),
    State.HOLDING: frozenset({"HOLD", "OFFBOARD"}),
    State.GPS_HOLD: frozenset({"HOLD", "OFFBOARD"}),
    State.FAILSAFE: frozenset({"HOLD", "OFFBOARD"}),
    State.LANDING: frozenset({"LAND"}),
}
OUR_MODES = frozenset({"OFFBOARD", "HOLD"})  # after a link loss: still ours, or taken over
MODE_SETTLE_S = 3.0  # a commanded mode shows in HEARTBEAT within this (MAVSDK note)
STALE_TICKS = 2  # telemetry stale on this many ticks in a row = link lost
LATE_TICK_S = 0.5  # a tick this late follows a stalled loop: judge telemetry next tick
GPS_RECOVER_S = 3.0  # GPS good this long before a GPS hold ends
LANDED_RECENT_S = 5.0  # "on the ground" only from an in-air report at most this old
IDLE = frozenset({State.CONNECTING, State.STOPPED, State.PASSIVE, State.LANDED})  # nothing to observe


@dataclass(frozen=True, slots=True)
class TelemetrySnapshot:
    """What the daemon sees at one tick: the vehicle's telemetry and the loop's own health."""

    connected: bool = False
    position_age_s: float = math.inf  # age of the newest position (inf: never)
    position_finite: bool = False  # the position is a number (not NaN)
    gps_fix: int = 0
    satellites: int = 0
    gps_h_acc_m: float = math.nan  # the receiver's horizontal uncertainty (GPS_RAW_INT h_acc)
    global_position_ok: bool = False  # the autopilot has a position estimate
    home_known: bool = False
    status_known: bool = False  # armed, in-air and mode each reported at least once
    armed: bool = False
    in_air: bool = False
    in_air_age_s: float = math.inf  # age of the newest in-air report
    flight_mode: str = "UNKNOWN"
    lateness_s: float = 0.0  # how late this tick started
    watchdog_fired: bool = False  # the loop watchdog ended the stream since the last tick
    takeoff_sent: bool = False  # the takeoff command of our arm-and-takeoff has gone out


@dataclass(frozen=True, slots=True)
class SafetyRules:
    """The configuration the observer judges by (from ``safety`` and ``mission``)."""

    telemetry_timeout_s: float
    min_gps_fix: int
    min_satellites: int
    max_gps_error_m: float
    shadow: bool = False  # safety.mode: shadow (the pilot flies; modes are theirs)
    takeoff: bool = True  # mission.takeoff
    resume_on_restart: bool = False  # safety.on_restart: resume
    # The saved progress of this very mission stopped short of its end: the last run ended on
    # the ground mid-mission (an autopilot reboot, a failsafe landing). Taking off again by
    # ourselves after an unexplained landing is the wrong guess: the pilot decides.
    mission_interrupted: bool = False


@dataclass(frozen=True, slots=True)
class ObserverMemory:
    """What the observer carries from one tick to the next."""

    state_since_s: float = 0.0  # when the current state was entered
    mode_settled: bool = False  # the state's expected mode has shown since then
    stale_ticks: int = 0  # consecutive ticks without fresh telemetry
    gps_good_since_s: float | None = None
    first_decision: bool = True  # the first READY decides: on the ground, or found airborne

    def entered(self, now_s: float) -> ObserverMemory:
        """The memory on entering a new state at ``now_s``."""
        return replace(self, state_since_s=now_s, mode_settled=False, stale_ticks=0)


def position_usable(tel: TelemetrySnapshot, rules: SafetyRules) -> bool:
    """A fresh 3D fix and a position estimate: good enough to beacon."""
    return (tel.position_age_s < rules.telemetry_timeout_s and tel.gps_fix >= rules.min_gps_fix
            and tel.global_position_ok and tel.position_finite)


def gps_ok(tel: TelemetrySnapshot, rules: SafetyRules) -> bool:
    """Good enough to fly on: usable, enough satellites, and the receiver's own horizontal
    uncertainty within ``max_gps_error_m`` (an unknown one passes)."""
    return (position_usable(tel, rules) and tel.satellites >= rules.min_satellites
            and not tel.gps_h_acc_m > rules.max_gps_error_m)


def observe(tel: TelemetrySnapshot, state: State, memory: ObserverMemory, rules: SafetyRules,
            now_s: float) -> tuple[tuple[Event, ...], ObserverMemory]:
    """The events this tick's telemetry shows in ``state``, and the memory for the next tick."""
    if state in IDLE:
        return (), memory
    if tel.watchdog_fired:
        return ((Event.FAULT,) if state in COMMANDING else ()), memory
    if tel.lateness_s > LATE_TICK_S:
        return (), memory  # the loop was stalled: let the telemetry backlog in before judging the link
    fresh = tel.connected and tel.position_age_s <= rules.telemetry_timeout_s
    memory = replace(memory, stale_ticks=0 if fresh else memory.stale_ticks + 1)
    link_lost = memory.stale_ticks >= STALE_TICKS
    if state is State.WAITING_GPS:
        ready = fresh and gps_ok(tel, rules) and tel.home_known and tel.status_known
        return ((Event.GPS_OK,) if ready else ()), memory
    if state is State.READY:
        if link_lost:
            return (Event.LINK_LOST,), memory
        if not gps_ok(tel, rules):
            return (Event.GPS_BAD,), memory
        return decide_start(tel, memory, rules)
    landed = not tel.in_air and not tel.armed and tel.in_air_age_s < LANDED_RECENT_S
    if state is State.LINK_LOST:
        if not fresh:
            return (), memory
        if landed:
            return (Event.LANDED,), memory
        if tel.flight_mode in OUR_MODES or rules.shadow:
            return (Event.LINK_BACK,), memory
        return (Event.PILOT_OVERRIDE,), memory  # back in a mode that is not ours
    if link_lost:
        return (Event.LINK_LOST,), memory
    if not fresh:
        return (), memory  # one stale tick: wait for the next before calling it a loss
    if landed and state is not State.TAKING_OFF:
        return (Event.LANDED,), memory
    good = gps_ok(tel, rules)
    since_s = (now_s if memory.gps_good_since_s is None else memory.gps_good_since_s) if good else None
    memory = replace(memory, gps_good_since_s=since_s)
    if state is State.GPS_HOLD:
        if good and now_s - since_s >= GPS_RECOVER_S:
            return (Event.GPS_OK,), memory
    elif not good and state in (State.TAKING_OFF, State.AVOIDING):
        return (Event.GPS_BAD,), memory
    if rules.shadow:
        return (), memory  # the pilot flies; modes are theirs
    if state is State.PILOT:
        return ((Event.PILOT_HANDBACK,) if tel.flight_mode == "OFFBOARD" else ()), memory
    expected = EXPECTED_MODES.get(state)
    if expected is None:
        return (), memory
    if tel.flight_mode in expected:
        return (), replace(memory, mode_settled=True)
    if state is State.TAKING_OFF and not tel.takeoff_sent:
        return (), memory  # still arming in the start-up mode
    if memory.mode_settled or now_s - memory.state_since_s > MODE_SETTLE_S:
        return (Event.PILOT_OVERRIDE,), memory
    return (), memory


def decide_start(tel: TelemetrySnapshot, memory: ObserverMemory,
                 rules: SafetyRules) -> tuple[tuple[Event, ...], ObserverMemory]:
    """READY: take off, pick up a vehicle already airborne, or wait for the pilot.

    Restart safety: a vehicle found armed and in the air is never armed or taken off again
    and never landed; in GUIDED it holds (or resumes, ``on_restart: resume``), in any other
    mode it is the pilot's. A takeoff happens only from the first decision, on the ground and
    disarmed: never after a landing, never over a pilot's arming, never when the last run of
    this mission ended on the ground before its end (``rules.mission_interrupted``).
    """
    first = memory.first_decision
    memory = replace(memory, first_decision=False)
    airborne = tel.armed and tel.in_air
    ours = tel.flight_mode == "OFFBOARD" or rules.shadow
    if first and airborne:
        if not ours:
            return (Event.AIRBORNE_PILOT,), memory
        resume = rules.resume_on_restart or rules.shadow
        return ((Event.AIRBORNE_RESUME if resume else Event.AIRBORNE),), memory
    if (first and rules.takeoff and not rules.shadow and not rules.mission_interrupted
            and not tel.armed and not tel.in_air):
        return (Event.START,), memory
    # The pilot takes off; we take over once airborne in GUIDED (or shadow it).
    if airborne and ours:
        return (Event.AIRBORNE_RESUME,), memory
    return (), memory


def found_airborne(tel: TelemetrySnapshot, state: State, memory: ObserverMemory) -> bool:
    """True when this tick's start decision is the first and finds the vehicle in the air
    (a restart in flight: the daemon then picks up the saved mission progress)."""
    return state is State.READY and memory.first_decision and tel.armed and tel.in_air


def beacon_flags(tel: TelemetrySnapshot, state: State, rules: SafetyRules, *, steering: bool,
                 manoeuvring: bool) -> Status:
    """What our beacon says about us. ``steering``: our controller may command at all (not
    passive, not shadow, avoidance on); ``manoeuvring``: the last command was avoiding someone."""
    flags = Status.ARMED if tel.armed else Status(0)
    flags |= Status.IN_AIR if tel.in_air else Status.LANDED
    if gps_ok(tel, rules):
        flags |= Status.GPS_OK
    if state is State.AVOIDING and manoeuvring:
        flags |= Status.AVOIDING
    if state in (State.HOLDING, State.GPS_HOLD, State.FAILSAFE):
        flags |= Status.HOLDING
    # PILOT means "not avoiding": others must not count on us giving way. True whenever our
    # controller is not steering: yielded, passive, shadow, avoidance off, and also holding,
    # failsafe, link lost, taking off or landing.
    if state is not State.AVOIDING or not steering:
        flags |= Status.PILOT
    return flags
