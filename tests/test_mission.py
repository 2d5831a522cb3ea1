"""The mission sequencer (apfd.core.mission): target, arrival, done."""

from __future__ import annotations

from apfd.core.apf import Target
from apfd.core.mission import Mission, Progress, advance, target
from apfd.core.state import OwnState

PLAN = Mission((Target(100.0, 0.0, -10.0), Target(100.0, 50.0, -10.0), Target(0.0, 0.0, -10.0)),
               arrival_radius_m=1.0)


def test_target_is_the_current_waypoint_and_none_when_done():
    assert target(PLAN, Progress()) == PLAN.waypoints[0]
    assert target(PLAN, Progress(2)) == PLAN.waypoints[2]
    assert target(PLAN, Progress(3)) is None
    assert Progress(3).done(PLAN) and not Progress(2).done(PLAN)


def test_arrival_is_horizontal_within_the_radius():
    assert advance(PLAN, Progress(), OwnState(99.0, 0.5, -10.0)).index == 0  # 1.118 m away
    assert advance(PLAN, Progress(), OwnState(99.0, 0.0, -10.0)).index == 1  # exactly 1 m: arrived
    assert advance(PLAN, Progress(), OwnState(99.3, 0.5, -50.0)).index == 1  # altitude does not count
    assert advance(PLAN, Progress(), OwnState(98.9, 0.0, -10.0)).index == 0


def test_progress_unchanged_is_the_same_object():
    p = Progress(1)
    assert advance(PLAN, p, OwnState(0.0, 0.0, -10.0)) is p


def test_several_waypoints_at_once_and_never_backwards():
    stacked = Mission((Target(5.0, 5.0, -10.0), Target(5.2, 5.0, -10.0), Target(90.0, 0.0, -10.0)), 1.0)
    assert advance(stacked, Progress(), OwnState(5.1, 5.0, -10.0)).index == 2
    # Back at the first waypoint later: progress stays.
    assert advance(PLAN, Progress(2), OwnState(100.0, 0.0, -10.0)).index == 2


def test_empty_mission_is_done_and_advance_past_the_end_is_stable():
    empty = Mission(())
    assert Progress().done(empty) and target(empty, Progress()) is None
    assert advance(PLAN, Progress(3), OwnState(0.0, 0.0, -10.0)).index == 3
