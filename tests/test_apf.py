"""The paper's controller (eq. 1-3) at its boundaries and at the paper's own numbers."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apfd.core.apf import ApfParams, Target, attraction_speed, compute, gated_in, repulsion_speed
from apfd.core.presets import make_params
from apfd.core.state import NeighborState, OwnState

PAPER = make_params("paper")
SAFE = make_params("safe")


def own_at(n=0.0, e=0.0, d=-10.0, vn=0.0, ve=0.0):
    return OwnState(n, e, d, vn, ve, 0.0)


def nb(sid, n, e, vn=0.0, ve=0.0, d=-10.0, age=0.0, kind="beacon"):
    return NeighborState(sid, n, e, d, vn, ve, 0.0, age, kind)


# --- eq. 1 -----------------------------------------------------------------------------

def test_attraction_full_speed_beyond_d0():
    assert attraction_speed(58.01, 10, 58, 15) == 10
    assert attraction_speed(500, 10, 58, 15) == 10


def test_attraction_half_speed_between_ds_and_d0():
    assert attraction_speed(58.0, 10, 58, 15) == 5  # d0 itself belongs to the middle band
    assert attraction_speed(30, 10, 58, 15) == 5
    assert attraction_speed(15.0, 10, 58, 15) == 5  # at ds: eq. 1's pole is capped


def test_attraction_inner_zone_decreases_to_vmax_over_ds():
    speeds = [attraction_speed(d, 10, 58, 15) for d in (14.9, 13, 10, 5, 1, 0)]
    assert all(a >= b for a, b in zip(speeds, speeds[1:]))
    assert speeds[0] == 5  # min(v_max/2, ...) just inside ds
    assert attraction_speed(10, 10, 58, 15) == pytest.approx(2.0)  # v_max / (ds - d)
    assert attraction_speed(0, 10, 58, 15) == pytest.approx(10 / 15)


# --- eq. 2 and 3 -----------------------------------------------------------------------

def test_repulsion_is_vmax_at_25m_with_alpha_004():
    assert repulsion_speed(25.0, 10.0, 0.04) == pytest.approx(10.0)
    assert repulsion_speed(50.0, 10.0, 0.04) == pytest.approx(5.0)


def test_repulsion_finite_at_zero_distance():
    assert math.isfinite(repulsion_speed(0.0, 10.0, 0.04))


def test_interaction_starts_at_150m_for_ttr_15_and_10ms():
    assert gated_in(149.9, 10.0, 15.0)
    assert not gated_in(150.0, 10.0, 15.0)
    # In the controller: the neighbour's speed (not ours) decides.
    inside = compute(own_at(), [nb(1, 149.0, 0, vn=-10)], Target(500, 0, -10), PAPER)
    outside = compute(own_at(vn=10), [nb(1, 151.0, 0, vn=-10)], Target(500, 0, -10), PAPER)
    assert inside.diagnostics.neighbors[0].gated_in
    assert not outside.diagnostics.neighbors[0].gated_in


def test_paper_never_avoids_a_hovering_neighbour():
    out = compute(own_at(vn=10), [nb(1, 5.0, 0.0)], Target(500, 0, -10), PAPER)
    assert not out.diagnostics.neighbors[0].gated_in
    assert out.command.vn_m_s == pytest.approx(10.0)


def test_repulsion_points_away_and_sum_limited_to_vmax():
    out = compute(own_at(), [nb(1, 10.0, 0, vn=-10)], None, PAPER)
    assert out.diagnostics.repulsion_sum[0] == pytest.approx(-10.0)
    assert out.diagnostics.repulsion_clipped
    assert out.command.vn_m_s == pytest.approx(-10.0)


def test_total_limited_to_vmax_and_reported():
    # Attraction east 10, repulsion south 10 -> sum 14.1, limited to 10.
    out = compute(own_at(), [nb(1, 25.0, 0, vn=-10)], Target(0, 500, -10), PAPER)
    c = out.command
    assert math.hypot(c.vn_m_s, c.ve_m_s) == pytest.approx(10.0)
    assert out.diagnostics.command_clipped
    assert c.ve_m_s == pytest.approx(c.vn_m_s * -1)


def test_symmetric_head_on_stands_off_at_25m():
    # The paper's stand-off: at 25 m repulsion equals attraction, straight along the line.
    out = compute(own_at(vn=0), [nb(1, 25.0, 0.0, vn=-10)], Target(500, 0, -10), PAPER)
    assert out.command.vn_m_s == pytest.approx(0.0, abs=1e-9)
    assert out.command.ve_m_s == pytest.approx(0.0, abs=1e-9)


def test_coincident_positions_give_a_finite_defined_command():
    for target in (Target(100, 0, -10), Target(0, 0, -10), None):
        out = compute(own_at(), [nb(1, 0.0, 0.0, vn=5)], target, PAPER, own_id=3)
        c = out.command
        assert all(math.isfinite(v) for v in (c.vn_m_s, c.ve_m_s, c.vd_m_s))
        assert math.hypot(c.vn_m_s, c.ve_m_s) <= PAPER.v_max + 1e-9
    # With a course, the escape is to the right of it.
    out = compute(own_at(), [nb(1, 0.0, 0.0, vn=5)], Target(100, 0, -10), PAPER)
    assert out.diagnostics.repulsion_sum[1] > 0


def test_vertical_term_holds_altitude_and_is_bounded():
    low = compute(own_at(d=-2.0), [], Target(100, 0, -10), PAPER).command
    high = compute(own_at(d=-40.0), [], Target(100, 0, -10), PAPER).command
    level = compute(own_at(d=-10.0), [], Target(100, 0, -10), PAPER).command
    assert low.vd_m_s == pytest.approx(-PAPER.climb_max_m_s)
    assert high.vd_m_s == pytest.approx(PAPER.descent_max_m_s)
    assert level.vd_m_s == 0.0


def test_target_reached_gives_zero_attraction():
    out = compute(own_at(100, 0), [], Target(100, 0, -10), PAPER)
    assert out.diagnostics.attraction == (0.0, 0.0)


def test_paper_preset_has_every_safe_feature_off():
    assert PAPER == ApfParams()
    assert not (PAPER.tie_break or PAPER.closing_gate or PAPER.predict)
    assert PAPER.min_radius_m == PAPER.gps_margin_m == PAPER.accel_limit_m_s2 == 0.0


# --- properties ------------------------------------------------------------------------

coord = st.floats(-2000, 2000, allow_nan=False)
speed = st.floats(-30, 30, allow_nan=False)
neighbours = st.lists(st.builds(nb, st.integers(1, 50), coord, coord, speed, speed,
                                st.floats(-100, 0), st.floats(0, 10)), max_size=8)


@settings(max_examples=300, deadline=None)
@given(coord, coord, speed, speed, neighbours, st.one_of(st.none(), st.builds(Target, coord, coord, st.just(-10.0))),
       st.sampled_from([PAPER, SAFE]))
def test_command_is_finite_and_within_vmax(n, e, vn, ve, nbs, target, params):
    out = compute(own_at(n, e, vn=vn, ve=ve), nbs, target, params, now_s=1.0)
    c = out.command
    assert all(math.isfinite(v) for v in (c.vn_m_s, c.ve_m_s, c.vd_m_s))
    assert math.hypot(c.vn_m_s, c.ve_m_s) <= params.v_max * (1 + 1e-9)


@settings(max_examples=300, deadline=None)
@given(coord, coord, speed, speed)
def test_repulsion_points_away_from_the_neighbour(dn, de, vn, ve):
    if math.hypot(dn, de) < 1e-3:
        return
    out = compute(own_at(), [nb(1, dn, de, vn, ve)], None, PAPER)
    term = out.diagnostics.neighbors[0]
    if term.gated_in:
        # Dot product of repulsion with (neighbour -> us) is positive: straight away.
        rn, re_ = term.repulsion
        assert rn * -dn + re_ * -de > 0
        assert abs(rn * -de - re_ * -dn) <= 1e-6 * math.hypot(rn, re_) * math.hypot(dn, de)
