"""The fast-time engine: the daemon's very tick, the fake autopilot's very model, no sockets.

Per vehicle, on one simulated clock (no wall clock anywhere):

* physics: :func:`apfd.sim.model.step` at 50 Hz (the fake autopilot's rate) with the
  GUIDED velocity setpoint last sent;
* telemetry at 10 Hz: the GPS reading (truth + the vehicle's seeded GPS error,
  :func:`apfd.sim.model.gps_reading`) becomes the daemon's ``OwnState``;
* beacons at 5 Hz carrying that reading, through each receiver's own
  :class:`apfd.core.neighbors.NeighborTable` (age = now - local receive time, expiry, replay
  window), with the scenario's loss, delay, duplication and reordering;
* the control tick at 10 Hz: exactly :func:`apfd.core.tick.step`, with the inputs the daemon
  builds (neighbours sorted by sender id, as ``NeighborTable.snapshot`` gives them, each
  made by :func:`apfd.core.neighborhood.neighbor_state` as the daemon's are); its
  command goes to :func:`apfd.sim.model.set_velocity_setpoint`; when the mission is done
  the vehicle is put in LAND and the run ends for it at touchdown (LAND disarms);
* the flight sequence of a stack run: every vehicle is airborne and hovering at its start
  altitude at t = 0 (the common start), beacons and telemetry already flowing for a second
  before that; t = 0 starts the clock, as in the paper. A vehicle with a ``start_delay_s``
  keeps hovering (its daemon waits, beaconing) until then; its times count from there.

The daemons' timers are not in phase with each other: each vehicle's telemetry, tick and
beacon instants are offset by a seeded random number of physics steps, as separately
started processes are. Everything random (phases, GPS error, beacon faults) comes from the
seed: the same scenario and seed give the same tracks, bit for bit.

Beacon faults are decided per (sender, receiver, sequence number) by a counter-based hash of
the seed, not by drawing from one generator in turn, so that what one pair suffers does not
depend on which other pairs were considered (this is what lets the cutoff below be exact).

Not modelled: the wire's fixed-point rounding (1e-7 deg, 1 cm/s: below a centimetre),
MAVLink transit time (milliseconds on loopback), a full neighbour table (with the spatial
cutoff, only vehicles within the delivery radius count towards ``max_neighbors``).

Speed (the O(N^2) part)
-----------------------
With N vehicles every tick would look at N - 1 neighbours and every beacon would go into
N - 1 tables. Two cutoffs remove the far ones *without changing any command* (see
:class:`_Cutoff`; ``tests/test_fast_engine.py`` checks bit-identical tracks with the
cutoffs on and off): a tick passes the controller only the neighbours that can influence it
(plus any the controller's memory still refers to), and a beacon is delivered only to
receivers within a radius large enough that every neighbour that can influence a tick was
delivered every one of its beacons. Receivers are found with a grid of that cell size.
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
from collections import defaultdict
from typing import Callable, NamedTuple

from apfd.core import apf, tick
from apfd.core.apf import ApfParams, ControllerMemory, Target
from apfd.config import ApfConfig, BeaconConfig, MissionConfig
from apfd.core.mission import Mission, Progress
from apfd.core.neighborhood import neighbor_kind, neighbor_state
from apfd.core.neighbors import NeighborTable
from apfd.sim import model
from apfd.sim.model import Mode
from apfd.sim.scenario import Scenario, VehicleSpec
from apfd.sim.tracks import RunResult, Track
from apfd.core.state import NeighborState, OwnState

__all__ = ["run", "PHYSICS_HZ", "estimate_time_s", "SimBeacon"]

PHYSICS_HZ = 50  # the fake autopilot's physics rate
TELEMETRY_HZ = 10  # MAVSDK position telemetry as the daemon requests it
TRACK_HZ = 10  # truth samples kept (metrics interpolate between them)
CONTROL_HZ = ApfConfig().rate_hz  # the daemon's defaults
BEACON_HZ = BeaconConfig().rate_hz
NEIGHBOR_TIMEOUT_S = BeaconConfig().neighbor_timeout_s
MAX_NEIGHBORS = BeaconConfig().max_neighbors
ARRIVAL_RADIUS_M = MissionConfig().arrival_radius_m
WARMUP_S = 1.0  # beacons and telemetry flow this long before the start (vehicles hover)
HOLD_AFTER_TAKEOFF_S = 5.0  # settle at altitude before the start, as a stack run waits
REORDER_DELAY_S = (0.2, 0.5)  # a reordered beacon is held back this much more (as the stack relay)

DT_S = 1.0 / PHYSICS_HZ
#: The counters every run has (the tables' are added as ``table_<name>``).
RUN_COUNTERS = ("beacons_sent", "deliveries", "lost", "duplicated", "reordered", "ticks", "neighbors_passed",
                "neighbors_cut")


def _steps(rate_hz: float) -> int:
    n = PHYSICS_HZ / rate_hz
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ValueError(f"rate {rate_hz} Hz does not divide the physics rate {PHYSICS_HZ} Hz")
    return int(round(n))


TEL_STEPS = _steps(TELEMETRY_HZ)
CTL_STEPS = _steps(CONTROL_HZ)
BCN_STEPS = _steps(BEACON_HZ)
TRACK_STEPS = _steps(TRACK_HZ)
GRID_STEPS = BCN_STEPS  # the delivery grid is rebuilt once per beacon period


class SimBeacon(NamedTuple):
    """A beacon as the neighbour table needs it (sender_id, epoch, seq, timestamp_us), with
    the sender's reported position already in the common NED frame (the daemon gets the same
    numbers by converting the beacon's lat/lon about the shared origin)."""

    sender_id: int
    epoch: int
    seq: int
    timestamp_us: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    speed: float  # horizontal speed, for the cutoff


# --------------------------------------------------------------------------------------
# Counter-based randomness for beacon faults

_M64 = (1 << 64) - 1


def _mix64(x: int) -> int:
    """The splitmix64 finaliser: a 64-bit integer hash."""
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


def _u(seed_key: int, kind: int, sender: int, receiver: int, seq: int) -> float:
    """A uniform number in [0, 1) that depends only on its arguments (one fault decision)."""
    x = (seed_key + kind * 0xD1B54A32D192ED03 + sender * 0xABA0B3A5F1B5A9C5
         + receiver * 0x8CB92BA72F3D8DD7 + seq * 0x9E3779B97F4A7C15) & _M64
    return (_mix64(x) >> 11) * (1.0 / 9007199254740992.0)


# --------------------------------------------------------------------------------------
# The cutoff

# ApfParams fields whose effect on which neighbours matter was reviewed for _Cutoff. If the
# controller grows a parameter that is not listed here, the cutoff switches itself off (all
# neighbours are passed, every beacon delivered) until someone reviews it: slower, never wrong.
_REVIEWED_FIELDS = frozenset({
    "preset", "v_max", "d0", "ds", "alpha", "time_to_react", "altitude_gain_1_s", "climb_max_m_s",
    "descent_max_m_s", "tie_break", "tie_break_angle_deg", "tie_break_front_deg", "tie_break_hold_s",
    "closing_gate", "min_radius_m", "predict", "max_predict_s", "gps_margin_m", "stale_after_s",
    "stale_caution_radius_m", "stale_speed_m_s", "accel_limit_m_s2", "vertical_margin_m",
    "adsb_margin_m", "adsb_time_to_react",
    "tie_break_miss_m", "gate_fade_m",  # fading only weakens repulsion inside the same reach
    "gate_hold_s",  # a held neighbour is in the memory's `gated`, which the cutoff always keeps
    "evade_noncoop",  # turns the repulsion of a gated-in neighbour: same neighbours matter
    "coop_guard_m",  # acts on a gated-in neighbour within it: in base_m
    "coop_brake_m_s2",  # limits the closing on a gated-in neighbour: same neighbours matter
    "tie_break_coop_turn_m_s",  # picks the side of a gated-in neighbour's repulsion: same neighbours matter
    "yield_radius_m",  # a neighbour within it of our target, within yield_reach_m of us: in base_m
})
CUTOFF_SLACK_M = 1.0  # far above float rounding; keeps every comparison on the safe side


class _Cutoff:
    """Which neighbours can change one vehicle's command, from its controller parameters.

    In :func:`apfd.core.apf.compute` a neighbour contributes anything only when it is gated in or
    sets the caution flag; every other neighbour adds a "far" diagnostic and nothing else.
    With ``d_true`` the distance from our reported position to the neighbour's *predicted*
    position and ``d = d_true - margin`` (``margin = gps_margin_m + adsb_margin_m``), that
    needs ``d < min_radius_m`` or ``d < stale_caution_radius_m`` or eq. 2's
    ``d < ttr * r``, where ``ttr <= max(time_to_react, adsb_time_to_react)`` and ``r`` is the
    neighbour's reported speed ``s_j`` (paper) or ``max(s_j, closing speed, s_own)`` (closing
    gate), and the closing speed, a projection of the velocity difference, is at most its
    norm ``|v_j - v_own|``. Prediction moves the neighbour by at most ``s_j * max_predict_s``.
    So a neighbour whose *reported* position is at least

        R_j = max(min_radius_m, stale_caution_radius_m, ttr * r_j)
              + margin + s_j * max_predict_s [if predict] + slack,
        r_j = s_j (paper) or max(s_j, |v_j - v_own|, s_own) (closing gate)

    away cannot be gated in, cannot raise caution, and is dropped. Dropping also removes its
    "far" diagnostic, which the command does not depend on; and a neighbour the memory still
    holds a tie-break side for is always kept, so the memory comes out the same.

    The same bound with the largest possible speeds (the model never flies faster than
    ``WPNAV_SPEED`` horizontally, and GPS velocity is truth) gives ``reach_max_m``, which sizes
    the delivery radius in :func:`_delivery_radius_m`.
    """

    __slots__ = ("enabled", "base_m", "ttr_s", "closing", "predict_s", "margin_m", "reach_max_m")

    def __init__(self, params: ApfParams, speed_bound_m_s: float, enabled: bool = True) -> None:
        fields = {f.name for f in dataclasses.fields(ApfParams)}
        self.enabled = enabled and fields <= _REVIEWED_FIELDS
        # Feature 8 looks at neighbours within yield_radius_m of a target we are within
        # apf.yield_reach_m of.
        self.base_m = max(params.min_radius_m, params.stale_caution_radius_m, params.coop_guard_m,
                          params.yield_radius_m + apf.yield_reach_m(params))
        self.ttr_s = max(params.time_to_react, params.adsb_time_to_react)
        self.closing = params.closing_gate
        self.predict_s = params.max_predict_s if params.predict else 0.0
        self.margin_m = params.gps_margin_m + params.adsb_margin_m + CUTOFF_SLACK_M
        v = speed_bound_m_s
        self.reach_max_m = self.reach_m(v, 2.0 * v if self.closing else v) if self.enabled else math.inf

    def reach_m(self, neighbor_speed: float, reaction_bound: float) -> float:
        """R_j for a neighbour flying ``neighbor_speed`` with ``r_j <= reaction_bound``."""
        gate = self.ttr_s * reaction_bound
        return (gate if gate > self.base_m else self.base_m) + self.margin_m + self.predict_s * neighbor_speed


def _delivery_radius_m(reach_max_m: float, speed_bound: float, gps_error_m: float, delay_max_s: float) -> float:
    """Beacons are delivered to every receiver within this (true) distance of the sender.

    Why this is enough: take a neighbour j that is within ``reach`` of receiver i at a tick
    at time t, by the positions the controller compares. Suppose the entry i's table holds
    for j differs from what full delivery would give. Then a later beacon of j, sent at
    s_F <= t, was not delivered: j was more than this radius from i at s_F. The entry i does
    hold was sent at s_C with t - s_C <= timeout + delay (it has not expired); over that
    time the true distance shrank by at most 2 v (t - s_C) and i moved at most v (t - s_C);
    the reported positions differ from the truth by at most the GPS error plus one
    telemetry period of flight each. So the held entry is at least
    ``radius - 3 v (timeout + delay) - 2 gps - 2 v / TELEMETRY_HZ`` away, which is beyond
    ``reach`` with the margin added here: the controller ignores it, and the one full
    delivery would give (sent when j was even further) equally. The grid that finds
    receivers is rebuilt once per beacon period; it is searched with that staleness added.
    """
    if math.isinf(reach_max_m):
        return math.inf
    v = speed_bound
    return (reach_max_m + 3.0 * v * (NEIGHBOR_TIMEOUT_S + delay_max_s) + 2.0 * gps_error_m
            + 2.0 * v / TELEMETRY_HZ + CUTOFF_SLACK_M)


# --------------------------------------------------------------------------------------
# Vehicles

#: Airborne templates by (takeoff altitude, vehicle parameters). The Monte Carlo's altitudes
#: are drawn per encounter, and every preset flies the same ones: a bounded dict (oldest out)
#: that the batch engine also fills, computing all of a batch's templates at once.
TEMPLATES: dict[tuple[float, model.VehicleParams], model.VehicleState] = {}
TEMPLATES_MAX = 4096


def remember_template(altitude_m: float, params: model.VehicleParams, state: model.VehicleState) -> None:
    TEMPLATES[(altitude_m, params)] = state
    if len(TEMPLATES) > TEMPLATES_MAX:
        del TEMPLATES[next(iter(TEMPLATES))]


def takeoff_state(altitude_m: float) -> model.VehicleState:
    """A vehicle at (0, 0), GUIDED and armed, just told to take off to ``altitude_m``."""
    res = model.takeoff(model.arm(model.initial_state(0.0, 0.0, mode=Mode.GUIDED)).state, altitude_m)
    if not res.accepted:
        raise ValueError(f"takeoff refused: {res.refused}")
    return res.state


TAKEOFF_MAX_STEPS = int(600 * PHYSICS_HZ)
HOLD_STEPS = int(HOLD_AFTER_TAKEOFF_S * PHYSICS_HZ)


def _airborne_template(altitude_m: float, params: model.VehicleParams) -> model.VehicleState:
    """A vehicle at (0, 0) after GUIDED, arm, takeoff to ``altitude_m`` and a settled hover."""
    s = TEMPLATES.get((altitude_m, params))
    if s is not None:
        return s
    s = takeoff_state(altitude_m)
    for _ in range(TAKEOFF_MAX_STEPS):
        if not s.taking_off:
            break
        s = model.step(s, params, DT_S)
    else:
        raise RuntimeError("takeoff did not complete in 600 s")
    for _ in range(HOLD_STEPS):
        s = model.step(s, params, DT_S)
    remember_template(altitude_m, params, s)
    return s


class _Vehicle:
    __slots__ = ("spec", "id", "params", "plan", "avoid", "hover", "state", "gps", "own", "own_speed",
                 "table", "progress", "memory", "seq", "epoch", "alive", "landing", "cutoff", "track",
                 "clock_us", "tel_phase", "ctl_phase", "bcn_phase", "samples", "start_s")

    def __init__(self, spec: VehicleSpec, params: ApfParams, altitude_m: float, start_altitude_m: float,
                 vparams: model.VehicleParams,
                 gps_error_m: float, seed: int, rng: random.Random, clock_offset_s: float, index: int,
                 speed_bound: float, cutoff: bool) -> None:
        self.spec = spec
        self.id = spec.id
        self.params = params
        self.avoid = spec.avoid
        self.hover = spec.hover
        down = -altitude_m
        self.plan = Mission(tuple(Target(w.north, w.east, down) for w in spec.waypoints), ARRIVAL_RADIUS_M)
        t = _airborne_template(start_altitude_m, vparams)
        n, e = spec.start.north, spec.start.east
        self.state = dataclasses.replace(t, north_m=t.north_m + n, east_m=t.east_m + e,
                                         home_north_m=t.home_north_m + n, home_east_m=t.home_east_m + e)
        self.gps = model.gps_error(gps_error_m, seed * 1_000_003 + spec.id) if gps_error_m > 0 else None
        self.own: OwnState | None = None
        self.own_speed = 0.0
        self.table = NeighborTable(spec.id, timeout_s=NEIGHBOR_TIMEOUT_S, max_senders=MAX_NEIGHBORS)
        self.progress = Progress(0)
        self.memory = ControllerMemory()
        self.seq = 0
        self.epoch = 1
        self.alive = True  # the daemon runs: beacons, ticks (until it has landed and exited)
        self.landing = False
        self.cutoff = _Cutoff(params, speed_bound, cutoff)
        self.start_s = spec.start_delay_s  # its daemon waits (hovering) until then
        self.track = Track(spec.id, (n, e), tuple((w.north, w.east) for w in spec.waypoints),
                           spec.avoid, spec.hover, t_start_s=spec.start_delay_s)
        # The stack engine alternates the sign of the clock offset by vehicle: so do we.
        self.clock_us = int(round(clock_offset_s * (1 if index % 2 == 0 else -1) * 1e6))
        self.tel_phase = rng.randrange(TEL_STEPS)
        self.ctl_phase = rng.randrange(CTL_STEPS)
        self.bcn_phase = rng.randrange(BCN_STEPS)
        self.samples: list[tuple] = []

    def timestamp_us(self, t_s: float) -> int:
        """The beacon timestamp of a beacon sent at simulated ``t_s``: this daemon's clock."""
        return int(round(t_s * 1e6)) + self.clock_us

    def sample_telemetry(self) -> None:
        r = model.gps_reading(self.state, self.gps)
        self.own = OwnState(r.north_m, r.east_m, r.down_m, r.vn_m_s, r.ve_m_s, r.vd_m_s)
        self.own_speed = math.hypot(r.vn_m_s, r.ve_m_s)

    def record(self, t_s: float) -> None:
        # One tuple per sample here; the track's arrays are filled once at the end (cheaper).
        s = self.state
        self.samples.append((t_s, s.north_m, s.east_m, s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s,
                             0 if s.landed else 1, self.progress.index))

    def finish_track(self) -> Track:
        tr = self.track
        if self.samples:
            cols = list(zip(*self.samples))
            for name, col in zip(("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
                                  "airborne", "wp_reached"), cols):
                getattr(tr, name).extend(col)
        self.samples = []
        return tr


def estimate_time_s(scenario: Scenario) -> float:
    """A generous bound on how long the slowest vehicle needs with nobody in its way."""
    worst = 0.0
    for v in scenario.vehicles:
        if v.hover:
            continue
        vmax = scenario.params_for(v).v_max
        pts = [v.start, *v.waypoints]
        length = sum(math.hypot(b.north - a.north, b.east - a.east) for a, b in zip(pts, pts[1:]))
        climb_s = abs(scenario.altitude_for(v) - scenario.start_altitude_for(v)) / 1.0
        # cruise at v_max, 60 s per waypoint for the eq. 1 approach, a slow LAND from altitude
        worst = max(worst, v.start_delay_s + climb_s + length / vmax + 60.0 * len(v.waypoints)
                    + scenario.altitude_for(v) / 0.5 + 30.0)
    return worst


# --------------------------------------------------------------------------------------
# The run

def setup(scenario: Scenario, seed: int, vehicle_params: model.VehicleParams = model.DEFAULT_PARAMS,
          cutoff: bool = True, arrival_radius_m: float | None = None) -> tuple[list[_Vehicle], bool, float]:
    """The run's vehicles (phases and GPS errors drawn from ``seed`` in scenario order), whether
    the cutoff is on, and the beacon delivery radius (the batch engine starts from this too)."""
    f = scenario.faults
    rng = random.Random(seed)
    speed_bound = vehicle_params.WPNAV_SPEED_M_S  # the model never flies faster horizontally
    vehicles: list[_Vehicle] = []
    for i, spec in enumerate(scenario.vehicles):
        v = _Vehicle(spec, scenario.params_for(spec), scenario.altitude_for(spec), scenario.start_altitude_for(spec),
                     vehicle_params, f.gps_error_m, seed,
                     rng, f.clock_offset_s, i, speed_bound, cutoff)
        if arrival_radius_m is not None:
            v.plan = dataclasses.replace(v.plan, arrival_radius_m=arrival_radius_m)
        vehicles.append(v)
    delay_max_s = f.beacon_delay_s + (REORDER_DELAY_S[1] if f.beacon_reorder > 0 else 0.0)
    if delay_max_s + 1.0 / BEACON_HZ >= NEIGHBOR_TIMEOUT_S:
        # The cutoff's proof assumes the newest beacon always arrives within the timeout.
        for v in vehicles:
            v.cutoff.enabled = False
    cut_on = all(v.cutoff.enabled for v in vehicles)
    reach_max = max((v.cutoff.reach_max_m for v in vehicles if v.avoid and not v.hover), default=0.0)
    deliver_r = _delivery_radius_m(reach_max, speed_bound, f.gps_error_m, delay_max_s) if cut_on else math.inf
    return vehicles, cut_on, deliver_r


def run(scenario: Scenario, seed: int = 0, *, progress: Callable[[str], None] | None = None,
        max_time_s: float | None = None, cutoff: bool = True,
        vehicle_params: model.VehicleParams = model.DEFAULT_PARAMS,
        arrival_radius_m: float | None = None) -> RunResult:
    """Fly ``scenario`` in simulated time; returns the truth tracks (see :mod:`apfd.sim.tracks`).

    ``max_time_s``: stop then even if some vehicle has not landed (default: the scenario's
    ``max_time_s``, else 3x :func:`estimate_time_s`). ``cutoff=False`` passes every neighbour
    and delivers every beacon (the exact reference for the cutoff; slow at large N).
    ``vehicle_params`` and ``arrival_radius_m`` exist for calibration studies only (the
    daemon's defaults are the ArduCopter defaults and 1 m).
    """
    wall0 = time.perf_counter()
    limit_s = max_time_s or scenario.max_time_s or 3.0 * estimate_time_s(scenario)
    vehicles, cut_on, deliver_r = setup(scenario, seed, vehicle_params, cutoff, arrival_radius_m)
    for v in vehicles:
        v.sample_telemetry()
    return fly(scenario, seed, vehicles, cut_on, deliver_r, -int(WARMUP_S * PHYSICS_HZ), limit_s,
               progress=progress, vehicle_params=vehicle_params, cutoff=cutoff, wall0=wall0)


#: Beacons in flight: due physics step -> (receiver, beacon), in the order they were sent.
Pending = dict[int, list[tuple["_Vehicle", SimBeacon]]]


def fly(scenario: Scenario, seed: int, vehicles: list[_Vehicle], cut_on: bool, deliver_r: float, k: int,
        limit_s: float, *, pending: Pending | None = None, counters: dict[str, int] | None = None,
        recorded: bool = False, progress: Callable[[str], None] | None = None,
        vehicle_params: model.VehicleParams = model.DEFAULT_PARAMS, cutoff: bool = True,
        wall0: float | None = None) -> RunResult:
    """:func:`run`'s loop from physics step ``k`` on, with ``vehicles`` (from :func:`setup`) as
    they are at the start of that step: their model state, telemetry, tables, memory and
    progress, ``pending`` the beacons in flight and ``counters`` the run's so far
    (``recorded``: the step's track sample is taken). :func:`run` starts it before the
    start; the batch engine hands a run over in mid-flight (the same tracks as :func:`run`'s
    from the start, bit for bit, when the state is the one :func:`run` would have there)."""
    wall0 = time.perf_counter() if wall0 is None else wall0
    f = scenario.faults
    seed_key = _mix64(seed & _M64)
    speed_bound = vehicle_params.WPNAV_SPEED_M_S  # the model never flies faster horizontally
    # What a receiver learns from the beacon's PILOT ("not avoiding") flag, as the daemon does.
    kind_of = {v.id: neighbor_kind(not_avoiding=not v.avoid or v.hover) for v in vehicles}
    deliver_r2 = deliver_r * deliver_r
    cell_m = deliver_r + 2.0 * speed_bound * GRID_STEPS * DT_S * 2.0 if cut_on else math.inf
    use_grid = cut_on and len(vehicles) > 16

    delay_steps = int(math.ceil(f.beacon_delay_s * PHYSICS_HZ - 1e-9))
    lossy, dup, reorder = f.beacon_loss > 0, f.beacon_duplicate > 0, f.beacon_reorder > 0
    immediate = delay_steps == 0 and not reorder
    pending = defaultdict(list, pending or {})
    counters = dict(counters) if counters is not None else dict.fromkeys(RUN_COUNTERS, 0)

    def groups(period: int, attr: str) -> list[list[_Vehicle]]:
        g: list[list[_Vehicle]] = [[] for _ in range(period)]
        for v in vehicles:
            g[getattr(v, attr)].append(v)
        return g

    tel_groups = groups(TEL_STEPS, "tel_phase")
    ctl_groups = groups(CTL_STEPS, "ctl_phase")
    bcn_groups = groups(BCN_STEPS, "bcn_phase")
    receivers = [v for v in vehicles if v.avoid and not v.hover]
    flying = [v for v in vehicles if not v.hover]
    grid: dict[tuple[int, int], list[_Vehicle]] = {}
    near: dict[tuple[int, int], list[_Vehicle]] = {}  # cell -> receivers in it and the 8 around it

    def rebuild_grid() -> None:
        grid.clear()
        near.clear()
        for r in receivers:
            if r.alive:
                grid.setdefault((int(math.floor(r.state.north_m / cell_m)),
                                 int(math.floor(r.state.east_m / cell_m))), []).append(r)

    def candidates(s: _Vehicle) -> list[_Vehicle]:
        if not use_grid:
            return receivers
        key = (int(math.floor(s.state.north_m / cell_m)), int(math.floor(s.state.east_m / cell_m)))
        out = near.get(key)
        if out is None:
            cx, cy = key
            out = []
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    cell = grid.get((cx + dx, cy + dy))
                    if cell:
                        out.extend(cell)
            near[key] = out
        return out

    def send_beacon(s: _Vehicle, k: int, t: float) -> None:
        own = s.own
        s.seq += 1
        b = SimBeacon(s.id, s.epoch, s.seq, s.timestamp_us(t), own.north_m, own.east_m,
                      own.down_m, own.vn_m_s, own.ve_m_s, own.vd_m_s, s.own_speed)
        counters["beacons_sent"] += 1
        sn, se = s.state.north_m, s.state.east_m
        for r in candidates(s):
            if r is s or not r.alive:
                continue
            if cut_on:
                dn = r.state.north_m - sn
                de = r.state.east_m - se
                if dn * dn + de * de > deliver_r2:
                    continue
            if lossy and _u(seed_key, 1, s.id, r.id, b.seq) < f.beacon_loss:
                counters["lost"] += 1
                continue
            copies = 2 if dup and _u(seed_key, 2, s.id, r.id, b.seq) < f.beacon_duplicate else 1
            counters["duplicated"] += copies - 1
            for c in range(copies):
                if immediate:
                    r.table.offer(b, t)
                    counters["deliveries"] += 1
                    continue
                extra = 0
                if reorder and _u(seed_key, 3 + c, s.id, r.id, b.seq) < f.beacon_reorder:
                    lo, hi = REORDER_DELAY_S
                    extra = int(math.ceil((lo + (hi - lo) * _u(seed_key, 5 + c, s.id, r.id, b.seq))
                                          * PHYSICS_HZ - 1e-9))
                    counters["reordered"] += 1
                pending[k + delay_steps + extra].append((r, b))

    def control(v: _Vehicle, t: float) -> None:
        own = v.own
        neighbors: tuple[NeighborState, ...] = ()
        if v.avoid:
            table = v.table
            table.expire(t)
            snap = table.snapshot(t)
            if snap:
                out: list[NeighborState] = []
                c = v.cutoff
                mem = v.memory
                held = getattr(mem, "gated", ())  # gate hysteresis (safe preset), if the controller has it
                keep = ({sid for sid, _, _ in mem.sides} | {sid for sid, _ in held}
                        if (mem.sides or held) else None)
                n_cut = 0
                on, oe, ovn, ove = own.north_m, own.east_m, own.vn_m_s, own.ve_m_s
                s_own = v.own_speed
                cut_enabled, closing = c.enabled, c.closing
                base, ttr, margin, predict_s = c.base_m, c.ttr_s, c.margin_m, c.predict_s
                for b, age in snap:
                    if cut_enabled:
                        r = b.speed
                        if closing:
                            rel = math.hypot(b.vn_m_s - ovn, b.ve_m_s - ove)
                            if rel > r:
                                r = rel
                            if s_own > r:
                                r = s_own
                        reach = ttr * r
                        if reach < base:
                            reach = base
                        reach += margin + predict_s * b.speed
                        dn = b.north_m - on
                        de = b.east_m - oe
                        if dn * dn + de * de >= reach * reach and (keep is None or b.sender_id not in keep):
                            n_cut += 1
                            continue
                    out.append(neighbor_state(b, age, kind_of[b.sender_id]))
                counters["neighbors_passed"] += len(out)
                counters["neighbors_cut"] += n_cut
                neighbors = tuple(out)
        res = tick.step(tick.TickInput(t, own, neighbors, v.progress, v.memory), v.plan, v.params, v.id)
        counters["ticks"] += 1
        cmd = res.command
        v.state = model.set_velocity_setpoint(v.state, cmd.vn_m_s, cmd.ve_m_s, cmd.vd_m_s).state
        v.progress, v.memory = res.progress, res.memory
        if res.mission_done:
            v.state = model.set_mode(v.state, Mode.LAND).state
            v.landing = True

    last_report = time.perf_counter()
    t = k * DT_S
    remaining = sum(1 for v in flying if v.alive)
    record_from = max(0, k + 1 if recorded else k)
    if use_grid and k % GRID_STEPS:
        rebuild_grid()  # handed over in mid-period: its cells allow for a whole period's flight
    while True:
        t = k / PHYSICS_HZ
        if k >= record_from and k % TRACK_STEPS == 0:
            for v in vehicles:
                if v.alive:
                    v.record(t)
        if remaining == 0 or t >= limit_s:
            break
        # 1. telemetry
        for v in tel_groups[k % TEL_STEPS]:
            if v.alive:
                v.sample_telemetry()
        # 2. beacons out
        if use_grid and k % GRID_STEPS == 0:
            rebuild_grid()
        for s in bcn_groups[k % BCN_STEPS]:
            if s.alive:
                send_beacon(s, k, t)
        # 3. beacons in (delayed ones)
        if not immediate:
            due = pending.pop(k, None)
            if due:
                for r, b in due:
                    if r.alive:
                        r.table.offer(b, t)
                        counters["deliveries"] += 1
        # 4. control ticks (from the start on; before it the daemons wait, hovering)
        if k >= 0:
            for v in ctl_groups[k % CTL_STEPS]:
                if v.alive and not v.hover and not v.landing and t >= v.start_s:
                    control(v, t)
        # 5. physics
        t_next = (k + 1) / PHYSICS_HZ
        for v in vehicles:
            if not v.alive:
                continue
            v.state = model.step(v.state, vehicle_params, DT_S)
            if v.landing and v.state.landed and not v.state.armed:
                # LAND touched down and disarmed: the daemon has nothing left to do and exits.
                v.alive = False
                v.track.t_landed_s = t_next
                v.record(t_next)
                remaining -= 1
        k += 1
        if progress is not None and k % (10 * PHYSICS_HZ) == 0:
            now = time.perf_counter()
            if now - last_report >= 5.0:
                last_report = now
                progress(f"  {scenario.name}: t={t_next:.0f} s, {remaining}/{len(flying)} vehicles still flying, "
                         f"{t_next / (now - wall0):.1f}x real time")
    tracks = {v.id: v.finish_track() for v in vehicles}
    wall = time.perf_counter() - wall0
    for v in vehicles:
        for name, count in v.table.counters.items():
            counters[f"table_{name}"] = counters.get(f"table_{name}", 0) + count
    info = {"cutoff": cut_on, "delivery_radius_m": deliver_r, "limit_s": limit_s,
            "timed_out": remaining > 0, "physics_hz": PHYSICS_HZ, "control_hz": CONTROL_HZ,
            "beacon_hz": BEACON_HZ, "telemetry_hz": TELEMETRY_HZ}
    if not cut_on and cutoff:
        info["cutoff_off_reason"] = ("ApfParams has fields the cutoff was not reviewed for"
                                     if any({f.name for f in dataclasses.fields(ApfParams)} - _REVIEWED_FIELDS)
                                     else "beacon delay too close to the neighbour timeout")
    return RunResult(scenario.name, "fast", seed, tracks, max(0.0, t), wall,
                     None, counters, info)
