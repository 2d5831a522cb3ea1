"""The ground-truth track format that every engine produces and :mod:`apfd.sim.metrics` reads.

A :class:`Track` is one vehicle's *true* state (not what its GPS said) sampled over a run,
in the scenario's NED frame about the scenario origin, with time in seconds since the
mission start: the common instant at which every vehicle is airborne at the mission
altitude and begins to fly (the paper's clock starts "from the moment UAVs are airborne").

Engine contract
---------------
Both engines take a validated :class:`apfd.sim.scenario.Scenario` and a seed, and return a
:class:`RunResult`::

    apfd.sim.fast.run(scenario, seed=0, *, progress=None) -> RunResult
    apfd.sim.stack.run_scenario(scenario, seed=0, *, progress=None) -> RunResult

``progress`` is ``None`` or a callable taking one line of text (the CLI prints it on
stderr). ``RunResult.reference`` is the same scenario flown with avoidance off
(``scenario.reference()``) when the engine flew it in the same go (the stack engine runs
both groups at once, in real time); when it is ``None`` the caller runs
``engine.run(scenario.reference(), seed)`` itself (the fast engine leaves it to the CLI).
The stack engine's existing ``run(plan: StackPlan, ...)`` is its own lower-level entry; the
CLI calls ``run_scenario`` and imports :mod:`apfd.sim.stack` lazily, only for
``--engine stack``.

What a track must hold, and what the stack engine fills it from:

* ``t_s``, ``north_m``, ``east_m``, ``down_m``, ``vn_m_s``, ``ve_m_s``, ``vd_m_s``: truth
  samples (the fake autopilot's truth file), any rate >= 10 Hz, increasing times. The
  engines need not share a time grid; metrics resample.
* ``airborne[k]``: 1 while the vehicle is off the ground (truth ``landed`` false).
* ``wp_reached[k]``: waypoints reached so far by the vehicle's own mission sequencer (the
  daemon's ``progress`` index; the stack reads it from the flight log's tick records with
  :func:`progress_at`).
* ``t_start_s``: the mission start (normally 0.0). ``t_landed_s``: the first time after the
  start at which the vehicle is on the ground and disarmed (the LAND touchdown), or None.
* ``start`` / ``waypoints``: the planned route, for plots; ``hover`` / ``avoid`` as in the
  scenario.

:func:`track_from_truth` builds a Track from truth-file records (dicts with ``t_s`` in
unix seconds, ``north_m`` ... ``vd``, ``armed``, ``landed``), which is all the stack needs.
"""

from __future__ import annotations

import bisect
from array import array
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

__all__ = ["Track", "RunResult", "track_from_truth", "progress_at"]


@dataclass
class Track:
    """One vehicle's true trajectory over a run (see the module docstring)."""

    vehicle_id: int
    start: tuple[float, float]  # planned start (north, east), m
    waypoints: tuple[tuple[float, float], ...]  # planned waypoints (north, east), m
    avoid: bool = True
    hover: bool = False
    t_start_s: float = 0.0
    t_landed_s: float | None = None
    t_s: array = field(default_factory=lambda: array("d"))
    north_m: array = field(default_factory=lambda: array("d"))
    east_m: array = field(default_factory=lambda: array("d"))
    down_m: array = field(default_factory=lambda: array("d"))
    vn_m_s: array = field(default_factory=lambda: array("d"))
    ve_m_s: array = field(default_factory=lambda: array("d"))
    vd_m_s: array = field(default_factory=lambda: array("d"))
    airborne: array = field(default_factory=lambda: array("b"))
    wp_reached: array = field(default_factory=lambda: array("i"))

    def append(self, t_s: float, north_m: float, east_m: float, down_m: float, vn_m_s: float,
               ve_m_s: float, vd_m_s: float, airborne: bool, wp_reached: int) -> None:
        """Add one truth sample (times must increase)."""
        self.t_s.append(t_s)
        self.north_m.append(north_m)
        self.east_m.append(east_m)
        self.down_m.append(down_m)
        self.vn_m_s.append(vn_m_s)
        self.ve_m_s.append(ve_m_s)
        self.vd_m_s.append(vd_m_s)
        self.airborne.append(1 if airborne else 0)
        self.wp_reached.append(wp_reached)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def n_waypoints(self) -> int:
        return len(self.waypoints)

    @property
    def landed(self) -> bool:
        """Touched down and disarmed after the mission start."""
        return self.t_landed_s is not None

    @property
    def completed(self) -> bool:
        """All waypoints reached and landed (never true for a hovering vehicle)."""
        if self.hover:
            return False
        return self.landed and len(self.wp_reached) > 0 and self.wp_reached[-1] >= self.n_waypoints

    @property
    def total_time_s(self) -> float | None:
        """Airborne at the mission start -> landed, or None if it never landed."""
        return None if self.t_landed_s is None else self.t_landed_s - self.t_start_s

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready form (lists), for saving raw tracks next to results."""
        return {
            "vehicle_id": self.vehicle_id, "start": list(self.start),
            "waypoints": [list(w) for w in self.waypoints], "avoid": self.avoid, "hover": self.hover,
            "t_start_s": self.t_start_s, "t_landed_s": self.t_landed_s,
            **{k: list(getattr(self, k)) for k in ("t_s", "north_m", "east_m", "down_m", "vn_m_s",
                                                   "ve_m_s", "vd_m_s", "airborne", "wp_reached")},
        }


@dataclass
class RunResult:
    """What one engine run produced."""

    scenario: str
    engine: str  # "fast" or "stack"
    seed: int
    tracks: dict[int, Track]
    sim_time_s: float  # simulated (or, for the stack, wall) seconds from mission start to end
    wall_time_s: float  # how long the run took
    reference: "RunResult | None" = None  # avoidance-off run, when the engine flew it too
    counters: dict[str, int] = field(default_factory=dict)  # beacons sent, lost, ...
    info: dict[str, Any] = field(default_factory=dict)  # engine notes (out_dir, cutoff, ...)

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def progress_at(events: Sequence[tuple[float, int]], t_s: float,
                times: Sequence[float] | None = None) -> int:
    """Waypoints reached at time ``t_s`` given (time, progress index) events sorted by time.

    ``times`` (the events' times, precomputed) saves the work when called per sample.
    """
    i = bisect.bisect_right(times if times is not None else [e[0] for e in events], t_s)
    return events[i - 1][1] if i > 0 else 0


def track_from_truth(vehicle_id: int, samples: Iterable[dict], t_start_unix_s: float,
                     start: tuple[float, float], waypoints: Sequence[tuple[float, float]], *,
                     avoid: bool = True, hover: bool = False,
                     progress_events: Sequence[tuple[float, int]] = ()) -> Track:
    """A Track from truth-file records (``t_s`` unix seconds; NED about the scenario origin).

    ``progress_events``: (unix time, waypoints reached) from the daemon's flight log. Samples
    before ``t_start_unix_s`` (takeoff, waiting for the start) are dropped; ``t_landed_s`` is
    the first sample after the start that is on the ground and disarmed.
    """
    tr = Track(vehicle_id, tuple(start), tuple(tuple(w) for w in waypoints), avoid, hover)
    events = sorted(progress_events)
    times = [e[0] for e in events]
    for rec in samples:
        t = rec["t_s"] - t_start_unix_s
        if t < 0.0 or (len(tr.t_s) and t <= tr.t_s[-1]):
            continue
        on_ground = bool(rec.get("landed", False))
        tr.append(t, rec["north_m"], rec["east_m"], rec["down_m"], rec.get("vn_m_s", 0.0), rec.get("ve_m_s", 0.0),
                  rec.get("vd_m_s", 0.0), not on_ground, progress_at(events, rec["t_s"], times) if events else 0)
        if tr.t_landed_s is None and on_ground and not rec.get("armed", True) and t > 0.0:
            tr.t_landed_s = t
    return tr
