"""The artificial-potential-field controller (pure).

The paper's method, horizontal only (eq. 1-3), plus a bounded vertical term that holds the
mission altitude. One call is one control tick: values in, values out, no clock, no I/O.

    command = limit(attraction(eq. 1) + limit(sum of gated repulsions (eq. 2, 3), v_max), v_max)

Presets are parameter sets (:mod:`apfd.core.presets`), not branches: ``paper`` switches every
``safe`` feature off, and each feature is one named function here that a flag enables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from apfd.core.state import NeighborState, OwnState, VelocityCommand

# Keeps eq. 3 finite when two positions (almost) coincide. Any real distance gives far less;
# the sum is limited to v_max right after, so this only removes inf/NaN, not behaviour.
REPULSION_CEILING_M_S = 1.0e6
# Below this distance two positions count as coinciding: eq. 3 has no direction there.
COINCIDENT_M = 1.0e-6
# Feature 8: a vehicle moving away from our target faster than this is leaving it, not
# occupying it. A waiting vehicle keeps this much beyond yield_radius_m from the one that
# goes first, and gets there proportionally with this gain.
LEAVING_M_S = 2.5
RETREAT_M = 5.0
WAIT_GAIN_1_S = 0.5
# Feature 7: a non-avoiding vehicle whose track passes us closer than this is dead ahead (an
# exact tie, broken by the rule of the road); farther, we step to the side its track is not on.
EVADE_TIE_M = 0.1


@dataclass(frozen=True, slots=True)
class ApfParams:
    """Controller parameters. Paper symbols keep their paper names."""

    preset: str = "paper"
    v_max: float = 10.0  # m/s, maximum horizontal speed (eq. 1, 3 and both limits)
    d0: float = 58.0  # m, full-speed distance (eq. 1)
    ds: float = 15.0  # m, slow-down distance (eq. 1)
    alpha: float = 0.04  # 1/m, repulsion scaling (eq. 3): 10 m/s at 25 m
    time_to_react: float = 15.0  # s, gating horizon (eq. 2)
    # Vertical hold (not in the paper, which flies at a fixed altitude).
    altitude_gain_1_s: float = 1.0  # vz = gain * altitude error, then bounded
    climb_max_m_s: float = 2.5  # ArduCopter PILOT_SPEED_UP
    descent_max_m_s: float = 1.5  # ArduCopter WPNAV_SPEED_DN
    # --- safe preset features (all off in `paper`; see apfd.core.presets) ---
    tie_break: bool = False  # 1. give way to the right in near head-on encounters
    tie_break_angle_deg: float = 30.0  # rotate the repulsion this far to the right
    tie_break_front_deg: float = 90.0  # a neighbour within this bearing of our course is "ahead"
    tie_break_miss_m: float = 2.0  # predicted miss below this is a tie: give way to the right
    tie_break_hold_s: float = 5.0  # hysteresis: a chosen side is kept at least this long
    coop_guard_m: float = 0.0  # 1. no closing on an apfd vehicle within this (distance less the GPS margin; 0 = off)
    coop_brake_m_s2: float = 0.0  # 1. beyond coop_guard_m, close on it no faster than braking at this stops at it (0 = off)
    tie_break_coop_turn_m_s: float = 0.0  # 1. an apfd vehicle whose bearing turns this fast (m/s across) is passed on that side (0 = off)
    closing_gate: bool = False  # 2. gate on max(neighbour speed, closing speed)
    gate_hold_s: float = 0.0  # 2. once gated in, stay gated in this long (0 = off)
    gate_fade_m: float = 0.0  # 4. repulsion fades in over this depth past the gate's edge (0 = off)
    min_radius_m: float = 0.0  # 2. always react inside this radius (hovering vehicles)
    predict: bool = False  # 3. predict each neighbour to now from its beacon age
    max_predict_s: float = 2.0  # never extrapolate further than this
    gps_margin_m: float = 0.0  # 3. GPS error radius subtracted from every distance
    stale_after_s: float = 1.0  # 3. a neighbour older than this is "silent"
    stale_caution_radius_m: float = 0.0  # 3. a silent neighbour within this: slow down
    stale_speed_m_s: float = 2.0  # 3. speed cap while a close neighbour is silent
    accel_limit_m_s2: float = 0.0  # 4. bounded change per tick (0 = off)
    vertical_margin_m: float = 0.0  # 5. ignore neighbours this far apart in altitude (0 = off)
    adsb_margin_m: float = 0.0  # 6. extra distance margin for non-cooperative traffic
    adsb_time_to_react: float = 0.0  # 6. gating horizon for ADS-B traffic (0 = same)
    evade_noncoop: bool = False  # 7. step off a non-avoiding vehicle's relative track, any bearing
    yield_radius_m: float = 0.0  # 8. target occupied within this by a vehicle with priority: hold (0 = off)


@dataclass(frozen=True, slots=True)
class Target:
    """The waypoint being flown to, NED about the mission origin."""

    north_m: float
    east_m: float
    down_m: float


@dataclass(frozen=True, slots=True)
class ControllerMemory:
    """What the safe preset carries from one tick to the next (the paper needs nothing).

    ``sides`` maps a neighbour id to (side, since_s): +1 = we pass it on our right-hand
    rule side, kept for ``tie_break_hold_s`` (hysteresis). ``gated`` keeps, per neighbour,
    when it was last gated in, so that it stays gated in for ``gate_hold_s`` (hysteresis:
    no on/off chatter at the gate's edge). ``last_command`` feeds the rate limit.
    ``last_t_s`` is the time of the previous tick.
    """

    last_t_s: float | None = None
    last_command: tuple[float, float] = (0.0, 0.0)
    sides: tuple[tuple[int, int, float], ...] = ()
    gated: tuple[tuple[int, float], ...] = ()  # (id, last time gated in): gate hysteresis


@dataclass(slots=True)  # not frozen: built per neighbour per tick, 4x cheaper; never mutated
class NeighborTerm:
    """One neighbour's part in a tick's decision (diagnostics)."""

    sender_id: int
    distance_m: float
    gated_in: bool
    repulsion: tuple[float, float]
    reason: str  # why it was gated in or out


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """Why the command is what it is."""

    target_distance_m: float
    attraction: tuple[float, float]
    repulsion_sum: tuple[float, float]
    neighbors: tuple[NeighborTerm, ...] = ()
    repulsion_clipped: bool = False  # the repulsion sum hit v_max
    command_clipped: bool = False  # attraction + repulsion hit v_max
    rate_limited: bool = False
    caution: bool = False  # a close neighbour went silent: speed capped
    holding: bool = False  # the target is occupied by a vehicle with priority: waiting, not circling

    @property
    def avoiding(self) -> bool:
        return any(t.gated_in for t in self.neighbors)


@dataclass(frozen=True, slots=True)
class ControlOutput:
    command: VelocityCommand
    diagnostics: Diagnostics
    memory: ControllerMemory = field(default_factory=ControllerMemory)


def attraction_speed(d: float, v_max: float, d0: float, ds: float) -> float:
    """Eq. 1, attraction magnitude at distance ``d`` from the waypoint.

    ``v_max`` beyond ``d0``, ``v_max/2`` between ``ds`` and ``d0``. Inside ``ds`` the paper
    prints ``v_max/(ds - d)``, infinite at ``ds``; read as the text says (the attraction
    decreases): ``min(v_max/2, v_max/(ds - d))``, which is ``v_max/ds`` at the waypoint.
    """
    if d > d0:
        return v_max
    if d > ds or ds - d <= 0.0:
        return v_max / 2.0
    return min(v_max / 2.0, v_max / (ds - d))


def repulsion_speed(d: float, v_max: float, alpha: float) -> float:
    """Eq. 3, ``v_max / (alpha * d)``, kept finite as d -> 0."""
    if d * alpha * REPULSION_CEILING_M_S <= v_max:
        return REPULSION_CEILING_M_S
    return v_max / (alpha * d)


def gated_in(d: float, reaction_speed_m_s: float, time_to_react: float) -> bool:
    """Eq. 2: act on a neighbour when ``d / r < timeToReact`` (written without dividing)."""
    return d < time_to_react * reaction_speed_m_s


def limit(vec: tuple[float, float], max_norm: float) -> tuple[tuple[float, float], bool]:
    """Scale ``vec`` down to ``max_norm`` if longer; also says whether it clipped."""
    norm = math.hypot(vec[0], vec[1])
    if norm <= max_norm:
        return vec, False
    scale = max_norm / norm
    return (vec[0] * scale, vec[1] * scale), True


def _rotate(vec: tuple[float, float], angle_rad: float) -> tuple[float, float]:
    """Rotate a (north, east) vector clockwise seen from above (towards the right)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    # NED: heading angle grows from north to east, so "right" is +angle.
    return (vec[0] * c - vec[1] * s, vec[0] * s + vec[1] * c)


def _coincident_direction(to_target: tuple[float, float], own_id: int) -> tuple[float, float]:
    """A defined direction when two positions coincide (eq. 3 gives none).

    Step to the right of the course to the waypoint (the rule of the road); with no course,
    a direction fixed by the vehicle id, so that two vehicles with different ids part.
    """
    tn, te = to_target
    norm = math.hypot(tn, te)
    if norm > COINCIDENT_M:
        return (-te / norm, tn / norm)
    angle = (own_id * 2.399963229728653) % (2.0 * math.pi)  # golden angle: ids spread out
    return (math.cos(angle), math.sin(angle))


def vertical_speed(own: OwnState, target: Target, params: ApfParams) -> float:
    """Hold the target altitude: proportional, bounded by climb and descent rates (NED down)."""
    vd = params.altitude_gain_1_s * (target.down_m - own.down_m)
    return max(-params.climb_max_m_s, min(params.descent_max_m_s, vd))


def target_occupant(target: Target, neighbors: tuple[NeighborState, ...] | list[NeighborState], own: OwnState,
                    own_id: int, params: ApfParams) -> NeighborState | None:
    """Safe preset, feature 8: the nearest vehicle that holds our target and goes first, if any.

    Two vehicles whose targets are closer than their repulsion lets them come (a swarm
    returning to neighbouring landing spots) cannot both arrive: with repulsion both ways
    they circle each other for ever. A neighbour within ``yield_radius_m`` of our target
    that is not flying away from it has priority when it does not avoid (it never gives
    way: a hovering or non-cooperative vehicle) or has the lower id (both sides see the same
    two ids, so exactly one of two apfd vehicles waits).
    """
    radius_m = params.yield_radius_m
    best, best_d = None, math.inf
    for n in neighbors:
        if n.kind == "beacon" and n.sender_id >= own_id:
            continue
        if params.vertical_margin_m > 0.0 and abs(n.down_m - own.down_m) > params.vertical_margin_m:
            continue
        off_n, off_e = n.north_m - target.north_m, n.east_m - target.east_m
        d = math.hypot(off_n, off_e)
        if d >= radius_m:
            continue
        leaving_m_s = (off_n * n.vn_m_s + off_e * n.ve_m_s) / d if d > COINCIDENT_M else 0.0
        if leaving_m_s < LEAVING_M_S:
            gap = math.hypot(own.north_m - n.north_m, own.east_m - n.east_m)
            if gap < best_d:
                best, best_d = n, gap
    return best


def yield_reach_m(params: ApfParams) -> float:
    """Feature 8 applies within this of our target: beyond where we may wait (the occupant,
    within ``yield_radius_m`` of the target, ``yield_radius_m + RETREAT_M`` from us), so that
    waiting does not take us out of the rule and back in (no cycling at its edge)."""
    return 2.0 * params.yield_radius_m + RETREAT_M if params.yield_radius_m > 0.0 else 0.0


def _wait(own: OwnState, occupant: NeighborState, params: ApfParams) -> tuple[float, float]:
    """Feature 8's wait: keep ``yield_radius_m + RETREAT_M`` from the vehicle that goes first,
    on our side of it. There our repulsion does not hold *it* off its target (it comes no
    closer than ``yield_radius_m`` to us as it lands), and we are no farther from ours than
    that needs, to go on at once when it is free. Proportional (``WAIT_GAIN_1_S``), at most
    ``v_max / 2`` either way: no step, no chatter; the distance follows the other vehicle."""
    away_n, away_e = own.north_m - occupant.north_m, own.east_m - occupant.east_m
    gap = math.hypot(away_n, away_e)
    if gap <= COINCIDENT_M:
        return (0.0, 0.0)
    half = params.v_max / 2.0
    speed = max(-half, min(half, WAIT_GAIN_1_S * (params.yield_radius_m + RETREAT_M - gap)))  # > 0: back off
    return (away_n / gap * speed, away_e / gap * speed)


def _side(memory_sides: dict[int, tuple[int, float]], sender_id: int, want: int, now_s: float,
          hold_s: float) -> int:
    """Hysteresis: keep a side once chosen, for at least ``hold_s``."""
    held = memory_sides.get(sender_id)
    if held is not None and (held[0] == want or now_s - held[1] < hold_s):
        return held[0]
    memory_sides[sender_id] = (want, now_s)
    return want


def compute(
    own: OwnState,
    neighbors: tuple[NeighborState, ...] | list[NeighborState],
    target: Target | None,
    params: ApfParams,
    now_s: float = 0.0,
    memory: ControllerMemory | None = None,
    own_id: int = 0,
) -> ControlOutput:
    """One control tick: the NED velocity to command now, and why.

    ``target=None`` means nothing to fly to: attraction is zero (hover), repulsion still
    acts. ``now_s`` and ``memory`` only matter for the safe preset's stateful features.
    """
    memory = memory or ControllerMemory()
    v_max = params.v_max

    # Eq. 1: attraction toward the waypoint.
    if target is None:
        to_target = (0.0, 0.0)
        target_distance = 0.0
        attraction = (0.0, 0.0)
    else:
        to_target = (target.north_m - own.north_m, target.east_m - own.east_m)
        target_distance = math.hypot(*to_target)
        if target_distance > COINCIDENT_M:
            speed = attraction_speed(target_distance, v_max, params.d0, params.ds)
            attraction = (to_target[0] / target_distance * speed, to_target[1] / target_distance * speed)
        else:
            attraction = (0.0, 0.0)
    occupant = (target_occupant(target, neighbors, own, own_id, params)
                if target is not None and target_distance < yield_reach_m(params) else None)
    holding = occupant is not None
    if occupant is not None:
        attraction = _wait(own, occupant, params)  # out of its way until the target is free

    # Eq. 2 and 3: repulsion from each neighbour that is gated in.
    sides = {sid: (side, since) for sid, side, since in memory.sides}
    gated_at = dict(memory.gated)
    terms: list[NeighborTerm] = []
    rep_n = rep_e = 0.0
    caution = False
    # The loop runs for every neighbour of every tick (256 in the benchmarks), so the
    # parameters are read into locals once and the per-neighbour arithmetic is inline.
    on, oe, od = own.north_m, own.east_m, own.down_m
    ovn, ove = own.vn_m_s, own.ve_m_s
    vertical_m = params.vertical_margin_m
    predict, max_predict = params.predict, params.max_predict_s
    gps_margin, adsb_margin = params.gps_margin_m, params.gps_margin_m + params.adsb_margin_m
    ttr_beacon = params.time_to_react
    ttr_adsb = params.adsb_time_to_react if params.adsb_time_to_react > 0 else params.time_to_react
    closing_gate = params.closing_gate
    caution_r, stale_after = params.stale_caution_radius_m, params.stale_after_s
    min_radius, hold_s, alpha = params.min_radius_m, params.gate_hold_s, params.alpha
    tie_break, fade_m, evade = params.tie_break, params.gate_fade_m, params.evade_noncoop
    coop_guard_m, coop_brake = params.coop_guard_m, params.coop_brake_m_s2
    hypot = math.hypot
    guards: list[tuple[NeighborState, tuple[float, float], float, bool | None, float]] = []  # features 7 and 1 (None)
    for n in neighbors:
        sid = n.sender_id
        if vertical_m > 0.0 and abs(n.down_m - od) > vertical_m:
            terms.append(NeighborTerm(sid, math.nan, False, (0.0, 0.0), "vertical"))
            continue
        nvn, nve = n.vn_m_s, n.ve_m_s
        if predict:
            lead_s = max(0.0, min(n.age_s, max_predict))
            rel = (on - (n.north_m + nvn * lead_s), oe - (n.east_m + nve * lead_s))  # neighbour -> us
        else:
            rel = (on - n.north_m, oe - n.east_m)
        d_true = hypot(rel[0], rel[1])
        adsb = n.kind == "adsb"
        d = d_true - (adsb_margin if adsb else gps_margin)  # distance with uncertainty taken off
        if d < COINCIDENT_M:
            d = COINCIDENT_M
        r = hypot(nvn, nve)  # eq. 2's r: the neighbour's speed...
        if closing_gate:  # ...or (safe) the closing speed, if faster: a hovering one too
            closing = ((nvn - ovn) * rel[0] + (nve - ove) * rel[1]) / d_true if d_true > COINCIDENT_M else 0.0
            r = max(r, closing)
        if caution_r > 0.0 and n.age_s > stale_after and d < caution_r:
            caution = True
        gate_m = (ttr_adsb if adsb else ttr_beacon) * r
        if d < min_radius:
            reason = "min_radius"
        elif d < gate_m:  # eq. 2, as gated_in()
            reason = "time_to_react"
        elif hold_s > 0.0 and now_s - gated_at.get(sid, -math.inf) < hold_s:
            reason = "gate_hold"
        else:
            terms.append(NeighborTerm(sid, d_true, False, (0.0, 0.0), "far"))
            continue
        magnitude = repulsion_speed(d, v_max, alpha)
        if fade_m > 0.0:
            # Eq. 3 switched on at full strength at the gate's edge is a step in the field:
            # no equilibrium there, so a vehicle near its goal cycles in and out of the gate.
            # Faded in over fade_m past the edge, the field is continuous.
            depth = (min_radius if min_radius > gate_m else gate_m) - d
            if depth < fade_m:
                magnitude *= depth / fade_m if depth > 0.0 else 0.0
        if d_true > COINCIDENT_M:
            direction = (rel[0] / d_true, rel[1] / d_true)
        else:
            direction = _coincident_direction(to_target, own_id)
        if evade and n.kind != "beacon":
            direction = _evade(direction, magnitude, to_target, n, own, rel, sides, now_s, params, d < min_radius)
            guards.append((n, rel, d_true, adsb, 0.0))
        elif tie_break:
            direction = _tie_break(direction, to_target, n, own, rel, sides, now_s, params)
        if n.kind == "beacon":
            closing_max = coop_closing_max_m_s(d, coop_guard_m, coop_brake, v_max)
            if closing_max is not None:
                guards.append((n, rel, d_true, None, closing_max))
        if reason != "gate_hold":
            gated_at[sid] = now_s
        rep = (direction[0] * magnitude, direction[1] * magnitude)
        rep_n += rep[0]
        rep_e += rep[1]
        terms.append(NeighborTerm(sid, d_true, True, rep, reason))

    repulsion, repulsion_clipped = limit((rep_n, rep_e), v_max)
    total, command_clipped = limit((attraction[0] + repulsion[0], attraction[1] + repulsion[1]), v_max)
    if guards:
        if any(adsb is not None for _, _, _, adsb, _ in guards):
            # A non-avoider's guard goes before an apfd vehicle's braking room (which the other
            # vehicle keeps too): held to it, an MC vehicle between the two met the non-avoider.
            guards = [g for g in guards if g[3] is not None or g[4] <= 0.0]
        total = guard_all(total, [(n, rel, d_true, None if adsb is None else
                                   params.ds + (adsb_margin if adsb else gps_margin),
                                   sides.get(n.sender_id, (0, 0.0))[0], closing_max)
                                  for n, rel, d_true, adsb, closing_max in guards], v_max)

    if caution:
        total, _ = limit(total, params.stale_speed_m_s)

    rate_limited = False
    if params.accel_limit_m_s2 > 0.0 and memory.last_t_s is not None:
        dt = max(0.0, now_s - memory.last_t_s)
        step, rate_limited = limit((total[0] - memory.last_command[0], total[1] - memory.last_command[1]),
                                   params.accel_limit_m_s2 * dt)
        total = (memory.last_command[0] + step[0], memory.last_command[1] + step[1])

    vd = vertical_speed(own, target, params) if target is not None else 0.0
    live = {t.sender_id for t in terms}
    new_memory = replace(
        memory,
        last_t_s=now_s,
        last_command=total,
        sides=tuple((sid, side, since) for sid, (side, since) in sorted(sides.items()) if sid in live),
        gated=tuple((sid, t) for sid, t in sorted(gated_at.items())
                    if sid in live and now_s - t < params.gate_hold_s),
    )
    diag = Diagnostics(
        target_distance_m=target_distance,
        attraction=attraction,
        repulsion_sum=repulsion,
        neighbors=tuple(terms),
        repulsion_clipped=repulsion_clipped,
        command_clipped=command_clipped,
        rate_limited=rate_limited,
        caution=caution,
        holding=holding,
    )
    return ControlOutput(VelocityCommand(total[0], total[1], vd), diag, new_memory)


def _tie_break(direction: tuple[float, float], to_target: tuple[float, float], n: NeighborState,
               own: OwnState, rel: tuple[float, float], sides: dict[int, tuple[int, float]], now_s: float,
               params: ApfParams) -> tuple[float, float]:
    """Safe preset, feature 1: turn the repulsion of a neighbour ahead to a chosen side.

    In a head-on the repulsion points straight back along the course and only cancels the
    attraction (the paper's stand-off 25 m apart). Turned sideways, it makes the vehicle
    pass. Between apfd vehicles both turn right, as the rules of the air say for a head-on
    (and a crowd circulates one way instead of jamming). A vehicle that will not move out
    of the way is passed on the side where the closest point of approach already lies
    (``rel`` + relative velocity x time to CPA), so we never step into its path; a
    predicted miss under ``tie_break_miss_m`` is a tie, passed to the right. Between apfd
    vehicles the right is the rule for a tie only: one whose bearing clearly turns, at
    ``tie_break_coop_turn_m_s`` or more of relative speed across the line of sight, is passed
    on the side it is turning to (turning right there made both cross the other's track:
    13.8-14.3 m in the Monte Carlo). That sense (relative position x relative velocity) both
    compute alike, both factors' signs reversed, so their choices agree; the CPA side relative
    to each one's course would not in a crossing. Below that speed across (a collision course,
    a stand-off, or what a delayed beacon's velocity error can fake in a shallow crossing) the
    side chosen before is kept, the right if none.
    A neighbour counts as ahead within ``tie_break_front_deg`` of our course; one behind us
    is overtaking and gets plain repulsion (the overtaken vehicle keeps its course). Once
    chosen, the side is held for ``tie_break_hold_s``, so it never flips back and forth.
    """
    course = to_target if math.hypot(*to_target) > COINCIDENT_M else (own.vn_m_s, own.ve_m_s)
    course_norm = math.hypot(*course)
    want = 0
    if course_norm > COINCIDENT_M:
        to_n = (-direction[0], -direction[1])
        cos_bearing = (course[0] * to_n[0] + course[1] * to_n[1]) / course_norm
        if cos_bearing > math.cos(math.radians(params.tie_break_front_deg)):
            vr = (own.vn_m_s - n.vn_m_s, own.ve_m_s - n.ve_m_s)  # our velocity relative to it
            vr2 = vr[0] * vr[0] + vr[1] * vr[1]
            t_cpa = max(0.0, -(rel[0] * vr[0] + rel[1] * vr[1]) / vr2) if vr2 > 1e-9 else 0.0
            cpa = (rel[0] + vr[0] * t_cpa, rel[1] + vr[1] * t_cpa)  # it -> us at closest approach
            cross = course[0] * cpa[1] - course[1] * cpa[0]  # > 0: we pass with it on our left
            turn_m_s = params.tie_break_coop_turn_m_s
            if n.kind == "beacon" and turn_m_s > 0.0:
                # The sense the pair turns about each other: both compute it from the same two
                # positions and velocities, both factors' signs reversed, so they agree.
                turn = rel[0] * vr[1] - rel[1] * vr[0]  # |rel| x the relative speed across the line
                held = sides.get(n.sender_id)
                if abs(turn) >= turn_m_s * math.hypot(rel[0], rel[1]):
                    want = 1 if turn < 0.0 else -1  # the side the miss already lies on
                else:  # what velocity errors can fake: a tie, or the side chosen before
                    want = held[0] if held is not None and held[0] != 0 else 1
            elif n.kind == "beacon" or math.hypot(*cpa) < params.tie_break_miss_m:
                want = 1  # cooperative, or a true tie: both give way to the right
            else:
                want = 1 if cross > 0 else -1  # it will not move: pass on the side the CPA lies
    side = _side(sides, n.sender_id, want, now_s, params.tie_break_hold_s)
    if side == 0:
        return direction
    # Rotating the away-from-it vector by -angle turns it toward our right-hand side.
    return _rotate(direction, -side * math.radians(params.tie_break_angle_deg))


def _evade(direction: tuple[float, float], push_m_s: float, to_target: tuple[float, float], n: NeighborState,
           own: OwnState, rel: tuple[float, float], sides: dict[int, tuple[int, float]], now_s: float,
           params: ApfParams, committed: bool = False) -> tuple[float, float]:
    """Safe preset, feature 7: step off the track of a vehicle that does not avoid.

    Eq. 3 pushes straight away from the neighbour. For a faster vehicle overtaking from
    behind on our line that is *along our course*: we cannot outrun it, and it closes
    until it hits us (the fast engine measured 0.00 m, real SITL 0.27 m). From the side it
    pushes us along its track. What increases the miss distance is moving across the
    relative track: the repulsion is turned perpendicular to the relative velocity, to the
    side with the larger miss at the closest point of approach (CPA) that we can reach: the
    miss there now plus what a push adds by then within ``v_max`` (so a crossing vehicle
    that is faster is passed behind); within ``tie_break_miss_m`` of a tie the side away from
    its track (a hovering own vehicle stepped right into it), and with its track through us
    (under ``EVADE_TIE_M``) the right of our course. Any bearing: ahead, beside or behind. A vehicle
    moving away from us gets plain repulsion. The side, once chosen, is held for
    ``tie_break_hold_s``, and for good once it is inside ``min_radius_m`` (``committed``):
    a side changed late sends us across its track (an MC crossing flipped at 18 m and met the
    intruder at 2.8 m). Cooperative apfd vehicles keep the right-hand rule (feature 1):
    they avoid too. The command itself is then kept out of its velocity obstacle by
    :func:`_guard`.
    """
    vr_n, vr_e = own.vn_m_s - n.vn_m_s, own.ve_m_s - n.ve_m_s  # our velocity relative to it
    vr2 = vr_n * vr_n + vr_e * vr_e
    approach = rel[0] * vr_n + rel[1] * vr_e  # < 0: closing
    if vr2 < 1e-9 or approach >= 0.0:
        return direction
    t_cpa = -approach / vr2
    cpa_n, cpa_e = rel[0] + vr_n * t_cpa, rel[1] + vr_e * t_cpa  # it -> us at the closest approach
    norm = math.sqrt(vr2)
    right_n, right_e = -vr_e / norm, vr_n / norm  # the right of the relative velocity
    # Which side gives the larger miss at the CPA: where it lies now (signed, + = right),
    # plus what we can add by then, pushing at `push_m_s` (eq. 3's magnitude, but at least
    # v_max / 2: the side is chosen at the gate's faint edge and then held) and never faster
    # than v_max (a push along our velocity at full speed adds almost nothing).
    miss_m = right_n * cpa_n + right_e * cpa_e
    along = right_n * own.vn_m_s + right_e * own.ve_m_s
    push_m_s = max(push_m_s, params.v_max / 2.0)  # judged at a firm push, not a faint first one
    gain_right = min(push_m_s, max(0.0, params.v_max - along))
    gain_left = min(push_m_s, max(0.0, params.v_max + along))
    right_m, left_m = miss_m + gain_right * t_cpa, -miss_m + gain_left * t_cpa
    if abs(right_m - left_m) >= params.tie_break_miss_m:
        want = 1 if right_m > left_m else -1
    elif abs(miss_m) > EVADE_TIE_M:  # a near tie: away from its track, never across it
        want = 1 if miss_m > 0.0 else -1
    else:  # a tie (the same line): the right of our course
        course = to_target if math.hypot(*to_target) > COINCIDENT_M else (own.vn_m_s, own.ve_m_s)
        want = 1 if right_e * course[0] - right_n * course[1] >= 0.0 else -1
    side = _side(sides, n.sender_id, want, now_s, math.inf if committed else params.tie_break_hold_s)
    return (side * right_n, side * right_e)


def coop_closing_max_m_s(d: float, guard_m: float, brake_m_s2: float, v_max: float) -> float | None:
    """Safe preset, feature 1: how fast the command may close on an apfd vehicle ``d`` away
    (distance less the GPS margin), or None: no limit.

    Nothing within ``guard_m``. Beyond it, what braking at ``brake_m_s2`` stops within the
    distance left to ``guard_m``, both vehicles braking (each closes by ``v**2 / (2 a)``, the
    pair by twice that): ``sqrt(a (d - guard_m))``. Stopping only at ``guard_m`` was too late for
    a crowd that pressed two vehicles together at speed: MC encounters closed at 6.6 m/s and
    8.4 m/s from 24 m and came within 13.2 m and 14.7 m."""
    if d < guard_m:
        return 0.0
    if brake_m_s2 > 0.0:
        closing_max = math.sqrt(brake_m_s2 * (d - guard_m))
        if closing_max < v_max:
            return closing_max
    return None


def _coop_need_m_s(n: NeighborState, un: float, ue: float, closing_max_m_s: float) -> float:
    """Feature 1: the speed away from an apfd vehicle (along (un, ue), from it to us) our command
    needs: our own closing at most ``closing_max_m_s``, the pair's at most twice that."""
    need = n.vn_m_s * un + n.ve_m_s * ue - 2.0 * closing_max_m_s
    return need if need > -closing_max_m_s else -closing_max_m_s


def _no_closing(command: tuple[float, float], n: NeighborState, rel: tuple[float, float], distance_m: float,
                closing_max_m_s: float, v_max: float) -> tuple[float, float]:
    """Safe preset, feature 1: the command closes on an apfd vehicle close in no faster than
    ``closing_max_m_s`` (:func:`coop_closing_max_m_s`: 0 within ``coop_guard_m``), and the pair
    closes no faster than twice that at the neighbour's velocity.

    Repulsion is summed with the attraction and the sum limited to ``v_max``: in a crowd the
    repulsion of several neighbours is clipped, and an attraction towards one of them keeps
    part of its pull (an 8-vehicle MC encounter closed at 3.8 m/s from 23 m to 14 m). Close
    in, the part of the command towards the neighbour beyond that speed is removed; the other
    vehicle does the same, so the pair stops closing whatever the sum was. The pair's closing
    speed is judged too: a delayed beacon's stale position turns the line of sight, and two
    vehicles flying side by side at speed each saw its own command moving away while the pair
    closed at 2.5 m/s (MC encounter 21498, beacon delay 0.48 s: 9.2 m); relative to the other's
    velocity that error is small. Across the line of sight the command is kept as far as
    ``v_max`` allows: the vehicles still pass each other."""
    if distance_m <= COINCIDENT_M:
        return command
    un, ue = rel[0] / distance_m, rel[1] / distance_m  # from it to us
    away = command[0] * un + command[1] * ue
    need = _coop_need_m_s(n, un, ue, closing_max_m_s)
    if away >= need:
        return command
    cn, ce = command[0] + (need - away) * un, command[1] + (need - away) * ue
    if cn * cn + ce * ce <= v_max * v_max:
        return (cn, ce)
    need = need if need < v_max else v_max
    tn, te = cn - need * un, ce - need * ue  # the part across the line of sight
    tnorm = math.hypot(tn, te)
    room = math.sqrt(v_max * v_max - need * need)
    scale = room / tnorm if tnorm > room else 1.0
    return (need * un + tn * scale, need * ue + te * scale)


# n, rel, distance, radius (None: apfd), side, the apfd vehicle's closing_max_m_s (unused for a non-avoider)
Guard = tuple[NeighborState, tuple[float, float], float, float | None, int, float]


def guard_all(command: tuple[float, float], guards: list[Guard], v_max: float) -> tuple[float, float]:
    """Features 7 and 1 together: the command kept out of every non-avoider's velocity obstacle
    (:func:`_guard`) and not closing on any apfd vehicle close in (:func:`_no_closing`).

    Each guard is applied in turn, and the last can undo the others: an MC vehicle among three
    non-avoiders came within 3.7 m of one. With ``JOINT_MIN_NONCOOP`` non-avoiders guarded at
    once and the result still breaking any guard, the velocity (the command, each guard's own
    answer, 36 headings at full, 2/3 and 1/3 of ``v_max``, or stopping) that breaks them least,
    all scored at once (:func:`_shortfall`), is flown, ties to the one nearest the command; it
    must beat the in-turn answer by ``JOINT_SLACK_M_S``. With two (or one non-avoider and
    close apfd vehicles) the guards stay in turn: scored together, of 1 725 MC encounters more
    got worse than better (a new loss at 14.6 m, after a slow vehicle stopped on a track).
    """
    total = command
    for n, rel, distance_m, radius_m, side, closing_max in guards:
        if radius_m is None:
            total = _no_closing(total, n, rel, distance_m, closing_max, v_max)
        else:
            total = _guard(total, n, rel, distance_m, radius_m, side, v_max)
    if sum(g[3] is not None for g in guards) < JOINT_MIN_NONCOOP:
        return total
    worst = sum(_shortfall(total, g) for g in guards)
    if worst <= JOINT_SLACK_M_S:
        return total
    candidates = [command]
    for n, rel, distance_m, radius_m, side, closing_max in guards:
        candidates.append(_no_closing(command, n, rel, distance_m, closing_max, v_max) if radius_m is None
                          else _guard(command, n, rel, distance_m, radius_m, side, v_max))
    candidates += _headings(v_max, (1.0, 2.0 / 3.0, 1.0 / 3.0))
    candidates.append((0.0, 0.0))
    best, best_score, best_gap = total, worst - JOINT_SLACK_M_S, 0.0  # the sequential answer unless clearly beaten
    for c in candidates:
        score = sum(_shortfall(c, g) for g in guards)
        gap = (c[0] - command[0]) ** 2 + (c[1] - command[1]) ** 2
        if score < best_score - 1e-9 or (abs(score - best_score) <= 1e-9 and gap < best_gap):
            best, best_score, best_gap = c, score, gap
    return best


JOINT_MIN_NONCOOP = 3  # guard_all: scored together only with this many non-avoiders guarded at once
JOINT_SLACK_M_S = 0.05  # guard_all: a joint answer must break the guards by this much less than the sequential one
JOINT_NEAR_M = 10.0  # guard_all: a non-avoider's lacking miss counts in full within this of its radius, less beyond
COOP_WEIGHT = 1.0  # guard_all: per m/s of closing on a close apfd vehicle


def _shortfall(c: tuple[float, float], g: Guard) -> float:
    """How much velocity ``c`` breaks guard ``g``: how much slower than :func:`_coop_need_m_s` it
    moves away from a close apfd vehicle (x ``COOP_WEIGHT`` per m/s); inside a non-avoider's radius, backing off slower than it comes
    (x10 per m/s); outside, the metres its closest approach misses the radius by, in full within
    ``JOINT_NEAR_M`` of the radius and less the farther it is now."""
    n, rel, distance_m, radius_m, _, closing_max = g
    if distance_m <= COINCIDENT_M:
        return 0.0
    un, ue = rel[0] / distance_m, rel[1] / distance_m  # from it to us
    if radius_m is None:
        excess = _coop_need_m_s(n, un, ue, closing_max) - (c[0] * un + c[1] * ue)
        return excess * COOP_WEIGHT if excess > 0.0 else 0.0
    if distance_m <= radius_m:
        need = n.vn_m_s * un + n.ve_m_s * ue
        away = c[0] * un + c[1] * ue
        return 10.0 * (need - away) if away < need else 0.0
    wn, we = c[0] - n.vn_m_s, c[1] - n.ve_m_s
    approach = wn * un + we * ue
    if approach >= 0.0:
        return 0.0
    miss = abs(_cpa_miss_m(wn, we, un, ue, distance_m))
    if miss >= radius_m:
        return 0.0
    # The miss lacking, weighted by how near it is now: the same for every candidate (a weight
    # by the candidate's own time to the closest approach rewards slowing down on its track).
    return (radius_m - miss) * JOINT_NEAR_M / max(JOINT_NEAR_M, distance_m - radius_m)


def _guard(command: tuple[float, float], n: NeighborState, rel: tuple[float, float], distance_m: float,
           radius_m: float, side: int, v_max: float) -> tuple[float, float]:
    """Safe preset, feature 7: keep the command out of a non-avoiding vehicle's velocity obstacle.

    Repulsion is summed with the attraction, so an attraction across the intruder's track
    cancels the sideways step (an MC crossing kept flying at 5.4 m/s into a vehicle that was
    going to miss it by 12.8 m, and met it at 6.8 m). This acts on the command instead: with
    the neighbour flying straight on at its velocity, our velocity relative to it must not
    bring us within ``radius_m`` (``ds`` plus the GPS margin) of it. A relative velocity
    inside that cone is moved to its edge on the side ``_evade`` holds (the one the closest
    approach lies on; 0, no side yet: the nearer edge), keeping its speed along the edge, as
    close to the command as ``v_max`` allows. Already within ``radius_m``: the command is not
    allowed to close on it, and moves away at least as fast as it comes towards us (as far
    as ``v_max`` goes). Pure kinematics on the command: what any multirotor can fly.
    """
    if distance_m <= COINCIDENT_M:
        return command
    un, ue = rel[0] / distance_m, rel[1] / distance_m  # from it to us
    cn, ce = command
    if distance_m <= radius_m:  # inside: no closing
        need = n.vn_m_s * un + n.ve_m_s * ue
        need = need if need > 0.0 else 0.0
        away = cn * un + ce * ue
        if away >= need:
            return command
        cn, ce = cn + (need - away) * un, ce + (need - away) * ue
        if cn * cn + ce * ce <= v_max * v_max:
            return (cn, ce)
        if need >= v_max:  # it comes faster than we can back off: widen the miss instead
            return _escape(command, n, rel, distance_m, v_max, True)
        tn, te = cn - need * un, ce - need * ue  # the part across the line of sight
        tnorm = math.hypot(tn, te)
        room = math.sqrt(v_max * v_max - need * need)
        scale = room / tnorm if tnorm > room else 1.0
        return (need * un + tn * scale, need * ue + te * scale)
    vn, ve = cn - n.vn_m_s, ce - n.ve_m_s  # our velocity relative to it
    approach = vn * un + ve * ue
    if approach >= 0.0:
        return command
    miss = _cpa_miss_m(vn, ve, un, ue, distance_m)
    if abs(miss) >= radius_m:
        return command
    if side == 0:
        side = 1 if miss >= 0.0 else -1
    # The cone's edge on that side: from us towards it, turned by asin(radius / distance).
    sin_b = radius_m / distance_m
    cos_b = math.sqrt(1.0 - sin_b * sin_b)
    wn, we = -un, -ue
    en, ee = cos_b * wn - side * sin_b * we, cos_b * we + side * sin_b * wn
    along = vn * en + ve * ee
    lam = along if along > 0.0 else 0.0
    # The edge is n.v + lam * e; the speeds on it within v_max are lam in [lo, hi].
    b = n.vn_m_s * en + n.ve_m_s * ee
    disc = b * b - (n.vn_m_s * n.vn_m_s + n.ve_m_s * n.ve_m_s - v_max * v_max)
    if disc < 0.0:  # the edge is out of reach (a faster intruder)
        return _escape(command, n, rel, distance_m, v_max, False)
    root = math.sqrt(disc)
    lo, hi = -b - root, -b + root
    if hi < 0.0:
        return _escape(command, n, rel, distance_m, v_max, False)
    lam = hi if lam > hi else (lo if lam < lo else lam)
    lam = lam if lam > 0.0 else 0.0
    return (n.vn_m_s + lam * en, n.ve_m_s + lam * ee)


def _cpa_miss_m(wn: float, we: float, un: float, ue: float, distance_m: float) -> float:
    """The miss at the closest approach, signed (+: on its right), of our velocity (wn, we)
    relative to a neighbour ``distance_m`` away along the unit vector (un, ue) from it to us,
    flying straight on; (wn, we) must be closing on it (so not zero)."""
    return (wn * ue - we * un) * distance_m / math.hypot(wn, we)


ESCAPE_DIRECTIONS = 36  # feature 7: headings tried when no velocity keeps the miss (every 10 deg)
_UNIT_HEADINGS = tuple((math.cos(2.0 * math.pi * k / ESCAPE_DIRECTIONS), math.sin(2.0 * math.pi * k / ESCAPE_DIRECTIONS))
                       for k in range(ESCAPE_DIRECTIONS))


def _headings(v_max: float, fractions: tuple[float, ...]) -> list[tuple[float, float]]:
    """Feature 7's candidate velocities: every ``ESCAPE_DIRECTIONS`` heading at each fraction of
    ``v_max``, fraction by fraction."""
    return [(f * v_max * c, f * v_max * s) for f in fractions for c, s in _UNIT_HEADINGS]


def _escape(command: tuple[float, float], n: NeighborState, rel: tuple[float, float], distance_m: float,
            v_max: float, never_towards: bool) -> tuple[float, float]:
    """Feature 7, when no velocity within ``v_max`` keeps a faster intruder's miss: the
    velocity (36 headings at full and at half speed, or stopping) that widens it most, on
    either side, never towards it when ``never_towards``. Fleeing along the line of sight or
    along the cone's edge only turns the encounter into a stern chase it wins (an MC vehicle
    fled radially, 4.7 m); across its track, or stopping to let it cross ahead, is where the
    miss grows. Ties go to the velocity nearest the command."""
    un, ue = rel[0] / distance_m, rel[1] / distance_m
    best, best_score, best_gap = command, -math.inf, math.inf
    for cn, ce in [*_headings(v_max, (1.0, 0.5)), (0.0, 0.0)]:  # full and half speed, and stopping
        if never_towards and cn * un + ce * ue < 0.0:
            continue
        wn, we = cn - n.vn_m_s, ce - n.ve_m_s
        if math.hypot(wn, we) <= COINCIDENT_M or wn * un + we * ue >= 0.0:
            score = distance_m  # not closing: the distance now is the miss
        else:
            score = abs(_cpa_miss_m(wn, we, un, ue, distance_m))  # the miss, either side: any way out
        gap = (cn - command[0]) ** 2 + (ce - command[1]) ** 2
        if score > best_score + 1e-9 or (abs(score - best_score) <= 1e-9 and gap < best_gap):
            best, best_score, best_gap = (cn, ce), score, gap
    return best
