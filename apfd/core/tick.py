"""One control tick as a pure function: the very step the daemon, the fast simulator and
the replay tool all run, so that a recorded input gives the recorded command bit for bit.

A tick: advance the mission on the vehicle's position, then ask the controller for a
velocity. Inputs and outputs are plain values that serialise to JSON and back exactly
(``to_record`` / ``from_record``) for the flight log.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from apfd.core import apf, mission
from apfd.core.apf import ApfParams, ControllerMemory, Diagnostics
from apfd.core.mission import Mission, Progress
from apfd.core.state import NeighborState, OwnState, VelocityCommand


@dataclass(frozen=True, slots=True)
class TickInput:
    t_s: float  # tick time (monotonic clock of the vehicle's process, or simulated)
    own: OwnState
    neighbors: tuple[NeighborState, ...]
    progress: Progress
    memory: ControllerMemory


@dataclass(frozen=True, slots=True)
class TickOutput:
    command: VelocityCommand
    diagnostics: Diagnostics
    progress: Progress
    memory: ControllerMemory
    mission_done: bool


def step(inp: TickInput, plan: Mission, params: ApfParams, own_id: int) -> TickOutput:
    """Advance the mission and compute this tick's command (hover once the mission is done)."""
    progress = mission.advance(plan, inp.progress, inp.own)
    target = mission.target(plan, progress)
    if target is None:
        # Mission done: hold the last waypoint's position, still repelled by neighbours.
        last = plan.waypoints[-1] if plan.waypoints else None
        out = apf.compute(inp.own, inp.neighbors, None, params, inp.t_s, inp.memory, own_id)
        vd = apf.vertical_speed(inp.own, last, params) if last is not None else 0.0
        command = VelocityCommand(out.command.vn_m_s, out.command.ve_m_s, vd)
        return TickOutput(command, out.diagnostics, progress, out.memory, True)
    out = apf.compute(inp.own, inp.neighbors, target, params, inp.t_s, inp.memory, own_id)
    return TickOutput(out.command, out.diagnostics, progress, out.memory, False)


# --- the flight-log form --------------------------------------------------------------

_OWN_FIELDS = tuple(f.name for f in fields(OwnState))
_NEIGHBOR_FIELDS = tuple(f.name for f in fields(NeighborState))
# Flight logs written before velocity was spelled vn_m_s / ve_m_s / vd_m_s: still replayed.
_OLD_KEYS = {"vel_n_m_s": "vn_m_s", "vel_e_m_s": "ve_m_s", "vel_d_m_s": "vd_m_s"}


def _state_fields(rec: dict) -> dict:
    if "vel_n_m_s" not in rec:
        return rec
    return {_OLD_KEYS.get(k, k): v for k, v in rec.items()}


def _as_dict(value, names: tuple[str, ...]) -> dict:
    # dataclasses.asdict() deep-copies recursively: ~30x slower for these flat records,
    # and the daemon writes one per tick with every neighbour in it.
    return {name: getattr(value, name) for name in names}


def input_record(inp: TickInput) -> dict:
    return {
        "t_s": inp.t_s,
        "own": _as_dict(inp.own, _OWN_FIELDS),
        "neighbors": [_as_dict(n, _NEIGHBOR_FIELDS) for n in inp.neighbors],
        "progress": inp.progress.index,
        "memory": {"last_t_s": inp.memory.last_t_s, "last_command": list(inp.memory.last_command),
                   "sides": [list(s) for s in inp.memory.sides],
                   "gated": [list(g) for g in inp.memory.gated]},
    }


def input_from_record(rec: dict) -> TickInput:
    mem = rec["memory"]
    return TickInput(
        t_s=rec["t_s"],
        own=OwnState(**_state_fields(rec["own"])),
        neighbors=tuple(NeighborState(**_state_fields(n)) for n in rec["neighbors"]),
        progress=Progress(rec["progress"]),
        memory=ControllerMemory(mem["last_t_s"], tuple(mem["last_command"]),
                                tuple(tuple(s) for s in mem["sides"]),
                                tuple(tuple(g) for g in mem.get("gated", ()))),
    )


def output_record(out: TickOutput) -> dict:
    d = out.diagnostics
    return {
        "command": [out.command.vn_m_s, out.command.ve_m_s, out.command.vd_m_s],
        "progress": out.progress.index,
        "mission_done": out.mission_done,
        "diag": {
            "target_distance_m": d.target_distance_m,
            "attraction": list(d.attraction),
            "repulsion_sum": list(d.repulsion_sum),
            "repulsion_clipped": d.repulsion_clipped,
            "command_clipped": d.command_clipped,
            "rate_limited": d.rate_limited,
            "caution": d.caution,
            "holding": d.holding,
            "neighbors": [{"id": t.sender_id, "distance_m": t.distance_m, "gated_in": t.gated_in,
                           "repulsion": list(t.repulsion), "reason": t.reason} for t in d.neighbors],
        },
    }
