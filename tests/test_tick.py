"""The per-tick step: mission progress, and exact JSON round trips (what replay relies on)."""

import json

from apfd.core import tick
from apfd.core.apf import ControllerMemory, Target
from apfd.core.mission import Mission, Progress
from apfd.core.presets import make_params
from apfd.core.state import NeighborState, OwnState

PLAN = Mission((Target(100.0, 0.0, -10.0), Target(100.0, 100.0, -10.0)), arrival_radius_m=1.0)


def test_waypoints_advance_and_mission_completes():
    params = make_params("paper")
    inp = tick.TickInput(0.0, OwnState(99.5, 0.0, -10.0), (), Progress(0), ControllerMemory())
    out = tick.step(inp, PLAN, params, 1)
    assert out.progress.index == 1 and not out.mission_done
    assert out.command.ve_m_s > 0  # now heading for the second waypoint
    inp2 = tick.TickInput(0.1, OwnState(100.2, 99.6, -10.0), (), out.progress, out.memory)
    out2 = tick.step(inp2, PLAN, params, 1)
    assert out2.mission_done and out2.progress.index == 2


def test_record_round_trip_is_bit_exact():
    params = make_params("safe")
    inp = tick.TickInput(12.3456789, OwnState(1.0 / 3, 2.0 / 7, -9.87654321, 0.1, 0.2, 0.3),
                         (NeighborState(2, 40.123456789, 3.3, -10.1, -5.5, 0.25, 0.0, 0.31),),
                         Progress(0), ControllerMemory())
    out = tick.step(inp, PLAN, params, 1)
    inp2 = tick.TickInput(12.4456789, inp.own, inp.neighbors, out.progress, out.memory)
    rec = json.loads(json.dumps(tick.input_record(inp2)))
    back = tick.input_from_record(rec)
    assert back == inp2
    a = tick.step(inp2, PLAN, params, 1)
    b = tick.step(back, PLAN, params, 1)
    assert tick.output_record(a) == tick.output_record(b)


def test_a_log_from_before_the_velocity_rename_still_replays():
    # Flight logs up to dcbce2d wrote own/neighbour velocity as vel_n_m_s / vel_e_m_s / vel_d_m_s.
    inp = tick.TickInput(5.0, OwnState(1.0, 2.0, -10.0, 3.0, -1.0, 0.5),
                         (NeighborState(2, 40.0, 3.0, -10.0, -5.5, 0.25, 0.1, 0.3),), Progress(0), ControllerMemory())
    rec = json.loads(json.dumps(tick.input_record(inp)))
    for state in (rec["own"], *rec["neighbors"]):
        for axis in "ned":
            state[f"vel_{axis}_m_s"] = state.pop(f"v{axis}_m_s")
    assert "vel_n_m_s" in rec["own"] and "vn_m_s" not in rec["own"]
    assert tick.input_from_record(rec) == inp
