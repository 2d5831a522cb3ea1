"""The mission sequencer (pure): which waypoint is the target, and when the mission is done.

A waypoint is reached when the vehicle is within ``arrival_radius_m`` of it horizontally.
Eq. 1 creeps in at ``v_max/ds`` near the waypoint, so the radius sets how long the last
metres take; 1 m matches the timing measured on ArduCopter SITL (see docs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from apfd.core.apf import Target
from apfd.core.state import OwnState


@dataclass(frozen=True, slots=True)
class Mission:
    waypoints: tuple[Target, ...]
    arrival_radius_m: float = 1.0


@dataclass(frozen=True, slots=True)
class Progress:
    """Index of the waypoint being flown to; ``index == len(waypoints)`` means done."""

    index: int = 0

    def done(self, mission: Mission) -> bool:
        return self.index >= len(mission.waypoints)


def target(mission: Mission, progress: Progress) -> Target | None:
    """The current target waypoint, or None when the mission is complete."""
    if progress.done(mission):
        return None
    return mission.waypoints[progress.index]


def advance(mission: Mission, progress: Progress, own: OwnState) -> Progress:
    """Move on past every waypoint the vehicle is now within the arrival radius of."""
    index = progress.index
    while index < len(mission.waypoints):
        wp = mission.waypoints[index]
        if math.hypot(wp.north_m - own.north_m, wp.east_m - own.east_m) > mission.arrival_radius_m:
            break
        index += 1
    return progress if index == progress.index else Progress(index)
