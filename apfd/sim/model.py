"""The one multirotor model: a point mass that flies like ArduCopter's position controller.

Pure and clock-free: every function takes values and returns values; time enters only as
``dt_s``. The fake autopilot (:mod:`apfd.sim.fakeap`) and the fast simulator both step this
model, so the two can never drift apart.

Frame: NED about the mission origin (north, east, down; metres, seconds). The ground is the
plane ``down_m == 0`` (flat terrain at the origin's altitude); altitude is ``-down_m``.

What is modelled (ArduCopter behaviour, parameters named after ArduPilot's):

* Horizontal velocity follows its target with a first-order lag (``vel_tc_s``) *and* an
  acceleration limit (``WPNAV_ACCEL``); horizontal speed never exceeds ``WPNAV_SPEED``.
* Vertical speed: climb at most ``PILOT_SPEED_UP``, descend at most ``WPNAV_SPEED_DN``,
  vertical acceleration ``WPNAV_ACCEL_Z``; altitude holds use ArduPilot's square-root
  controller (``PSC_POSZ_P``).
* Modes (:class:`Mode`, ArduCopter numbers):

  - GUIDED: on the ground, waits for :func:`takeoff`; in the air, holds position until a
    velocity setpoint arrives (:func:`set_velocity_setpoint`), then flies it. A setpoint not
    refreshed within ``GUID_TIMEOUT`` is dropped: the vehicle brakes to a hover at
    ``WPNAV_ACCEL`` and holds its altitude. A setpoint during the takeoff climb ends the
    takeoff (as ArduCopter switches guided sub-mode), so wait for the altitude first.
  - BRAKE: stops at ``BRAKE_DECEL_M_S2`` (ArduCopter's fixed 7.5 m/s²) and holds.
  - LOITER, POSHOLD and the pilot modes (STABILIZE, ACRO, ALT_HOLD, with sticks centred):
    stop at ``LOIT_BRK_ACCEL`` and hold position and altitude.
  - LAND: stop horizontally, descend at ``LAND_SPEED_HIGH`` (0 = ``WPNAV_SPEED_DN``) above
    ``LAND_ALT_LOW`` and at ``LAND_SPEED`` below; touchdown disarms.
  - RTL (and SMART_RTL, flown as RTL): climb to ``RTL_ALT`` if lower, fly straight home at
    ``RTL_SPEED`` (0 = ``WPNAV_SPEED``), hover ``RTL_LOIT_TIME``, then land as LAND.

* Touchdown in any other mode leaves the vehicle landed and armed; it disarms itself after
  ``DISARM_DELAY`` on the ground, as ArduCopter does.
* Home is set where the vehicle arms (ArduPilot sets home on arming).
* Yaw turns towards a setpoint's yaw at ``ATC_SLEW_YAW``; otherwise it is held.

Not modelled: wind, attitude dynamics, terrain, battery sag, forced disarm in flight, position
targets (only velocity setpoints).

GPS error (:class:`GpsError`): a horizontal offset that wanders slowly (two cascaded
first-order Gauss-Markov stages, time constant ``tau_s``) and never leaves its radius. It is a value: its
pseudo-random generator state is an ``int`` inside it (splitmix64, seeded from ``seed``), so
the same seed and the same sequence of ``dt_s`` give the same errors, and a snapshot is a
plain copy. The reported position is truth plus that offset (:func:`gps_reading`); the
truth is always :class:`VehicleState` itself.

Speed: plain floats, slots dataclasses built positionally, no numpy; :func:`step` on a parked
vehicle returns its argument unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import NamedTuple

__all__ = [
    "Mode",
    "VehicleParams",
    "VehicleState",
    "Result",
    "LandedState",
    "GpsError",
    "GpsReading",
    "DEFAULT_PARAMS",
    "POSITION_MODES",
    "SUPPORTED_MODES",
    "initial_state",
    "step",
    "arm",
    "disarm",
    "takeoff",
    "set_mode",
    "set_velocity_setpoint",
    "landed_state",
    "gps_error",
    "advance_gps_error",
    "gps_reading",
]


class Mode(IntEnum):
    """ArduCopter flight modes, with ArduCopter's custom-mode numbers."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21


#: Modes the model can fly; :func:`set_mode` refuses the others (AUTO needs a mission, ...).
SUPPORTED_MODES: frozenset[int] = frozenset(
    {
        Mode.STABILIZE,
        Mode.ACRO,
        Mode.ALT_HOLD,
        Mode.GUIDED,
        Mode.LOITER,
        Mode.RTL,
        Mode.LAND,
        Mode.POSHOLD,
        Mode.BRAKE,
        Mode.SMART_RTL,
    }
)

#: Modes ArduCopter only enters with a position estimate (the fake autopilot checks this).
POSITION_MODES: frozenset[int] = frozenset(
    {
        Mode.AUTO,
        Mode.GUIDED,
        Mode.LOITER,
        Mode.RTL,
        Mode.CIRCLE,
        Mode.DRIFT,
        Mode.POSHOLD,
        Mode.BRAKE,
        Mode.THROW,
        Mode.AVOID_ADSB,
        Mode.SMART_RTL,
    }
)

# ArduCopter refuses to arm in these (Mode::allows_arming() is false).
_NOT_ARMABLE: frozenset[int] = frozenset(
    {Mode.AUTO, Mode.RTL, Mode.CIRCLE, Mode.LAND, Mode.BRAKE, Mode.AVOID_ADSB, Mode.SMART_RTL}
)
_RTL_MODES: frozenset[int] = frozenset({Mode.RTL, Mode.SMART_RTL})

# RTL phases.
RTL_CLIMB, RTL_RETURN, RTL_LOITER, RTL_LAND = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """ArduCopter parameters that shape the flight, in SI units (ArduPilot's default in brackets).

    Each field is named after its ArduPilot parameter, with the unit appended where ours
    (SI) differs from ArduPilot's (cm, cm/s, ms, cdeg/s): ``WPNAV_SPEED_M_S`` is WPNAV_SPEED.
    """

    #: WPNAV_SPEED [1000 cm/s]: horizontal speed limit in GUIDED / RTL.
    WPNAV_SPEED_M_S: float = 10.0
    #: WPNAV_ACCEL [250 cm/s²]: horizontal acceleration limit in GUIDED / RTL / LAND.
    WPNAV_ACCEL_M_S2: float = 2.5
    #: WPNAV_SPEED_DN [150 cm/s]: descent speed limit.
    WPNAV_SPEED_DN_M_S: float = 1.5
    #: PILOT_SPEED_UP [250 cm/s]: climb speed limit (takeoff and setpoints).
    PILOT_SPEED_UP_M_S: float = 2.5
    #: WPNAV_ACCEL_Z [100 cm/s²]: vertical acceleration limit.
    WPNAV_ACCEL_Z_M_S2: float = 1.0
    #: PSC_POSZ_P [1.0 1/s]: altitude-hold gain of the square-root controller.
    PSC_POSZ_P: float = 1.0
    #: PSC_POSXY_P [1.0 1/s]: horizontal position gain (RTL's approach to home).
    PSC_POSXY_P: float = 1.0
    #: LOIT_BRK_ACCEL [250 cm/s²]: braking in LOITER, POSHOLD and the pilot modes.
    LOIT_BRK_ACCEL_M_S2: float = 2.5
    #: BRAKE mode's deceleration (ArduCopter's fixed BRAKE_MODE_DECEL_RATE, 750 cm/s²).
    BRAKE_DECEL_M_S2: float = 7.5
    #: LAND_SPEED [50 cm/s]: final descent speed below LAND_ALT_LOW.
    LAND_SPEED_M_S: float = 0.5
    #: LAND_SPEED_HIGH [0 cm/s]: descent above LAND_ALT_LOW; 0 means WPNAV_SPEED_DN.
    LAND_SPEED_HIGH_M_S: float = 0.0
    #: LAND_ALT_LOW [1000 cm]: altitude below which LAND slows to LAND_SPEED.
    LAND_ALT_LOW_M: float = 10.0
    #: GUID_TIMEOUT [3 s]: a GUIDED velocity setpoint older than this is dropped.
    GUID_TIMEOUT: float = 3.0
    #: RTL_ALT [1500 cm]: RTL climbs to this altitude first if it is lower.
    RTL_ALT_M: float = 15.0
    #: RTL_SPEED [0 cm/s]: RTL's horizontal speed; 0 means WPNAV_SPEED.
    RTL_SPEED_M_S: float = 0.0
    #: RTL_LOIT_TIME [5000 ms]: hover over home before the final descent.
    RTL_LOIT_TIME_S: float = 5.0
    #: DISARM_DELAY [10 s]: armed and landed this long, the vehicle disarms itself (0 = never).
    DISARM_DELAY: float = 10.0
    #: ATC_SLEW_YAW [6000 cdeg/s]: yaw rate limit towards a setpoint's yaw.
    ATC_SLEW_YAW_DEG_S: float = 60.0
    #: Model only (no ArduPilot parameter): time constant of the velocity lag, standing in
    #: for ArduCopter's jerk limiting and attitude response.
    vel_tc_s: float = 0.5
    #: Model only: time constant of the vertical velocity lag.
    vel_z_tc_s: float = 0.3


DEFAULT_PARAMS = VehicleParams()


@dataclass(slots=True)
class VehicleState:
    """The true state of one vehicle, NED about the mission origin.

    A value by convention: no function here mutates a state, each returns a new one. (Not
    ``frozen=True``: a frozen dataclass takes ten times longer to build, 3.4 µs instead of
    0.3 µs for these 24 fields, and building states is most of :func:`step`'s cost.)

    ``sp_*`` is the last GUIDED velocity setpoint and ``sp_age_s`` its age (``inf`` when
    there is none); ``guided_velocity`` tells whether GUIDED is flying it (else it holds).
    ``target_down_m`` is the altitude that hold modes and the takeoff climb aim for.
    ``home_*`` is where the vehicle armed. ``rtl_phase``/``phase_s``: RTL's stage and time in
    it. ``ground_s``: time spent armed on the ground (for DISARM_DELAY).
    """

    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    yaw_deg: float = 0.0
    mode: int = Mode.STABILIZE
    armed: bool = False
    landed: bool = True
    taking_off: bool = False
    guided_velocity: bool = False
    sp_vn_m_s: float = 0.0
    sp_ve_m_s: float = 0.0
    sp_vd_m_s: float = 0.0
    sp_yaw_deg: float | None = None
    sp_age_s: float = math.inf
    target_down_m: float = 0.0
    home_north_m: float = 0.0
    home_east_m: float = 0.0
    home_down_m: float = 0.0
    rtl_phase: int = RTL_CLIMB
    phase_s: float = 0.0
    ground_s: float = 0.0

    @property
    def in_air(self) -> bool:
        """True once off the ground (the takeoff climb counts)."""
        return not self.landed

    @property
    def altitude_m(self) -> float:
        """Height above the ground plane (``-down_m``)."""
        return -self.down_m

    @property
    def speed_m_s(self) -> float:
        """Horizontal ground speed."""
        return math.hypot(self.vn_m_s, self.ve_m_s)


class Result(NamedTuple):
    """The outcome of a command: the new state, and why it was refused (``None`` = accepted)."""

    state: VehicleState
    refused: str | None = None

    @property
    def accepted(self) -> bool:
        return self.refused is None


class LandedState(IntEnum):
    """MAV_LANDED_STATE values (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


def initial_state(
    north_m: float = 0.0, east_m: float = 0.0, yaw_deg: float = 0.0, mode: int = Mode.STABILIZE
) -> VehicleState:
    """A disarmed vehicle parked on the ground at (north_m, east_m), home there too."""
    return VehicleState(
        north_m=north_m,
        east_m=east_m,
        yaw_deg=yaw_deg % 360.0,
        mode=int(mode),
        home_north_m=north_m,
        home_east_m=east_m,
    )


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------


def arm(state: VehicleState) -> Result:
    """Arm on the ground; home is set here. Refused in flight or in a non-armable mode.

    Pre-arm checks that need sensors (position estimate) belong to the autopilot, not here.
    """
    if state.armed:
        return Result(state, "Already armed")
    if not state.landed:
        return Result(state, "Arm: not landed")
    if state.mode in _NOT_ARMABLE:
        return Result(state, "Arm: Mode not armable")
    return Result(
        replace(
            state,
            armed=True,
            ground_s=0.0,
            home_north_m=state.north_m,
            home_east_m=state.east_m,
            home_down_m=state.down_m,
        )
    )


def disarm(state: VehicleState) -> Result:
    """Disarm on the ground. In flight it is refused (a forced disarm is not modelled)."""
    if not state.armed:
        return Result(state)
    if not state.landed:
        return Result(state, "Disarm: vehicle in the air")
    return Result(replace(state, armed=False, taking_off=False, ground_s=0.0))


def takeoff(state: VehicleState, altitude_m: float) -> Result:
    """Climb to ``altitude_m`` above the ground (GUIDED, armed, on the ground)."""
    if not math.isfinite(altitude_m) or altitude_m <= 0.0:
        return Result(state, "Takeoff: bad altitude")
    if state.mode != Mode.GUIDED:
        return Result(state, "Takeoff: not in GUIDED")
    if not state.armed:
        return Result(state, "Takeoff: not armed")
    if not state.landed:
        return Result(state, "Takeoff: already flying")
    return Result(
        replace(
            state,
            landed=False,
            taking_off=True,
            guided_velocity=False,
            sp_age_s=math.inf,
            target_down_m=-altitude_m,
            ground_s=0.0,
        )
    )


def set_mode(state: VehicleState, mode: int) -> Result:
    """Switch flight mode. The same mode again is a no-op (as ArduCopter does).

    Entering a mode resets what it flies: GUIDED and the hold modes hold the current
    altitude, RTL starts with its climb, GUIDED forgets any old setpoint.
    """
    try:
        mode = Mode(mode)
    except ValueError:
        return Result(state, f"Unknown mode {mode}")
    if mode not in SUPPORTED_MODES:
        return Result(state, f"Mode {mode.name} not supported")
    if mode == state.mode:
        return Result(state)
    return Result(
        replace(
            state,
            mode=int(mode),
            taking_off=False,
            guided_velocity=False,
            sp_age_s=math.inf,
            target_down_m=state.down_m,
            rtl_phase=RTL_CLIMB,
            phase_s=0.0,
        )
    )


def set_velocity_setpoint(
    state: VehicleState,
    vn_m_s: float,
    ve_m_s: float,
    vd_m_s: float,
    yaw_deg: float | None = None,
) -> Result:
    """A GUIDED velocity setpoint (NED, m/s; yaw in degrees or ``None`` to keep the heading).

    Ignored outside GUIDED (ArduCopter drops SET_POSITION_TARGET_* then). On the ground it is
    stored but the vehicle stays put until :func:`takeoff`.
    """
    if state.mode != Mode.GUIDED:
        return Result(state, "Setpoint: not in GUIDED")
    if not (math.isfinite(vn_m_s) and math.isfinite(ve_m_s) and math.isfinite(vd_m_s)):
        return Result(state, "Setpoint: not finite")
    if yaw_deg is not None:
        yaw_deg = yaw_deg % 360.0 if math.isfinite(yaw_deg) else None
    s = state
    # Built field by field, not with dataclasses.replace: this is the hot command (the fast
    # engine sends one per vehicle per tick) and replace() costs several times more.
    return Result(
        VehicleState(
            s.north_m, s.east_m, s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s, s.yaw_deg, s.mode,
            s.armed, s.landed, False, not s.landed, vn_m_s, ve_m_s, vd_m_s, yaw_deg, 0.0,
            s.target_down_m, s.home_north_m, s.home_east_m, s.home_down_m, s.rtl_phase,
            s.phase_s, s.ground_s,
        )  # fmt: skip
    )


def landed_state(state: VehicleState) -> LandedState:
    """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
    if state.landed:
        return LandedState.ON_GROUND
    if state.taking_off:
        return LandedState.TAKEOFF
    if state.mode == Mode.LAND or (state.mode in _RTL_MODES and state.rtl_phase == RTL_LAND):
        return LandedState.LANDING
    return LandedState.IN_AIR


# --------------------------------------------------------------------------------------------
# Dynamics
# --------------------------------------------------------------------------------------------


def _sqrt_controller(error: float, p: float, accel: float) -> float:
    """ArduPilot's sqrt controller: linear near the target, constant deceleration further out."""
    linear_dist = accel / (p * p)
    if error > linear_dist:
        return math.sqrt(2.0 * accel * (error - 0.5 * linear_dist))
    if error < -linear_dist:
        return -math.sqrt(2.0 * accel * (-error - 0.5 * linear_dist))
    return error * p


def step(state: VehicleState, params: VehicleParams, dt_s: float) -> VehicleState:
    """Advance the vehicle by ``dt_s`` seconds (any dt up to about ``vel_tc_s`` is fine)."""
    if dt_s <= 0.0:
        return state
    if state.landed:
        if not state.armed:
            return state  # parked: nothing moves, nothing ages that matters
        if not state.taking_off:
            return _step_on_ground(state, params, dt_s)

    p = params
    mode = state.mode
    down = state.down_m
    alt = -down
    sp_age = state.sp_age_s + dt_s
    rtl_phase = state.rtl_phase
    phase_s = state.phase_s + dt_s
    target_down = state.target_down_m
    taking_off = state.taking_off
    guided_velocity = state.guided_velocity
    yaw = state.yaw_deg
    speed_up = p.PILOT_SPEED_UP_M_S
    speed_dn = p.WPNAV_SPEED_DN_M_S
    landing = False

    # --- targets for this mode: horizontal velocity (tn, te), accel limit, vertical speed ---
    tn = te = 0.0
    accel_h = p.LOIT_BRK_ACCEL_M_S2
    vd_target: float | None = None  # None: hold target_down with the sqrt controller
    if mode == Mode.GUIDED:
        accel_h = p.WPNAV_ACCEL_M_S2
        if guided_velocity:
            if sp_age <= p.GUID_TIMEOUT:
                tn, te, vd_target = state.sp_vn_m_s, state.sp_ve_m_s, state.sp_vd_m_s
                target_down = down  # so that a timeout holds the altitude reached
                if state.sp_yaw_deg is not None:
                    yaw = _slew_yaw(yaw, state.sp_yaw_deg, p.ATC_SLEW_YAW_DEG_S * dt_s)
            else:
                guided_velocity = False  # dropped: brake and hold here
                target_down = down
    elif mode == Mode.BRAKE:
        accel_h = p.BRAKE_DECEL_M_S2
    elif mode == Mode.LAND:
        accel_h = p.WPNAV_ACCEL_M_S2
        landing = True
    elif mode in _RTL_MODES:
        accel_h = p.WPNAV_ACCEL_M_S2
        if rtl_phase == RTL_CLIMB:
            # target_down_m is the altitude at mode entry: climb to RTL_ALT only if lower.
            target_down = min(target_down, -p.RTL_ALT_M)
            if abs(down - target_down) < 0.2 and abs(state.vd_m_s) < 0.2:
                rtl_phase, phase_s = RTL_RETURN, 0.0
        elif rtl_phase == RTL_RETURN:
            dn = state.home_north_m - state.north_m
            de = state.home_east_m - state.east_m
            dist = math.hypot(dn, de)
            if dist < 0.3 and state.speed_m_s < 0.2:
                rtl_phase, phase_s = RTL_LOITER, 0.0
            elif dist > 1e-9:
                rtl_speed = p.RTL_SPEED_M_S if p.RTL_SPEED_M_S > 0.0 else p.WPNAV_SPEED_M_S
                v = min(rtl_speed, _sqrt_controller(dist, p.PSC_POSXY_P, p.WPNAV_ACCEL_M_S2))
                tn, te = dn / dist * v, de / dist * v
        elif rtl_phase == RTL_LOITER:
            if phase_s >= p.RTL_LOIT_TIME_S:
                rtl_phase, phase_s = RTL_LAND, 0.0
        if rtl_phase == RTL_LAND:
            landing = True
    # else: LOITER, POSHOLD and the pilot modes hover at LOIT_BRK_ACCEL.

    if landing:
        high = p.LAND_SPEED_HIGH_M_S if p.LAND_SPEED_HIGH_M_S > 0.0 else p.WPNAV_SPEED_DN_M_S
        vd_target = high if alt > p.LAND_ALT_LOW_M else p.LAND_SPEED_M_S
        speed_dn = max(speed_dn, vd_target)
        target_down = down

    # --- horizontal: first-order lag towards the target, then the acceleration limit ---
    vmax = p.WPNAV_SPEED_M_S
    t_speed = math.hypot(tn, te)
    if t_speed > vmax:
        tn, te = tn * vmax / t_speed, te * vmax / t_speed
    vn0, ve0 = state.vn_m_s, state.ve_m_s
    gain = (1.0 - math.exp(-dt_s / p.vel_tc_s)) / dt_s
    an, ae = (tn - vn0) * gain, (te - ve0) * gain
    a = math.hypot(an, ae)
    if a > accel_h:
        an, ae = an * accel_h / a, ae * accel_h / a
    vn, ve = vn0 + an * dt_s, ve0 + ae * dt_s

    # --- vertical ---
    if vd_target is None:
        vd_target = _sqrt_controller(target_down - down, p.PSC_POSZ_P, p.WPNAV_ACCEL_Z_M_S2)
    if vd_target < -speed_up:
        vd_target = -speed_up
    elif vd_target > speed_dn:
        vd_target = speed_dn
    vd0 = state.vd_m_s
    az = (vd_target - vd0) * (1.0 - math.exp(-dt_s / p.vel_z_tc_s)) / dt_s
    if az > p.WPNAV_ACCEL_Z_M_S2:
        az = p.WPNAV_ACCEL_Z_M_S2
    elif az < -p.WPNAV_ACCEL_Z_M_S2:
        az = -p.WPNAV_ACCEL_Z_M_S2
    vd = vd0 + az * dt_s

    north = state.north_m + 0.5 * (vn0 + vn) * dt_s
    east = state.east_m + 0.5 * (ve0 + ve) * dt_s
    down = down + 0.5 * (vd0 + vd) * dt_s

    if taking_off and target_down - down > -0.1:
        taking_off = False  # reached (within 10 cm of) the takeoff altitude

    if down >= 0.0 and vd >= 0.0:
        # Touchdown. LAND (and RTL's final descent) disarm at once, as ArduCopter does.
        disarm_now = landing
        return VehicleState(
            north, east, 0.0, 0.0, 0.0, 0.0, yaw, mode, not disarm_now, True, False, False,
            state.sp_vn_m_s, state.sp_ve_m_s, state.sp_vd_m_s, state.sp_yaw_deg, sp_age,
            0.0, state.home_north_m, state.home_east_m, state.home_down_m,
            rtl_phase, phase_s, 0.0,
        )  # fmt: skip
    return VehicleState(
        north, east, down, vn, ve, vd, yaw, mode, state.armed, False, taking_off,
        guided_velocity, state.sp_vn_m_s, state.sp_ve_m_s, state.sp_vd_m_s, state.sp_yaw_deg,
        sp_age, target_down, state.home_north_m, state.home_east_m, state.home_down_m,
        rtl_phase, phase_s, 0.0,
    )  # fmt: skip


def _step_on_ground(state: VehicleState, params: VehicleParams, dt_s: float) -> VehicleState:
    """Armed on the ground: LAND disarms at once, otherwise DISARM_DELAY runs."""
    ground_s = state.ground_s + dt_s
    disarm_now = state.mode == Mode.LAND or (
        params.DISARM_DELAY > 0.0 and ground_s >= params.DISARM_DELAY
    )
    if disarm_now:
        return replace(state, armed=False, ground_s=0.0, sp_age_s=state.sp_age_s + dt_s)
    return replace(state, ground_s=ground_s, sp_age_s=state.sp_age_s + dt_s)


def _slew_yaw(yaw_deg: float, target_deg: float, max_step_deg: float) -> float:
    diff = (target_deg - yaw_deg + 180.0) % 360.0 - 180.0
    if diff > max_step_deg:
        diff = max_step_deg
    elif diff < -max_step_deg:
        diff = -max_step_deg
    return (yaw_deg + diff) % 360.0


# --------------------------------------------------------------------------------------------
# GPS error
# --------------------------------------------------------------------------------------------

_MASK64 = (1 << 64) - 1
#: Stationary standard deviation per axis, as a fraction of the radius: the typical error is
#: then about half the radius, and the clip at the radius is rarely reached.
GPS_SIGMA_FRACTION = 0.4
#: Time constant of each of the two stages: GPS errors change over tens of seconds.
GPS_TAU_S = 20.0


@dataclass(slots=True)
class GpsError:
    """A horizontal GPS offset (metres) that wanders slowly and stays within ``radius_m``.

    A value by convention, like :class:`VehicleState` (not frozen, for speed).

    Two first-order Gauss-Markov stages in cascade: ``drive_*`` is a GM process, the offset
    ``north_m``/``east_m`` follows it through a first-order lag with the same time constant.
    One stage alone would jitter (centimetres per fix at 10 Hz add up to a fake velocity);
    the second makes the offset smooth, like an EKF's output. The offset is clipped to the
    radius, so the radius is a hard bound a controller can use as a margin.
    """

    radius_m: float
    tau_s: float
    north_m: float
    east_m: float
    drive_n_m: float
    drive_e_m: float
    rng: int  # splitmix64 state

class GpsReading(NamedTuple):
    """What the GPS reports: truth plus the error (velocity is truth: its error is small)."""

    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


def _gauss_pair(s: int) -> tuple[int, float, float]:
    """splitmix64 step, its 64 bits split into two uniforms, Box-Muller: two N(0, 1)."""
    s = (s + 0x9E3779B97F4A7C15) & _MASK64
    z = ((s ^ (s >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    z ^= z >> 31
    u1 = ((z >> 32) + 0.5) * (1.0 / 4294967296.0)  # in (0, 1): log() never sees 0
    u2 = (z & 0xFFFFFFFF) * (2.0 * math.pi / 4294967296.0)
    r = math.sqrt(-2.0 * math.log(u1))
    return s, r * math.cos(u2), r * math.sin(u2)


def _clip(n: float, e: float, radius: float) -> tuple[float, float]:
    r = math.hypot(n, e)
    if r > radius:
        return n * radius / r, e * radius / r
    return n, e


def gps_error(radius_m: float, seed: int, tau_s: float = GPS_TAU_S) -> GpsError:
    """A GPS error of at most ``radius_m``, starting from a random offset drawn from ``seed``.

    ``radius_m == 0`` gives a perfect GPS. The start is drawn from the stationary
    distribution, so the error is realistic from the first fix.
    """
    if not (radius_m >= 0.0 and math.isfinite(radius_m)):
        raise ValueError(f"GPS error radius must be >= 0 m, got {radius_m!r}")
    if not (tau_s > 0.0 and math.isfinite(tau_s)):
        raise ValueError(f"GPS error tau_s must be > 0 s, got {tau_s!r}")
    s = (int(seed) * 0x2545F4914F6CDD1D + 0x1234567) & _MASK64
    s, gn, ge = _gauss_pair(s)
    s, hn, he = _gauss_pair(s)
    sigma = GPS_SIGMA_FRACTION * radius_m
    # Stationary joint law of the cascade: var(offset) = sigma², var(drive | offset) = sigma².
    n, e = gn * sigma, ge * sigma
    dn, de = n + hn * sigma, e + he * sigma
    n, e = _clip(n, e, radius_m)
    return GpsError(radius_m, tau_s, n, e, dn, de, s)


def advance_gps_error(err: GpsError, dt_s: float) -> GpsError:
    """Let the offset wander for ``dt_s`` (exact GM step for the drive, lag for the offset)."""
    if dt_s <= 0.0 or err.radius_m == 0.0:
        return err
    a = math.exp(-dt_s / err.tau_s)
    s, gn, ge = _gauss_pair(err.rng)
    # The drive has variance 2 sigma², so that the lagged offset has sigma².
    k = GPS_SIGMA_FRACTION * err.radius_m * math.sqrt(2.0 * (1.0 - a * a))
    dn = a * err.drive_n_m + k * gn
    de = a * err.drive_e_m + k * ge
    n = dn + (err.north_m - dn) * a
    e = de + (err.east_m - de) * a
    n, e = _clip(n, e, err.radius_m)
    return GpsError(err.radius_m, err.tau_s, n, e, dn, de, s)


def gps_reading(state: VehicleState, err: GpsError | None) -> GpsReading:
    """The position the GPS reports for ``state``: truth plus ``err`` (``None`` = perfect)."""
    if err is None:
        return GpsReading(
            state.north_m, state.east_m, state.down_m, state.vn_m_s, state.ve_m_s, state.vd_m_s
        )
    return GpsReading(
        state.north_m + err.north_m,
        state.east_m + err.east_m,
        state.down_m,
        state.vn_m_s,
        state.ve_m_s,
        state.vd_m_s,
    )
