"""Encounter *i* of a model and a seed, as a scenario: a pure, counter-based function.

Each factor draws from its own Philox stream, keyed by (seed; i, attempt, factor, vehicle)
through :class:`numpy.random.SeedSequence`. So encounter *i* is the same whatever other
encounters were drawn before it (any one can be regenerated alone, any worker can draw any
batch), and changing one factor's distribution leaves every other factor's draws alone.
Only ``Generator.random`` is used (stable across numpy versions); the rest is arithmetic.

Geometry (north-up, metres, the own vehicle is vehicle 0 and always avoids):

* the own vehicle flies north at its ``v_max`` through the origin, where it would be at the
  unmitigated closest approach (CPA), ``time_to_cpa_s`` after the start;
* intruder *j* flies a straight course turned ``crossing_angle_deg`` left or right of the own
  course, at its ``v_max``; at its CPA time (the own one, plus ``cpa_jitter_s`` for the third
  vehicle on) it is ``miss_distance_m`` from the own vehicle, across their relative velocity;
* every route ends ``leg_after_cpa_m`` past its CPA point (past ``d0``, so the CPA is flown
  at full speed), or, for a neighbouring destination, ``gap_m`` from the own destination;
  an intruder whose destination would otherwise fall within ``min_destination_separation_m``
  of an earlier vehicle's flies on past its CPA in 25 m steps until it does not (overtaking
  on the same course would else always end in neighbouring destinations: that case is
  its own factor, ``destinations.neighbouring``);
* a vehicle with a start delay hovers that long first, its start moved up accordingly;
* a hovering intruder holds its CPA point; a non-cooperative one beacons but does not avoid;
* starts are placed so that, accelerating from a hover, each vehicle is at its CPA point on
  time (``_lag_s``); encounters whose vehicles would start closer than
  ``min_start_separation_m`` are stretched in time (up to ``max_time_to_cpa_s``), then drawn
  again (a new attempt number: still a pure function of (model, seed, i)).

The nominal factors (what was drawn) go with the scenario; what actually happened without
avoidance is the ``off`` run's measurement.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from apfd.mc.model import Dist, EncounterModel
from apfd.sim import scenario as scenario_mod
from apfd.sim.model import DEFAULT_PARAMS
from apfd.sim.scenario import Scenario

__all__ = ["Encounter", "encounter", "run_seed", "MAX_ATTEMPTS"]

MAX_ATTEMPTS = 20
_ACCEL_M_S2 = DEFAULT_PARAMS.WPNAV_ACCEL_M_S2
_VEL_TC_S = DEFAULT_PARAMS.vel_tc_s
_MIN_ALTITUDE_M = 5.0
_LEG_STEP_M = 25.0
_MAX_LEG_EXTENSION_M = 250.0


@dataclass(frozen=True)
class Encounter:
    """One sampled encounter: its scenario document, the scenario, the engine seed, the factors."""

    index: int
    seed: int  # the fast engine's seed for every preset of this encounter (paired)
    document: dict[str, Any]  # what a scenario file of it holds (scenario.from_dict input)
    scenario: Scenario
    factors: dict[str, Any]


class _Streams:
    """Uniform draws for one (seed, encounter, attempt), one stream per named factor."""

    def __init__(self, seed: int, index: int, attempt: int) -> None:
        self.key = (index, attempt)
        self.seed = seed

    def u(self, name: str, n: int = 2) -> np.ndarray:
        ss = np.random.SeedSequence(self.seed, spawn_key=(*self.key, zlib.crc32(name.encode())))
        return np.random.Generator(np.random.Philox(ss)).random(n)

    def draw(self, dist: Dist, name: str) -> float:
        a, b = self.u(name)
        return dist.sample(float(a), float(b))

    def chance(self, p: float, name: str) -> bool:
        return float(self.u(name, 1)[0]) < p

    def flip(self, probability: Dist, name: str) -> bool:
        """True with a probability that is itself drawn from ``probability``."""
        return self.chance(self.draw(probability, f"p_{name}"), name)


def run_seed(seed: int, index: int) -> int:
    """The engine seed of encounter ``index`` (32 bits: readable in a scenario file)."""
    return int(np.random.SeedSequence(seed, spawn_key=(index, 0xE9)).generate_state(1, np.uint32)[0])


def _lag_s(v: float) -> float:
    """How far behind a constant-speed vehicle one starting from a hover falls (time units):
    the velocity lag's time constant plus the acceleration ramp, v / (2 a)."""
    return _VEL_TC_S + v / (2.0 * _ACCEL_M_S2)


def _r(x: float) -> float:
    return float(round(x, 3))  # millimetres: scenario files stay readable, and are exact as written


def _count(m: EncounterModel, s: _Streams) -> int:
    u = float(s.u("vehicle_count", 1)[0])
    acc = 0.0
    for n, w in m.vehicle_count:
        acc += w
        if u < acc:
            return n
    return m.vehicle_count[-1][0]


def _attempt(m: EncounterModel, seed: int, index: int, attempt: int) -> tuple[dict, dict, float]:
    s = _Streams(seed, index, attempt)
    n = _count(m, s)
    t_cpa = s.draw(m["geometry.time_to_cpa_s"], "time_to_cpa_s")
    speeds = [s.draw(m["speeds.v_max_m_s"], f"v_max/{j}") for j in range(n)]
    base_alt = s.draw(m["altitude.mission_m"], "mission_altitude")
    intr: list[dict[str, Any]] = []
    for j in range(1, n):
        side = 1.0 if s.chance(0.5, f"side/{j}") else -1.0
        intr.append({
            "angle": s.draw(m["geometry.crossing_angle_deg"], f"angle/{j}"),
            "turn": side,
            "miss": s.draw(m["geometry.miss_distance_m"], f"miss/{j}"),
            "miss_side": 1.0 if s.chance(0.5, f"miss_side/{j}") else -1.0,
            "jitter": s.draw(m["geometry.cpa_jitter_s"], f"jitter/{j}") if j >= 2 else 0.0,
            "hover": s.flip(m["kinds.hover"], f"hover/{j}"),
            "noncoop": s.flip(m["kinds.noncooperative"], f"noncoop/{j}"),
            "delay": s.draw(m["kinds.start_delay_s"], f"delay/{j}"),
            "neighbour": s.flip(m["destinations.neighbouring"], f"dest/{j}"),
            "gap": s.draw(m["destinations.gap_m"], f"gap/{j}"),
            "gap_dir": 2.0 * math.pi * float(s.u(f"gap_dir/{j}", 1)[0]),
            "alt_offset": s.draw(m["altitude.offset_m"], f"alt_offset/{j}"),
        })
    climbs = [s.draw(m["altitude.climb_m"], f"climb/{j}") for j in range(n)]
    faults = {k.split(".", 1)[1]: _r(s.draw(m[k], k)) for k in m.factors if k.startswith("faults.")}

    t = t_cpa
    while True:
        doc, info = _geometry(m, t, speeds, base_alt, climbs, intr)
        if info["min_start_separation_m"] >= m.min_start_separation_m or t >= m.max_time_to_cpa_s:
            break
        t = min(m.max_time_to_cpa_s, 1.5 * t)
    doc["faults"] = faults
    doc["separation_m"] = m.separation_m
    v0 = speeds[0]
    avoiding = [speeds[0]] + [speeds[j] for j, it in enumerate(intr, 1) if not it["noncoop"] and not it["hover"]]
    noncoop = [speeds[j] for j, it in enumerate(intr, 1) if it["noncoop"] and not it["hover"]]
    first = intr[0]
    factors = {
        "n_vehicles": n,
        "cooperative": not any(it["noncoop"] or it["hover"] for it in intr),
        "n_noncooperative": sum(it["noncoop"] and not it["hover"] for it in intr),
        "n_hover": sum(it["hover"] for it in intr),
        "noncooperative_share": _r(sum(it["noncoop"] or it["hover"] for it in intr) / len(intr)),
        "crossing_angle_deg": _r(first["angle"]),
        "miss_distance_m": _r(first["miss"]),
        "time_to_cpa_s": _r(t),
        "own_v_max_m_s": _r(v0),
        "speed_ratio": _r(max(speeds[1:]) / v0),
        "noncooperative_speed_ratio": _r(max(noncoop) / min(avoiding)) if noncoop else None,
        "neighbouring_destination": any(it["neighbour"] for it in intr),
        "altitude_difference_m": _r(min(abs(it["alt_offset"]) for it in intr)),
        "climbing": any(abs(c) > 0 for c in climbs),
        "start_delay": any(it["delay"] > 0 for it in intr),
        "min_start_separation_m": _r(info["min_start_separation_m"]),
        **{k: v for k, v in faults.items()},
    }
    return doc, factors, info["min_start_separation_m"]


def _geometry(m: EncounterModel, t_cpa: float, speeds: list[float], base_alt: float, climbs: list[float],
              intr: list[dict[str, Any]]) -> tuple[dict, dict]:
    v0 = speeds[0]
    leg = m.leg_after_cpa_m
    own_start = (-v0 * max(0.0, t_cpa - _lag_s(v0)), 0.0)
    own_dest = (leg, 0.0)
    alt0 = base_alt
    vehicles = [_vehicle(0, own_start, own_dest, v0, alt0, climbs[0], avoid=True)]
    starts = [own_start]
    dests = [own_dest]
    for j, it in enumerate(intr, 1):
        v = speeds[j]
        tj = max(1.0, t_cpa + it["jitter"])
        heading = math.radians(it["angle"]) * it["turn"]
        cn, ce = math.cos(heading), math.sin(heading)
        own_at = (v0 * (tj - t_cpa), 0.0)  # the own vehicle at this intruder's CPA time
        wn, we = v * cn - v0, v * ce  # relative velocity
        w = math.hypot(wn, we)
        nn, ne = ((-we / w, wn / w) if w > 1e-9 else (0.0, 1.0))
        nn, ne = nn * it["miss_side"], ne * it["miss_side"]
        cpa = (own_at[0] + it["miss"] * nn, own_at[1] + it["miss"] * ne)
        alt = max(_MIN_ALTITUDE_M, alt0 + it["alt_offset"])
        if it["hover"]:
            vehicles.append({"id": j, "start": _pt(cpa), "hover": True, "altitude_m": _r(alt)})
            starts.append(cpa)
            continue
        delay = min(it["delay"], max(0.0, tj - _lag_s(v)))
        run_m = v * max(0.0, tj - delay - _lag_s(v))
        if it["neighbour"]:
            dest = (own_dest[0] + it["gap"] * math.cos(it["gap_dir"]), own_dest[1] + it["gap"] * math.sin(it["gap_dir"]))
            start = (dest[0] - cn * (leg + run_m), dest[1] - ce * (leg + run_m))
        else:
            start = (cpa[0] - cn * run_m, cpa[1] - ce * run_m)
            leg_j = leg
            dest = (cpa[0] + cn * leg_j, cpa[1] + ce * leg_j)
            while leg_j < leg + _MAX_LEG_EXTENSION_M and \
                    min(math.dist(dest, d) for d in dests) < m.min_destination_separation_m:
                leg_j += _LEG_STEP_M  # only drawn neighbours land close together (see the module doc)
                dest = (cpa[0] + cn * leg_j, cpa[1] + ce * leg_j)
        dests.append(dest)
        vehicles.append(_vehicle(j, start, dest, v, alt, climbs[j], avoid=not it["noncoop"], delay=delay))
        starts.append(start)
    sep = min(math.dist(a, b) for i, a in enumerate(starts) for b in starts[i + 1:])
    return {"vehicles": vehicles}, {"min_start_separation_m": sep}


def _pt(p: tuple[float, float]) -> dict[str, float]:
    return {"north": _r(p[0]), "east": _r(p[1])}


def _vehicle(vid: int, start, dest, v_max: float, alt: float, climb: float, *, avoid: bool,
             delay: float = 0.0) -> dict[str, Any]:
    out: dict[str, Any] = {"id": vid, "start": _pt(start), "waypoints": [_pt(dest)], "v_max": _r(v_max),
                           "altitude_m": _r(alt)}
    if climb:
        out["start_altitude_m"] = _r(max(_MIN_ALTITUDE_M, alt + climb))
    if not avoid:
        out["avoid"] = False
    if delay > 0:
        out["start_delay_s"] = _r(delay)
    return out


def encounter(model: EncounterModel, seed: int, index: int) -> Encounter:
    """Encounter ``index`` of ``model`` under ``seed`` (a pure function of the three)."""
    for attempt in range(MAX_ATTEMPTS):
        doc, factors, sep = _attempt(model, seed, index, attempt)
        if sep >= model.min_start_separation_m:
            break
    factors["attempts"] = attempt + 1
    name = f"{model.name}-s{seed}-e{index}"
    document = {"name": name, "description": f"encounter {index} of model {model.name}, seed {seed}",
                "apf": {"preset": "safe"}, **doc}
    return Encounter(index, run_seed(seed, index), document, scenario_mod.from_dict(document, name), factors)
