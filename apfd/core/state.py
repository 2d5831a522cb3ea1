"""Value types shared by the pure core, the daemon, the simulators and the replay tool.

Everything here is a frozen value in the local NED frame about the mission origin
(north, east, down; metres, seconds). Geodetic coordinates are turned into these by
:mod:`apfd.core.geo` at the edges.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class OwnState:
    """This vehicle as the controller sees it at one tick (from its own telemetry)."""

    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0


@dataclass(frozen=True, slots=True)
class NeighborState:
    """Another vehicle as known at one tick.

    ``age_s`` is how old the position is at the tick (receive age plus any transit the
    sender reported); the paper preset ignores it, the safe preset predicts with it.
    ``kind`` is ``"beacon"`` for a cooperative apfd vehicle, ``"noncoop"`` for an apfd
    vehicle whose beacon says it is not avoiding (a pilot has it, or avoidance is off), and
    ``"adsb"`` for non-cooperative traffic reported by the autopilot.
    """

    sender_id: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float = 0.0
    age_s: float = 0.0
    kind: str = "beacon"


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """The NED velocity the daemon sends (offboard / GUIDED velocity setpoint)."""

    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
