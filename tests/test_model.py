"""The multirotor model: pure, so these run the model in fast time."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apfd.sim import model as m

P = m.DEFAULT_PARAMS
DT = 0.02


def run(state: m.VehicleState, seconds: float, dt: float = DT, params=P, setpoint=None):
    """Step for ``seconds``; re-send ``setpoint`` (vn, ve, vd[, yaw]) every step if given."""
    for _ in range(round(seconds / dt)):
        if setpoint is not None:
            state = m.set_velocity_setpoint(state, *setpoint).state
        state = m.step(state, params, dt)
    return state


def hovering(alt_m: float = 10.0, **start) -> m.VehicleState:
    s = m.initial_state(**start)
    s = m.set_mode(s, m.Mode.GUIDED).state
    s = m.arm(s).state
    s = m.takeoff(s, alt_m).state
    s = run(s, 20.0)
    assert not s.taking_off and s.in_air
    return s


def time_until(state, predicate, limit_s=120.0, dt=DT, setpoint=None):
    t = 0.0
    while not predicate(state):
        if setpoint is not None:
            state = m.set_velocity_setpoint(state, *setpoint).state
        state = m.step(state, P, dt)
        t += dt
        if t > limit_s:
            raise AssertionError("condition never reached")
    return t, state


def test_parked_vehicle_does_not_move():
    s = m.initial_state(north_m=3.0, east_m=-4.0)
    assert m.step(s, P, 1.0) is s
    assert s.landed and not s.armed and s.home_north_m == 3.0


def test_params_are_documented_ardupilot_defaults():
    assert (P.WPNAV_SPEED_M_S, P.WPNAV_ACCEL_M_S2, P.WPNAV_SPEED_DN_M_S) == (10.0, 2.5, 1.5)
    assert (P.PILOT_SPEED_UP_M_S, P.LAND_SPEED_M_S, P.LAND_ALT_LOW_M, P.GUID_TIMEOUT) == (2.5, 0.5, 10.0, 3.0)
    assert m.Mode.GUIDED == 4 and m.Mode.LOITER == 5 and m.Mode.RTL == 6
    assert m.Mode.LAND == 9 and m.Mode.BRAKE == 17 and m.Mode.STABILIZE == 0


def test_takeoff_climbs_to_altitude_and_holds():
    s = hovering(5.0)
    assert s.altitude_m == pytest.approx(5.0, abs=0.1)
    assert run(s, 30.0).altitude_m == pytest.approx(5.0, abs=0.05)


def test_takeoff_climb_rate_limited_by_pilot_speed_up():
    s = m.takeoff(m.arm(m.set_mode(m.initial_state(), m.Mode.GUIDED).state).state, 30.0).state
    fastest = 0.0
    for _ in range(round(20 / DT)):
        s = m.step(s, P, DT)
        fastest = max(fastest, -s.vd_m_s)
    assert fastest == pytest.approx(P.PILOT_SPEED_UP_M_S, abs=0.01)


@pytest.mark.parametrize(
    "make, reason",
    [
        (lambda: m.initial_state(), "not in GUIDED"),
        (lambda: m.set_mode(m.initial_state(), m.Mode.GUIDED).state, "not armed"),
        (lambda: hovering(5.0), "already flying"),
    ],
)
def test_takeoff_refused(make, reason):
    s = make()
    r = m.takeoff(s, 10.0)
    assert not r.accepted and reason in r.refused and r.state is s


def test_velocity_lag_and_acceleration_limit():
    s = hovering(10.0)
    prev = s.vn_m_s
    max_accel = 0.0
    for _ in range(round(3.0 / DT)):
        s = m.step(m.set_velocity_setpoint(s, 10.0, 0.0, 0.0).state, P, DT)
        max_accel = max(max_accel, (s.vn_m_s - prev) / DT)
        prev = s.vn_m_s
    assert max_accel == pytest.approx(P.WPNAV_ACCEL_M_S2, rel=1e-6)  # the limit binds...
    # ...and the lag takes over near the target: the last metre per second comes slower.
    t95, s = time_until(s, lambda x: x.vn_m_s >= 9.5, setpoint=(10.0, 0.0, 0.0))
    t99, s = time_until(s, lambda x: x.vn_m_s >= 9.9, setpoint=(10.0, 0.0, 0.0))
    assert (9.9 - 9.5) / t99 < P.WPNAV_ACCEL_M_S2 * 0.5
    s = run(s, 5.0, setpoint=(10.0, 0.0, 0.0))
    assert s.vn_m_s == pytest.approx(10.0, abs=1e-3) and abs(s.ve_m_s) < 1e-9


def test_horizontal_speed_limited_to_wpnav_speed():
    s = run(hovering(10.0), 15.0, setpoint=(30.0, 30.0, 0.0))
    assert s.speed_m_s == pytest.approx(P.WPNAV_SPEED_M_S, abs=1e-3)
    assert s.vn_m_s == pytest.approx(s.ve_m_s, abs=1e-6)  # direction kept


def test_descent_limited_to_wpnav_speed_dn():
    s = run(hovering(30.0), 8.0, setpoint=(0.0, 0.0, 5.0))
    assert s.vd_m_s == pytest.approx(P.WPNAV_SPEED_DN_M_S, abs=1e-3)


def test_setpoint_dropped_after_guid_timeout():
    s = run(hovering(10.0), 10.0, setpoint=(5.0, 0.0, 0.0))
    assert s.vn_m_s == pytest.approx(5.0, abs=0.01)
    still = run(s, P.GUID_TIMEOUT - 0.2)  # no refresh, but within the timeout
    assert still.vn_m_s == pytest.approx(5.0, abs=0.01) and still.guided_velocity
    stopped = run(still, 5.0)
    assert not stopped.guided_velocity
    assert stopped.speed_m_s < 0.01
    assert stopped.altitude_m == pytest.approx(10.0, abs=0.1)


def test_setpoint_ignored_outside_guided():
    s = m.set_mode(hovering(10.0), m.Mode.LOITER).state
    r = m.set_velocity_setpoint(s, 5.0, 0.0, 0.0)
    assert not r.accepted
    assert run(r.state, 5.0).speed_m_s == 0.0


@pytest.mark.parametrize("mode", [m.Mode.BRAKE, m.Mode.LOITER, m.Mode.STABILIZE])
def test_brake_and_loiter_stop_and_hold(mode):
    s = run(hovering(10.0), 10.0, setpoint=(8.0, -3.0, 0.0))
    s = m.set_mode(s, mode).state
    s = run(s, 10.0)
    assert s.speed_m_s < 1e-3 and abs(s.vd_m_s) < 1e-3
    held = run(s, 20.0)
    assert (held.north_m, held.east_m) == pytest.approx((s.north_m, s.east_m), abs=1e-3)
    assert held.altitude_m == pytest.approx(10.0, abs=0.1)


def test_brake_stops_harder_than_loiter():
    s = run(hovering(10.0), 10.0, setpoint=(10.0, 0.0, 0.0))
    brake = run(m.set_mode(s, m.Mode.BRAKE).state, 10.0)
    loiter = run(m.set_mode(s, m.Mode.LOITER).state, 10.0)
    assert brake.north_m - s.north_m < loiter.north_m - s.north_m


def test_land_from_10m_takes_about_20s_and_disarms():
    s = m.set_mode(hovering(10.0), m.Mode.LAND).state
    t, s = time_until(s, lambda x: not x.armed)
    # All 10 m are at or below LAND_ALT_LOW, so LAND_SPEED 0.5 m/s: about 20 s.
    assert 19.5 < t < 21.5
    assert s.landed and s.altitude_m == 0.0 and s.speed_m_s == 0.0


def test_land_from_high_is_fast_then_slow():
    s = m.set_mode(hovering(30.0), m.Mode.LAND).state
    s = run(s, 8.0)
    assert s.vd_m_s == pytest.approx(P.WPNAV_SPEED_DN_M_S, abs=0.01)
    _, s = time_until(s, lambda x: x.altitude_m < 5.0)
    assert s.vd_m_s == pytest.approx(P.LAND_SPEED_M_S, abs=0.01)


def test_rtl_climbs_returns_home_and_lands():
    s = run(hovering(10.0, north_m=5.0, east_m=7.0), 12.0, setpoint=(6.0, 6.0, 0.0))
    assert math.hypot(s.north_m - 5.0, s.east_m - 7.0) > 50.0
    s = m.set_mode(s, m.Mode.RTL).state
    top = 0.0
    for _ in range(round(120 / DT)):
        s = m.step(s, P, DT)
        top = max(top, s.altitude_m)
        assert s.speed_m_s <= P.WPNAV_SPEED_M_S + 1e-9
        if not s.armed:
            break
    assert not s.armed and s.landed
    assert top == pytest.approx(P.RTL_ALT_M, abs=0.2)
    assert math.hypot(s.north_m - 5.0, s.east_m - 7.0) < 1.0


def test_disarm_delay_on_ground():
    s = m.arm(m.set_mode(m.initial_state(), m.Mode.GUIDED).state).state
    assert run(s, P.DISARM_DELAY - 1.0).armed
    assert not run(s, P.DISARM_DELAY + 0.5).armed


def test_disarm_refused_in_flight_and_arm_refused_in_land():
    assert not m.disarm(hovering(5.0)).accepted
    assert not m.arm(m.set_mode(m.initial_state(), m.Mode.LAND).state).accepted
    assert not m.arm(hovering(5.0)).accepted


def test_set_mode_same_mode_keeps_setpoint_and_unknown_refused():
    s = run(hovering(10.0), 2.0, setpoint=(3.0, 0.0, 0.0))
    assert m.set_mode(s, m.Mode.GUIDED).state is s
    assert not m.set_mode(s, 99).accepted
    assert not m.set_mode(s, m.Mode.AUTO).accepted


def test_setpoint_yaw_slews_at_atc_slew_yaw():
    s = hovering(10.0)
    assert s.yaw_deg == 0.0
    s = run(s, 1.0, setpoint=(0.0, 0.0, 0.0, 90.0))
    assert s.yaw_deg == pytest.approx(P.ATC_SLEW_YAW_DEG_S * 1.0, abs=1.5)
    s = run(s, 2.0, setpoint=(0.0, 0.0, 0.0, 90.0))
    assert s.yaw_deg == pytest.approx(90.0)


def test_landed_state_reporting():
    s = m.arm(m.set_mode(m.initial_state(), m.Mode.GUIDED).state).state
    assert m.landed_state(s) == m.LandedState.ON_GROUND
    s = m.step(m.takeoff(s, 10.0).state, P, DT)
    assert m.landed_state(s) == m.LandedState.TAKEOFF
    s = run(s, 20.0)
    assert m.landed_state(s) == m.LandedState.IN_AIR
    assert m.landed_state(m.set_mode(s, m.Mode.LAND).state) == m.LandedState.LANDING


def test_large_dt_matches_small_dt():
    """The fast engine may step at 10 Hz; the trajectory must stay close to 50 Hz."""
    s = hovering(10.0)
    fine = run(s, 8.0, dt=0.02, setpoint=(10.0, 0.0, 0.0))
    coarse = run(s, 8.0, dt=0.1, setpoint=(10.0, 0.0, 0.0))
    assert coarse.north_m == pytest.approx(fine.north_m, abs=0.5)
    assert coarse.vn_m_s == pytest.approx(fine.vn_m_s, abs=0.1)


# --- GPS error ---------------------------------------------------------------------------


def walk(err: m.GpsError, n: int, dt: float = 0.1) -> list[m.GpsError]:
    out = []
    for _ in range(n):
        err = m.advance_gps_error(err, dt)
        out.append(err)
    return out


@settings(max_examples=30, deadline=None)
@given(radius=st.floats(0.1, 50.0), seed=st.integers(0, 2**32))
def test_gps_error_bounded_by_radius(radius, seed):
    for e in walk(m.gps_error(radius, seed), 500, dt=1.0):
        assert math.hypot(e.north_m, e.east_m) <= radius * (1 + 1e-12)


def test_gps_error_deterministic_for_seed_and_differs_across_seeds():
    a = [(e.north_m, e.east_m) for e in walk(m.gps_error(5.0, 42), 200)]
    b = [(e.north_m, e.east_m) for e in walk(m.gps_error(5.0, 42), 200)]
    c = [(e.north_m, e.east_m) for e in walk(m.gps_error(5.0, 43), 200)]
    assert a == b
    assert a != c


def test_gps_error_wanders_slowly_but_does_wander():
    errs = walk(m.gps_error(5.0, 7), 6000, dt=0.1)  # 10 minutes
    jumps = [
        math.hypot(b.north_m - a.north_m, b.east_m - a.east_m)
        for a, b in zip(errs, errs[1:], strict=False)
    ]
    assert max(jumps) < 0.1  # smooth: centimetres from one 10 Hz fix to the next
    norths = [e.north_m for e in errs]
    assert max(norths) - min(norths) > 2.0  # but it moves over minutes
    mean_r = sum(math.hypot(e.north_m, e.east_m) for e in errs) / len(errs)
    assert 0.5 < mean_r < 5.0


def test_zero_radius_is_perfect_gps_and_truth_unaffected():
    s = run(hovering(10.0), 3.0, setpoint=(4.0, 2.0, 0.0))
    assert tuple(m.gps_reading(s, m.gps_error(0.0, 1))) == tuple(m.gps_reading(s, None))
    err = m.gps_error(5.0, 3)
    r = m.gps_reading(s, err)
    assert (r.north_m - s.north_m, r.east_m - s.east_m) == pytest.approx(
        (err.north_m, err.east_m)
    )
    assert (err.north_m, err.east_m) != (0.0, 0.0)
    # The truth is the state itself: stepping with or without a GPS error is the same flight.
    assert run(s, 2.0) == run(s, 2.0)
    assert r.vn_m_s == s.vn_m_s


def test_gps_error_rejects_bad_radius():
    with pytest.raises(ValueError):
        m.gps_error(-1.0, 0)
    with pytest.raises(ValueError):
        m.gps_error(float("nan"), 0)


def test_functions_never_mutate_their_inputs():
    """States are values by convention (not frozen, for speed): check the convention holds."""
    import copy

    s = run(hovering(10.0), 1.0, setpoint=(3.0, 1.0, 0.0, 45.0))
    err = m.gps_error(4.0, 9)
    snap_s, snap_e = copy.copy(s), copy.copy(err)
    m.step(s, P, DT)
    m.set_velocity_setpoint(s, 1.0, 2.0, 0.0)
    m.set_mode(s, m.Mode.RTL)
    m.takeoff(s, 20.0)
    m.disarm(s)
    m.advance_gps_error(err, 1.0)
    m.gps_reading(s, err)
    step_rtl = m.set_mode(s, m.Mode.RTL).state
    m.step(step_rtl, P, DT)
    assert s == snap_s and err == snap_e
