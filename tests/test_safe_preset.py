"""The `safe` preset: each feature on its own (switchable), and no limit cycles in closed loop."""

import dataclasses
import math

import pytest

from apfd.core import apf, tick
from apfd.core.apf import RETREAT_M, ControllerMemory, Target, compute
from apfd.core.mission import Mission, Progress
from apfd.core.presets import make_params
from apfd.sim import model
from apfd.core.state import NeighborState, OwnState

SAFE = make_params("safe")
PAPER = make_params("paper")
NORTH = Target(500.0, 0.0, -10.0)


def own(n=0.0, e=0.0, vn=10.0, ve=0.0, d=-10.0):
    return OwnState(n, e, d, vn, ve, 0.0)


def nb(sid=2, n=100.0, e=0.0, vn=-10.0, ve=0.0, d=-10.0, age=0.0, kind="beacon"):
    return NeighborState(sid, n, e, d, vn, ve, 0.0, age, kind)


def only(**features):
    """The paper preset with just these safe features switched on."""
    return dataclasses.replace(PAPER, **features)


def test_tie_break_gives_way_to_the_right_in_an_exact_head_on():
    paper = compute(own(), [nb(n=60.0)], NORTH, PAPER).command
    safe = compute(own(), [nb(n=60.0)], NORTH, only(tie_break=True)).command
    assert paper.ve_m_s == pytest.approx(0.0, abs=1e-9)  # the paper has nothing lateral
    assert safe.ve_m_s > 1.0  # northbound: right is east


def test_tie_break_side_is_held_against_flip_flop():
    p = only(tie_break=True, tie_break_hold_s=5.0)
    mem = ControllerMemory()
    # A non-cooperative vehicle slightly to our left: its CPA side says "pass it on the right".
    out = compute(own(), [nb(n=80.0, e=-6.0, kind="noncoop")], NORTH, p, 0.0, mem)
    first = out.command.ve_m_s
    # Noise moves it slightly to our right: the CPA side alone would now say "left".
    out2 = compute(own(), [nb(n=78.0, e=6.0, kind="noncoop")], NORTH, p, 1.0, out.memory)
    fresh = compute(own(), [nb(n=78.0, e=6.0, kind="noncoop")], NORTH, p, 1.0, ControllerMemory())
    assert first > 0
    assert fresh.command.ve_m_s < 0  # without memory it would flip...
    assert out2.command.ve_m_s > 0  # ...with hysteresis it keeps the side
    # After the hold time the side may change.
    out3 = compute(own(), [nb(n=70.0, e=6.0, kind="noncoop")], NORTH, p, 7.0, out2.memory)
    assert out3.command.ve_m_s < 0


def test_an_apfd_vehicle_already_passing_on_our_right_is_passed_there_not_crossed():
    """Feature 1: giving way to the right is the rule for a tie; a clear predicted miss keeps its side."""
    on_right = [nb(n=100.0, e=30.0)]  # head-on courses 30 m apart: it passes on our right
    safe = compute(own(), on_right, NORTH, SAFE).command
    rule_only = compute(own(), on_right, NORTH, dataclasses.replace(SAFE, tie_break_coop_turn_m_s=0.0)).command
    assert safe.ve_m_s < -0.5  # steps left, widening the miss
    assert rule_only.ve_m_s > 0.5  # the right-hand rule alone steps right, across its track
    tie = compute(own(), [nb(n=100.0, e=1.0)], NORTH, SAFE).command
    assert tie.ve_m_s > 0.5  # a bearing that hardly turns is a tie: to the right


def test_both_apfd_vehicles_pick_the_same_side_of_a_crossing():
    """The side comes from the pair's relative motion, the same for both (mirror-image pushes)."""
    a, b = own(n=0.0, e=0.0, vn=10.0, ve=0.0), own(n=60.0, e=70.0, vn=-5.0, ve=-8.0)
    as_nb = lambda o, sid: nb(sid=sid, n=o.north_m, e=o.east_m, vn=o.vn_m_s, ve=o.ve_m_s)
    out_a = compute(a, [as_nb(b, 2)], Target(300.0, 0.0, -10.0), SAFE, own_id=1)
    out_b = compute(b, [as_nb(a, 1)], Target(-200.0, -300.0, -10.0), SAFE, own_id=2)
    side_a, side_b = out_a.memory.sides[0][1], out_b.memory.sides[0][1]
    assert side_a == side_b != 0
    rep_a, rep_b = out_a.diagnostics.neighbors[0].repulsion, out_b.diagnostics.neighbors[0].repulsion
    # Each is the other's turned by 180 deg (up to the magnitude): the pair turns one way about itself.
    cross = rep_a[0] * rep_b[1] - rep_a[1] * rep_b[0]
    assert abs(cross) < 1e-6 * math.hypot(*rep_a) * math.hypot(*rep_b)
    assert rep_a[0] * rep_b[0] + rep_a[1] * rep_b[1] < 0.0


def test_a_stand_off_or_a_collision_course_keeps_the_side_chosen_before():
    first = compute(own(), [nb(n=80.0, e=30.0, vn=-10.0)], NORTH, SAFE, 0.0)
    assert first.memory.sides[0][1] == -1  # passing on our right: keep it there
    stopped = compute(own(vn=0.3), [nb(n=30.0, e=20.0, vn=-0.3)], NORTH, SAFE, 9.0, first.memory)
    assert stopped.memory.sides[0][1] == -1  # no relative motion: nothing to go by but what was chosen
    # 60 m ahead, drifting 1 m/s across: that may be a velocity error (a delayed beacon).
    drifting = [nb(n=60.0, e=0.0, vn=5.0, ve=1.0)]
    assert compute(own(), drifting, NORTH, SAFE, 0.0).memory.sides[0][1] == 1  # a tie: the right
    keen = dataclasses.replace(SAFE, tie_break_coop_turn_m_s=0.5)
    assert compute(own(), drifting, NORTH, keen, 0.0).memory.sides[0][1] == -1  # read as a miss on our left


def test_close_in_the_command_does_not_close_on_an_apfd_vehicle():
    """Feature 1's guard: within coop_guard_m the part of the command towards it is removed."""
    # An attraction towards a neighbour 20 m off to our left-front; a second neighbour's
    # repulsion clipped together with its own: the sum still closes on it without the guard.
    me = own(vn=0.0)
    near = nb(sid=2, n=14.0, e=-14.0, vn=0.0, ve=0.0)
    far = nb(sid=3, n=-25.0, e=25.0, vn=0.0, ve=0.0)
    target = Target(100.0, -100.0, -10.0)
    to_near = (14.0 / math.hypot(14.0, 14.0), -14.0 / math.hypot(14.0, 14.0))
    closing = lambda c: c.vn_m_s * to_near[0] + c.ve_m_s * to_near[1]
    off = compute(me, [near, far], target, dataclasses.replace(SAFE, coop_guard_m=0.0, accel_limit_m_s2=0.0)).command
    on = compute(me, [near, far], target, dataclasses.replace(SAFE, accel_limit_m_s2=0.0)).command
    assert closing(off) > 0.5
    assert closing(on) == pytest.approx(0.0, abs=1e-9)
    assert math.hypot(on.vn_m_s, on.ve_m_s) > 0.5  # across the line of sight it still moves
    # Farther than coop_guard_m (distance less the GPS margin): no guard (but the braking room's).
    farther = nb(sid=2, n=21.0, e=-21.0, vn=0.0, ve=0.0)
    p = dataclasses.replace(SAFE, accel_limit_m_s2=0.0, coop_brake_m_s2=0.0)
    assert compute(me, [farther, far], target, p).command == \
        compute(me, [farther, far], target, dataclasses.replace(p, coop_guard_m=0.0)).command


def test_beyond_the_guard_the_command_closes_no_faster_than_braking_stops_at_it():
    """Feature 1's braking room: beyond coop_guard_m the command closes on an apfd vehicle no
    faster than sqrt(coop_brake_m_s2 x the distance left to it), so both stop by coop_guard_m
    (MC encounters 13109 and 14276: pressed together by a crowd at 6.6 and 8.4 m/s from 24 m,
    13.2 m and 14.7 m); nothing at all beyond what v_max needs."""
    p = dataclasses.replace(SAFE, accel_limit_m_s2=0.0)
    me = own(vn=0.0)
    target = Target(100.0, -100.0, -10.0)
    far = nb(sid=3, n=-25.0, e=25.0, vn=0.0, ve=0.0)
    for gap_m in (3.0, 12.0, 18.0):  # distance less the GPS margin, beyond coop_guard_m (gated in)
        d = p.coop_guard_m + gap_m + p.gps_margin_m
        near = nb(sid=2, n=d / math.sqrt(2.0), e=-d / math.sqrt(2.0), vn=0.0, ve=0.0)
        closing = lambda c: (c.vn_m_s - c.ve_m_s) / math.sqrt(2.0)
        limit_m_s = math.sqrt(p.coop_brake_m_s2 * gap_m)
        unbraked = compute(me, [near, far], target, dataclasses.replace(p, coop_brake_m_s2=0.0)).command
        braked = compute(me, [near, far], target, p).command
        assert closing(unbraked) > limit_m_s + 0.5  # the hole: full closing beyond the guard
        assert closing(braked) == pytest.approx(limit_m_s, abs=1e-9)
    assert apf.coop_closing_max_m_s(19.0, 20.0, 1.5, 10.0) == 0.0  # inside the guard: no closing
    assert apf.coop_closing_max_m_s(20.0 + 100.0 / 1.5, 20.0, 1.5, 10.0) is None  # v_max is room enough
    assert apf.coop_closing_max_m_s(30.0, 20.0, 0.0, 10.0) is None  # off: the guard alone


def test_close_in_the_pair_does_not_close_even_where_our_own_command_does_not():
    """Feature 1's guard judges the pair's closing speed too: side by side at speed, a delayed
    beacon's stale position turns the line of sight, and each vehicle's own command seemed to
    move away while the pair closed (MC encounter 21498, beacon delay 0.48 s: 9.2 m)."""
    command = (7.0, 0.0)  # north, nothing towards it
    beside = nb(sid=2, n=0.0, e=20.0, vn=7.0, ve=-3.0)  # to the east, drifting towards us at 3 m/s

    def guarded(closing_max_m_s):
        return apf.guard_all(command, [(beside, (0.0, -20.0), 20.0, None, 0, closing_max_m_s)], SAFE.v_max)

    close_in = guarded(0.0)  # within coop_guard_m: the pair does not close
    assert close_in[1] == pytest.approx(-3.0)  # away as fast as it comes
    assert close_in[0] == pytest.approx(7.0)  # and on along the course
    assert guarded(1.0)[1] == pytest.approx(-1.0)  # braking room 1 m/s: the pair closes at 2
    assert guarded(2.0) == command  # its 3 m/s is within the pair's 4
    fast = apf.guard_all((10.0, 0.0), [(beside, (0.0, -20.0), 20.0, None, 0, 0.0)], SAFE.v_max)
    assert math.hypot(*fast) == pytest.approx(SAFE.v_max) and fast[1] == pytest.approx(-3.0)  # within v_max


def test_a_non_avoiders_guard_goes_before_an_apfd_vehicles_braking_room():
    """A vehicle between a non-avoider and an apfd vehicle steps away from the non-avoider even
    towards the apfd vehicle's braking room (held to it, MC encounter 2499 met the non-avoider
    at 11.1 m); inside coop_guard_m it still does not close."""
    p = dataclasses.replace(SAFE, accel_limit_m_s2=0.0)
    me = own(vn=0.0)
    it = nb(sid=3, n=-17.0, e=1.0, vn=6.0, ve=0.0, kind="noncoop")  # coming at us from behind
    coop = nb(sid=2, n=30.0, e=0.0, vn=0.0, ve=0.0)  # 25 m less the GPS margin: braking room
    cmd = compute(me, [it, coop], NORTH, p).command
    assert cmd == compute(me, [it, coop], NORTH, dataclasses.replace(p, coop_brake_m_s2=0.0)).command
    assert cmd.vn_m_s > math.sqrt(p.coop_brake_m_s2 * 5.0) + 1.0  # closes faster than the room allows
    close = nb(sid=2, n=22.0, e=0.0, vn=0.0, ve=0.0)  # within coop_guard_m
    assert compute(me, [it, close], NORTH, p).command.vn_m_s <= 1e-9


def test_non_cooperative_vehicle_is_passed_on_the_side_away_from_its_track():
    p = only(tie_break=True)
    right_of_us = compute(own(), [nb(n=100.0, e=10.0, kind="noncoop")], NORTH, p).command
    left_of_us = compute(own(), [nb(n=100.0, e=-10.0, kind="noncoop")], NORTH, p).command
    assert right_of_us.ve_m_s < left_of_us.ve_m_s
    assert right_of_us.ve_m_s < 0  # it is east of our track: we go west


def test_closing_gate_reacts_to_a_hovering_vehicle():
    hovering = nb(n=100.0, vn=0.0)
    assert not compute(own(), [hovering], NORTH, PAPER).diagnostics.neighbors[0].gated_in
    assert compute(own(), [hovering], NORTH, only(closing_gate=True)).diagnostics.neighbors[0].gated_in


def test_min_radius_reacts_when_everyone_is_slow():
    slow = nb(n=30.0, vn=0.0)
    standing = own(vn=0.0)
    assert not compute(standing, [slow], NORTH, PAPER).diagnostics.neighbors[0].gated_in
    term = compute(standing, [slow], NORTH, only(min_radius_m=40.0)).diagnostics.neighbors[0]
    assert term.gated_in and term.reason == "min_radius"


def test_gate_hold_keeps_a_neighbour_gated_in_after_the_gate_closes():
    p = only(gate_hold_s=2.0)  # off in safe (the fade does its job), still a switch
    out = compute(own(), [nb(n=100.0, vn=-10.0)], NORTH, p, 0.0)
    assert out.diagnostics.neighbors[0].gated_in
    # It stopped: eq. 2 alone would let go at once.
    held = compute(own(), [nb(n=100.0, vn=0.0)], NORTH, p, 1.0, out.memory).diagnostics.neighbors[0]
    gone = compute(own(), [nb(n=100.0, vn=0.0)], NORTH, p, 3.5, out.memory).diagnostics.neighbors[0]
    assert held.gated_in and held.reason == "gate_hold"
    assert not gone.gated_in


def test_prediction_moves_an_old_beacon_forward():
    stale = nb(n=100.0, vn=-10.0, age=0.5)
    plain = compute(own(), [stale], NORTH, PAPER).diagnostics.neighbors[0].distance_m
    predicted = compute(own(), [stale], NORTH, only(predict=True)).diagnostics.neighbors[0].distance_m
    assert plain == pytest.approx(100.0)
    assert predicted == pytest.approx(95.0)  # 0.5 s x 10 m/s closer
    capped = compute(own(), [nb(n=100.0, vn=-10.0, age=9.0)], NORTH,
                     only(predict=True, max_predict_s=2.0)).diagnostics.neighbors[0].distance_m
    assert capped == pytest.approx(80.0)


def test_gps_margin_is_taken_off_the_distance():
    p = only(gps_margin_m=10.0)
    rep = compute(own(vn=0.0), [nb(n=60.0)], None, p).diagnostics.repulsion_sum
    assert math.hypot(*rep) == pytest.approx(10.0 / (0.04 * 50.0))


def test_a_close_silent_neighbour_slows_us_a_far_one_does_not():
    p = only(stale_caution_radius_m=60.0, stale_after_s=1.0, stale_speed_m_s=2.0)
    close = compute(own(), [nb(n=50.0, e=30.0, vn=0.0, age=1.5)], NORTH, p)
    far = compute(own(), [nb(n=300.0, vn=0.0, age=1.5)], NORTH, p)
    fresh = compute(own(), [nb(n=50.0, e=30.0, vn=0.0, age=0.2)], NORTH, p)
    assert close.diagnostics.caution and math.hypot(close.command.vn_m_s, close.command.ve_m_s) <= 2.0 + 1e-9
    assert not far.diagnostics.caution and far.command.vn_m_s == pytest.approx(10.0)
    assert not fresh.diagnostics.caution


def test_rate_limit_bounds_the_change_per_tick():
    p = only(accel_limit_m_s2=3.0)
    out = compute(own(vn=0.0), [], NORTH, p, 0.0, ControllerMemory(0.0 - 0.1, (0.0, 0.0)))
    assert out.diagnostics.rate_limited
    assert math.hypot(out.command.vn_m_s, out.command.ve_m_s) == pytest.approx(0.3)


def test_vertical_margin_ignores_traffic_far_above():
    p = only(vertical_margin_m=20.0)
    above = nb(n=40.0, d=-45.0)
    term = compute(own(), [above], NORTH, p).diagnostics.neighbors[0]
    assert not term.gated_in and term.reason == "vertical"
    assert compute(own(), [nb(n=40.0, d=-25.0)], NORTH, p).diagnostics.neighbors[0].gated_in


def test_adsb_traffic_gets_its_own_larger_margins():
    p = only(adsb_margin_m=15.0, adsb_time_to_react=25.0)
    beacon = compute(own(vn=0.0), [nb(n=200.0, vn=-10.0)], None, p).diagnostics.neighbors[0]
    adsb = compute(own(vn=0.0), [nb(n=200.0, vn=-10.0, kind="adsb")], None, p).diagnostics.neighbors[0]
    assert not beacon.gated_in  # 200 m > 15 s x 10 m/s
    assert adsb.gated_in  # 185 m < 25 s x 10 m/s
    near_b = compute(own(vn=0.0), [nb(n=60.0)], None, p).diagnostics.repulsion_sum
    near_a = compute(own(vn=0.0), [nb(n=60.0, kind="adsb")], None, p).diagnostics.repulsion_sum
    assert math.hypot(*near_a) > math.hypot(*near_b)


def _fly_pair(params, steps_s=120.0, leg_m=400.0):
    """Two vehicles head-on in closed loop (model at 50 Hz, controller at 10 Hz, perfect beacons)."""
    plans = [Mission((Target(leg_m, 0.0, -10.0),)), Mission((Target(0.0, 0.0, -10.0),))]
    states = []
    for start in (0.0, leg_m):
        s = model.initial_state(start, 0.0)
        for command in (lambda s: model.set_mode(s, model.Mode.GUIDED), model.arm,
                        lambda s: model.takeoff(s, 10.0)):
            result = command(s)
            assert result.refused is None, result.refused
            s = result.state
        for _ in range(600):
            s = model.step(s, model.DEFAULT_PARAMS, 0.02)
        states.append(s)
    progress = [Progress(), Progress()]
    memory = [ControllerMemory(), ControllerMemory()]
    commands: list[list[tuple[float, float]]] = [[], []]
    min_d = math.inf
    for k in range(int(steps_s * 50)):
        t = k * 0.02
        if k % 5 == 0:
            for i in (0, 1):
                me, it = states[i], states[1 - i]
                o = OwnState(me.north_m, me.east_m, me.down_m, me.vn_m_s, me.ve_m_s, me.vd_m_s)
                n = NeighborState(1 - i, it.north_m, it.east_m, it.down_m, it.vn_m_s, it.ve_m_s, it.vd_m_s, 0.0)
                out = tick.step(tick.TickInput(t, o, (n,), progress[i], memory[i]), plans[i], params, i)
                progress[i], memory[i] = out.progress, out.memory
                commands[i].append((out.command.vn_m_s, out.command.ve_m_s))
                states[i] = model.set_velocity_setpoint(me, out.command.vn_m_s, out.command.ve_m_s,
                                                        out.command.vd_m_s).state
        states = [model.step(s, model.DEFAULT_PARAMS, 0.02) for s in states]
        min_d = min(min_d, math.hypot(states[0].north_m - states[1].north_m, states[0].east_m - states[1].east_m))
    return states, progress, commands, min_d


def test_closed_loop_head_on_passes_without_limit_cycles():
    states, progress, commands, min_d = _fly_pair(SAFE)
    assert all(p.index == 1 for p in progress)  # both reached their waypoint: no deadlock
    assert min_d > 15.0
    for cmds in commands:
        # No chatter: the commanded velocity never reverses from one tick to the next.
        for (a_n, a_e), (b_n, b_e) in zip(cmds, cmds[1:]):
            if math.hypot(a_n, a_e) > 1.0 and math.hypot(b_n, b_e) > 1.0:
                cos = (a_n * b_n + a_e * b_e) / (math.hypot(a_n, a_e) * math.hypot(b_n, b_e))
                assert cos > math.cos(math.radians(30))
        # Settles at the goal: the last second of commands is (nearly) still.
        assert all(math.hypot(n, e) < 0.8 for n, e in cmds[-10:])


def test_paper_preset_loses_separation_in_the_same_closed_loop():
    # The gating finding: as the two slow each other down, eq. 2's gate closes (the neighbour's
    # speed falls below d / timeToReact), repulsion vanishes and they creep together.
    _, _, _, min_d = _fly_pair(PAPER, steps_s=90.0)
    assert min_d < 15.0


def test_the_feature_doc_states_the_presets_values():
    """docs/controller-features.md names every safe parameter with its value: no drift."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "controller-features.md").read_text()
    names = {f.name for f in dataclasses.fields(SAFE)}
    stated = {k: v for k, v in re.findall(r"`(\w+)` \(([^)]+)\)", text) if k in names}
    assert len(stated) >= 18
    for name, value in stated.items():
        actual = getattr(SAFE, name)
        if isinstance(actual, bool):
            assert value == str(actual).lower(), name
        else:
            assert float(value) == pytest.approx(actual), name


def test_gate_fade_makes_the_repulsion_continuous_at_the_gate_edge():
    p = only(closing_gate=True, gate_fade_m=20.0)
    # Closing at 10 m/s with timeToReact 15 s: the gate's edge is at 150 m.
    just_in = compute(own(vn=0.0), [nb(n=149.0)], None, p).diagnostics.repulsion_sum
    deeper = compute(own(vn=0.0), [nb(n=140.0)], None, p).diagnostics.repulsion_sum
    step = compute(own(vn=0.0), [nb(n=149.0)], None, only(closing_gate=True)).diagnostics.repulsion_sum
    assert math.hypot(*just_in) < 0.1 * math.hypot(*step)  # no jump at the edge
    assert math.hypot(*just_in) < math.hypot(*deeper)  # grows smoothly inward


def test_two_vehicles_whose_goals_are_too_close_come_to_rest_not_to_a_limit_cycle():
    # Goals 40 m apart, inside the safe preset's 40 m + margin radius: neither can sit on its
    # goal; without the fade they cycled in and out of the gate for ever.
    states, _, commands, min_d = _fly_pair(SAFE, steps_s=150.0, leg_m=40.0)
    assert min_d > 15.0
    for cmds in commands:
        assert all(math.hypot(n, e) < 0.05 for n, e in cmds[-100:])  # the last 10 s: at rest


# --- issue 15: non-avoiding vehicles from any bearing; occupied targets --------------------

def test_a_faster_non_avoiding_vehicle_from_behind_is_stepped_away_from_not_fled():
    # Behind us on our line, closing: eq. 3 points along our course (we cannot outrun it);
    # feature 7 turns it square to the relative track, to the right of our course on a tie.
    behind = nb(n=-60.0, vn=8.0, kind="noncoop")
    plain = compute(own(vn=5.0), [behind], NORTH, only(closing_gate=True)).diagnostics.repulsion_sum
    evade = compute(own(vn=5.0), [behind], NORTH, only(closing_gate=True, evade_noncoop=True)).diagnostics
    assert abs(plain[1]) < 1e-9 and plain[0] > 0.0  # straight ahead: no help
    assert evade.repulsion_sum[1] > 0.9 * math.hypot(*evade.repulsion_sum)  # east: our right
    # A cooperative vehicle behind keeps plain repulsion (it avoids us itself).
    coop = compute(own(vn=5.0), [nb(n=-60.0, vn=8.0)], NORTH, only(closing_gate=True, evade_noncoop=True))
    assert abs(coop.diagnostics.repulsion_sum[1]) < 1e-9


def test_evasion_passes_behind_a_crossing_vehicle_when_ahead_would_need_more_speed():
    # We fly north at full speed; a non-avoiding vehicle comes from our right (east) heading
    # west, on a collision course. Stepping ahead of it needs speed we do not have: slow down.
    crossing = nb(n=60.0, e=60.0, vn=0.0, ve=-10.0, kind="noncoop")
    out = compute(own(vn=10.0), [crossing], NORTH, only(closing_gate=True, evade_noncoop=True))
    rep = out.diagnostics.repulsion_sum
    assert rep[0] < 0.0  # backwards along our course: it passes ahead of us


def test_a_target_held_by_a_lower_id_vehicle_makes_us_wait_not_circle():
    p = only(yield_radius_m=60.0)
    spot = Target(0.0, 0.0, -10.0)
    lander = nb(sid=1, n=5.0, e=5.0, vn=0.0, ve=0.0)  # near our spot, not leaving it
    waiting = compute(own(n=-40.0, vn=0.0), [lander], spot, p, own_id=2).diagnostics
    assert waiting.holding and waiting.attraction[0] < 0.0  # backs off, away from the lander
    # ... to yield_radius_m + RETREAT_M from it, where it stays (no pull to the spot); from
    # farther out it comes back to that distance, to go on at once when the spot is free.
    at = compute(own(n=5.0 - 60.0 - RETREAT_M, e=5.0, vn=0.0), [lander], spot, p, own_id=2).diagnostics
    assert at.holding and at.attraction == (0.0, 0.0)
    far = compute(own(n=-90.0, e=5.0, vn=0.0), [lander], spot, p, own_id=2).diagnostics
    assert far.holding and far.attraction[0] > 0.0
    # The lower id goes first: seen from the other side, nobody holds it back.
    going = compute(own(n=-40.0, vn=0.0), [nb(sid=3, n=5.0, e=5.0, vn=0.0)], spot, p, own_id=2).diagnostics
    assert not going.holding and going.attraction != (0.0, 0.0)
    # A vehicle that is leaving our spot does not hold us; nor does one far from it.
    leaving = nb(sid=1, n=5.0, e=5.0, vn=5.0, ve=5.0)
    assert not compute(own(n=-40.0, vn=0.0), [leaving], spot, p, own_id=2).diagnostics.holding
    assert not compute(own(n=-40.0, vn=0.0), [nb(sid=1, n=90.0, vn=0.0)], spot, p, own_id=2).diagnostics.holding
    # Far from our own spot (beyond where we would wait) we keep flying towards it.
    assert not compute(own(n=-200.0, vn=0.0), [lander], spot, p, own_id=2).diagnostics.holding


def test_a_hovering_vehicle_on_our_waypoint_makes_us_hold_and_say_so():
    p = only(yield_radius_m=60.0)
    squatter = nb(sid=9, n=0.0, e=0.0, vn=0.0, ve=0.0, kind="noncoop")  # it never gives way
    out = tick.step(tick.TickInput(1.0, own(n=-30.0, vn=0.0), (squatter,), Progress(), ControllerMemory()),
                    Mission((Target(0.0, 0.0, -10.0),)), p, 0)
    assert out.diagnostics.holding
    assert tick.output_record(out)["diag"]["holding"] is True


def _fly_suite(name, *overrides):
    from pathlib import Path

    from apfd.sim import scenario
    from apfd.sim.cli import evaluate_pair, run_pair

    sc = scenario.load(Path(__file__).resolve().parents[1] / "configs/scenarios/suite" / f"{name}.yaml", overrides)
    return evaluate_pair(sc, *run_pair(sc, 0))


def test_regression_non_avoiding_overtaker_from_behind_keeps_separation():
    """Issue 15: 8 m/s non-avoider 100 m behind a 5 m/s safe vehicle on the same line (was 0.00 m)."""
    rep = _fly_suite("overtake_noncoop")
    assert not rep.loss_of_separation and not rep.deadlock, rep.min_separation_m
    hole = _fly_suite("overtake_noncoop", "apf.evade_noncoop=false")
    assert hole.loss_of_separation  # without feature 7 the hole is still there


def test_regression_offset_head_on_is_passed_right_side_to_right_side():
    """Issue 15 (Monte Carlo e401, e2955): 36 m apart, each with the other on its right (was 14.3 m)."""
    rep = _fly_suite("offset_head_on")
    assert not rep.loss_of_separation and not rep.deadlock, rep.min_separation_m
    assert rep.min_separation_m > 30.0
    alone = _fly_suite("offset_head_on", "apf.coop_guard_m=0")
    assert alone.min_separation_m > 30.0  # the side rule alone keeps it
    hole = _fly_suite("offset_head_on", "apf.tie_break_coop_turn_m_s=0", "apf.coop_guard_m=0")
    assert hole.loss_of_separation  # giving way to the right crosses the other's track


def _fly_mc(name, *overrides):
    from pathlib import Path

    from apfd.sim import scenario
    from apfd.sim.cli import evaluate_pair, run_pair

    path = Path(__file__).resolve().parents[1] / "configs/scenarios/mc" / f"{name}.yaml"
    seed = int(path.read_text().split("--seed ")[1].split()[0])  # the header's re-run line
    sc = scenario.load(path, overrides)
    return evaluate_pair(sc, *run_pair(sc, seed))


@pytest.mark.slow
@pytest.mark.parametrize("name,hole", [("e8632", ("apf.coop_guard_m=0",)),
                                       ("e6358", ("apf.coop_guard_m=0", "apf.tie_break_coop_turn_m_s=0")),
                                       ("e13109", ()),  # coop_brake_m_s2 or the pair's closing each fix it
                                       ("e14276", ())])
def test_regression_mc_crowds_keep_separation(name, hole):
    """Issue 15: cooperative crowds of the Monte Carlo: two of 8 vehicles (14.1 m and 6.7 m on
    a2d38bb), two of 6 (13.2 m and 14.7 m on 0699b27)."""
    rep = _fly_mc(name)
    assert not rep.loss_of_separation and not rep.deadlock, rep.min_separation_m
    if hole:
        assert _fly_mc(name, *hole).loss_of_separation  # without the features the hole is still there


@pytest.mark.slow
def test_regression_mc_crowd_side_by_side_with_delayed_beacons_keeps_separation():
    """Issue 15: MC encounter 21498 (6 vehicles, beacon delay 0.48 s): 9.4 m on 0699b27 and 470ac4c."""
    rep = _fly_mc("e21498")
    assert not rep.loss_of_separation and not rep.deadlock, rep.min_separation_m


def test_regression_destinations_closer_than_ds_both_land_one_after_the_other():
    """Issue 15: landing spots 10 m apart: one lands, the other waits, then lands (was: circling)."""
    rep = _fly_suite("close_goals")
    assert not rep.loss_of_separation and not rep.deadlock
    assert all(v.completed for v in rep.vehicles)
    first, second = sorted(rep.vehicles, key=lambda v: v.total_time_s)
    assert first.id == 0  # the lower id goes first
    hole = _fly_suite("close_goals", "apf.yield_radius_m=0")
    assert hole.deadlock  # without feature 8 they circle for ever


@pytest.mark.parametrize("geometry", ["crossing_90", "head_on"])
def test_a_non_avoider_twice_as_fast_on_a_collision_course_is_still_avoided(geometry):
    """Issue 15's boundary: own 5 m/s, a non-avoider at 10 m/s (the model's top speed) meeting it
    25 s after the start, faults off. Measured: 25 m crossing, 21 m head-on; the boundary lies near
    3x (own 3.3 m/s: 15.5 m crossing, 14.5 m head-on)."""
    from apfd.sim import scenario
    from apfd.sim.cli import evaluate_pair, run_pair

    start, goal = ((0.0, 250.0), (0.0, -300.0)) if geometry == "crossing_90" else ((250.0, 0.0), (-300.0, 0.0))

    def fly(apf):
        sc = scenario.from_dict({"name": geometry, "apf": apf, "vehicles": [
            {"id": 0, "start": {"north": -125.0, "east": 0.0}, "waypoints": [{"north": 200.0, "east": 0.0}],
             "v_max": 5},
            {"id": 1, "start": {"north": start[0], "east": start[1]},
             "waypoints": [{"north": goal[0], "east": goal[1]}], "v_max": 10, "avoid": False}]})
        return evaluate_pair(sc, *run_pair(sc, 0))

    rep = fly({"preset": "safe"})
    assert not rep.loss_of_separation and not rep.deadlock, rep.min_separation_m
    assert fly({"preset": "safe", "evade_noncoop": False}).min_separation_m < rep.min_separation_m
