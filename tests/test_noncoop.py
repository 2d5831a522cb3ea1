"""The `safe` preset against vehicles that do not avoid (feature 7: `_evade` and its velocity
obstacle guard `_guard`): no closing inside ds, no step into the intruder's track, a held side,
and the Monte Carlo failures each class came from (configs/scenarios/mc/) as regression scenarios."""

import math
from pathlib import Path

import pytest

from apfd.core import apf
from apfd.core.apf import ControllerMemory, Target, compute
from apfd.core.presets import make_params
from apfd.core.state import NeighborState, OwnState
from apfd.sim import scenario
from apfd.sim.cli import evaluate_pair, run_pair

REPO = Path(__file__).resolve().parents[1]
SAFE = make_params("safe")
NORTH = Target(500.0, 0.0, -10.0)


def own(n=0.0, e=0.0, vn=5.0, ve=0.0):
    return OwnState(n, e, -10.0, vn, ve, 0.0)


def intruder(n, e, vn, ve, kind="noncoop"):
    return NeighborState(7, n, e, -10.0, vn, ve, 0.0, 0.0, kind)


def towards_m_s(cmd, me: OwnState, it: NeighborState) -> float:
    dn, de = it.north_m - me.north_m, it.east_m - me.east_m
    return (cmd.vn_m_s * dn + cmd.ve_m_s * de) / math.hypot(dn, de)


def miss_m(cmd, me: OwnState, it: NeighborState) -> float:
    """Closest approach if both fly straight on (ours at the command)."""
    pn, pe = me.north_m - it.north_m, me.east_m - it.east_m
    vn, ve = cmd.vn_m_s - it.vn_m_s, cmd.ve_m_s - it.ve_m_s
    t = max(0.0, -(pn * vn + pe * ve) / (vn * vn + ve * ve))
    return math.hypot(pn + vn * t, pe + ve * t)


@pytest.mark.parametrize("kind", ["noncoop", "adsb"])
def test_head_on_inside_ds_backs_off_instead_of_closing(kind):
    # The defect harden found: 12 m head-on, 7.1 m/s towards it and 7.1 m/s sideways.
    me, it = own(), intruder(12.0, 0.0, -5.0, 0.0, kind)
    cmd = compute(me, [it], NORTH, SAFE).command
    assert towards_m_s(cmd, me, it) <= -5.0 + 1e-9  # away at least as fast as it comes
    assert abs(cmd.ve_m_s) > 5.0  # and still stepping aside
    assert math.hypot(cmd.vn_m_s, cmd.ve_m_s) <= SAFE.v_max + 1e-9


@pytest.mark.parametrize("vn", [5.0, -5.0])
def test_hovering_in_a_near_tie_does_not_step_into_its_track(vn):
    # Own vehicle hovering (no target), a vehicle passing 0.8 m to its east, going north or
    # south: the tie-break side alone sent us 10 m/s east, into it, in one of the two.
    me = own(vn=0.0)
    it = intruder(-0.4 * vn / 5.0, 0.8, vn, 0.0)
    cmd = compute(me, [it], None, SAFE).command
    assert towards_m_s(cmd, me, it) <= 0.0
    assert cmd.ve_m_s < 0.0  # west: away from its track


def test_an_attraction_across_its_track_no_longer_cancels_the_step():
    # MC encounter 2066: the waypoint lies beyond the intruder's track; the sideways
    # repulsion and the attraction cancelled and the vehicle flew on into it.
    me = own(n=-27.0, e=-25.0, vn=-8.8, ve=1.1)
    it = intruder(-41.0, -10.0, -0.9, -2.4)
    target = Target(-49.6, 44.9, -10.0)
    old = apf._guard
    try:
        apf._guard = lambda command, *args: command
        unguarded = compute(me, [it], target, SAFE).command
    finally:
        apf._guard = old
    cmd = compute(me, [it], target, SAFE).command
    radius_m = SAFE.ds + SAFE.gps_margin_m
    assert miss_m(unguarded, me, it) < SAFE.ds  # the hole
    assert miss_m(cmd, me, it) >= radius_m - 1e-6  # out of its velocity obstacle


def test_a_cooperative_vehicle_is_not_guarded():
    me, it = own(), intruder(12.0, 0.0, -5.0, 0.0, kind="beacon")
    old = apf._guard
    try:
        apf._guard = lambda *a: pytest.fail("the guard is for vehicles that do not avoid")
        compute(me, [it], NORTH, SAFE)
    finally:
        apf._guard = old


def test_the_side_is_committed_inside_min_radius():
    # A side chosen earlier is kept once the intruder is inside min_radius_m, even when the
    # side rule would now pick the other one and the hold time is over (MC encounter 1822
    # flipped at 18 m and met the intruder at 2.8 m).
    me, it = own(vn=8.0, ve=-6.0), intruder(-1.0, -17.0, 3.3, 4.4)
    fresh = compute(me, [it], NORTH, SAFE, 100.0).memory.sides[0][1]
    held = ControllerMemory(sides=((7, -fresh, 0.0),))
    out = compute(me, [it], NORTH, SAFE, 100.0, held)
    assert out.memory.sides[0][1] == -fresh


# Each was a loss of separation of `safe` on main a2d38bb (min separation then, seed of the run);
# the files are copies of what tools/safety_case wrote to configs/mc/worst/ that day, kept here
# because that folder is rewritten by every report.
MC_FAILURES = {1822: (2.79, 105609277), 1357: (4.196, 2310336098), 2066: (6.803, 3491073461)}


@pytest.mark.slow
@pytest.mark.parametrize("encounter", sorted(MC_FAILURES))
def test_mc_failures_with_a_slow_non_avoiding_vehicle_keep_separation(encounter):
    # 1822: late side flip (crossing, intruder 1.03x); 2066: attraction across its track
    # (0.88x); 1357: 8 vehicles, one non-avoiding (1.34x). safe lost separation in all three.
    was_m, seed = MC_FAILURES[encounter]
    scen = scenario.load(REPO / f"configs/scenarios/mc/e{encounter}.yaml")
    rep = evaluate_pair(scen, *run_pair(scen, seed))
    assert was_m < scen.separation_m  # it was a loss of separation
    assert rep.min_separation_m >= scen.separation_m


def test_a_faster_intruder_is_escaped_across_its_track_not_fled_from():
    # Inside the guard's radius a vehicle coming faster than we can back off: fleeing
    # straight away is a stern chase it wins (MC encounter 2584: 4.7 m); across its track
    # the miss grows. Never towards it.
    p = make_params("safe", {"v_max": 5.0})
    me, it = own(vn=0.0), intruder(-12.0, 0.5, 9.0, 0.0)
    cmd = compute(me, [it], NORTH, p).command
    assert towards_m_s(cmd, me, it) <= 1e-9
    assert abs(cmd.ve_m_s) > abs(cmd.vn_m_s)
    assert math.hypot(cmd.vn_m_s, cmd.ve_m_s) == pytest.approx(5.0)



def test_three_non_avoiders_are_guarded_together_not_one_after_the_other():
    # Each guard applied in turn: a later one moves the command back into an earlier one's
    # velocity obstacle (MC encounter 6452, three non-avoiders at once: 3.7 m). Together, a
    # velocity that keeps out of all three is found.
    me = own(vn=0.0)
    them = (intruder(27.3, -9.3, 4.0, 3.4), intruder(-20.8, 43.4, -2.5, -3.2), intruder(22.2, -20.6, 0.2, 1.1))
    guards = [(x, (-x.north_m, -x.east_m), math.hypot(x.north_m, x.east_m), 17.0, 0, 0.0) for x in them]
    in_turn = (SAFE.v_max, 0.0)
    for x, rel, d, radius, side, _ in guards:
        in_turn = apf._guard(in_turn, x, rel, d, radius, side, SAFE.v_max)
    assert min(miss_m(apf.VelocityCommand(*in_turn, 0.0), me, x) for x in them) < 17.0 - 1.0  # the defect
    both = apf.guard_all((SAFE.v_max, 0.0), guards, SAFE.v_max)
    assert min(miss_m(apf.VelocityCommand(*both, 0.0), me, x) for x in them) >= 17.0 - 1e-6
    assert math.hypot(*both) <= SAFE.v_max + 1e-9
    assert both[0] > 0.0  # still on its way north
    # With two of them the guards stay in turn (scored together, more MC encounters got worse).
    assert apf.guard_all((SAFE.v_max, 0.0), guards[:2], SAFE.v_max) == apf._guard(
        apf._guard((SAFE.v_max, 0.0), *guards[0][:4], 0, SAFE.v_max), *guards[1][:4], 0, SAFE.v_max)


@pytest.mark.slow
def test_mc_encounter_with_three_non_avoiders_keeps_separation():
    # Encounter 6452 of today's model (seed 2026): three non-avoiding vehicles at once, guarded
    # one after the other, came within 3.7 m; guarded together 16.4 m.
    from apfd.mc import model as mc_model, runner

    m = mc_model.load(REPO / "configs/mc/default.yaml")
    (row,) = runner.run_encounter(m, 2026, 6452, ("safe",))
    assert row["n_noncooperative"] == 3
    assert not row["los"] and row["min_sep_m"] >= 15.0
