"""The batch engine: the fast engine's very run, with every vehicle stepped as numpy arrays.

``apfd-sim --engine batch`` flies one scenario; :func:`run_many` flies many independent
runs (Monte Carlo encounters) at once, each in its own *group*: beacons never cross
groups, and every group keeps its own seed, faults and end. Per physics step the work is
a fixed number of numpy calls over all vehicles of all groups, so the Python cost is paid
once per step instead of once per vehicle, neighbour and beacon.

What is stepped, exactly as :mod:`apfd.sim.fast` does (same order within a step, same
phases, the same counter-based fault decisions, the same cutoffs):

* the vehicle model (:func:`apfd.sim.model.step` in GUIDED and LAND, the only modes the
  fast engine flies) at 50 Hz;
* telemetry at 10 Hz (truth + the vehicle's GPS offset);
* beacons at 5 Hz with loss, duplication, delay and reordering, into one neighbour table
  per receiver (:class:`apfd.core.neighbors.NeighborTable`'s rules: sequence numbers,
  expiry at the receiver's tick, ``max_senders`` with eviction of a timed-out entry);
* the control tick at 10 Hz: :func:`step_batch`, the vectorised :func:`apfd.core.tick.step`
  (mission sequencer and :func:`apfd.core.apf.compute` with every feature of both presets,
  the tie-break sides and the gate hysteresis carried per (vehicle, neighbour)).

Exactness: every float operation is the scalar code's, in the scalar code's order
(``math.hypot`` is reproduced bit for bit by :func:`hypot`, repulsions are summed per
vehicle in sender-id order with ``np.add.at``, which adds sequentially), so on this machine
the tracks are bit-identical to the fast engine's; the tests assert the contract the
issue sets (commands within 1e-9 m/s of ``tick.step`` on random states, tracks within
1 cm on the encounter suite and the paper's scenarios) and report the largest difference
seen. What could break bit-identity elsewhere: a CPython whose ``math.hypot`` is computed
differently (3.12 uses an fma), or a libm whose ``exp``/``cos`` differ (those are only
called through :mod:`math`, on constants, never through numpy).

The scalar fast engine stays the reference: the batch engine reuses its setup (vehicle
templates, phases, GPS errors, the cutoff and delivery radius), and refuses controller
parameters it was not reviewed for (:data:`SUPPORTED_FIELDS`) rather than ignore them.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import math
import time
from collections import defaultdict
from typing import Callable, NamedTuple, Sequence

import numpy as np

from apfd.core import apf
from apfd.core.apf import COINCIDENT_M, REPULSION_CEILING_M_S, ApfParams, ControllerMemory
from apfd.core.mission import Progress
from apfd.core.neighbors import NeighborTable
from apfd.core.state import OwnState
from apfd.sim import fast, model
from apfd.sim.model import Mode
from apfd.sim.scenario import Scenario
from apfd.sim.tracks import RunResult, Track

__all__ = ["run", "run_many", "step_batch", "hypot", "SUPPORTED_FIELDS", "UnsupportedParams", "KIND_CODES"]

#: ApfParams fields the vectorised controller implements. A field not listed here makes the
#: engine refuse to run (it would otherwise silently ignore a controller feature).
SUPPORTED_FIELDS = frozenset({
    "preset", "v_max", "d0", "ds", "alpha", "time_to_react", "altitude_gain_1_s", "climb_max_m_s",
    "descent_max_m_s", "tie_break", "tie_break_angle_deg", "tie_break_front_deg", "tie_break_miss_m",
    "tie_break_coop_turn_m_s", "coop_guard_m", "coop_brake_m_s2",
    "tie_break_hold_s", "closing_gate", "gate_hold_s", "gate_fade_m", "min_radius_m", "predict",
    "max_predict_s", "gps_margin_m", "stale_after_s", "stale_caution_radius_m", "stale_speed_m_s",
    "accel_limit_m_s2", "vertical_margin_m", "adsb_margin_m", "adsb_time_to_react",
    "evade_noncoop", "yield_radius_m",
})
KIND_CODES = {"beacon": 0, "noncoop": 1, "adsb": 2}
OWN_ROWS = ("n", "e", "d", "vn", "ve", "vd", "speed")  # the daemon's OwnState, and its speed


class UnsupportedParams(ValueError):
    """ApfParams has fields the batch engine does not implement."""


def check_params() -> None:
    missing = {f.name for f in dataclasses.fields(ApfParams)} - SUPPORTED_FIELDS
    if missing:
        raise UnsupportedParams(f"the batch engine does not implement ApfParams field(s) {sorted(missing)}: "
                                f"use the fast engine")


# --------------------------------------------------------------------------------------
# math.hypot, bit for bit

def _dl_mul(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Dekker's product with Veltkamp splitting, as CPython 3.11's mathmodule.c dl_mul().
    t = x * 134217729.0
    xh = t - (t - x)
    xl = x - xh
    t = y * 134217729.0
    yh = t - (t - y)
    yl = y - yh
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    return z, p - z + q + xl * yl


_NUMPY_HYPOT_FROM = 1024  # below this many elements math.hypot in a loop is faster (measured)


def _dl_square(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """_dl_mul(x, x) with one split: xh*xl + xl*xh is 2*(xh*xl) exactly."""
    t = x * 134217729.0
    xh = t - (t - x)
    xl = x - xh
    p = xh * xh
    q = 2.0 * (xh * xl)
    z = p + q
    return z, p - z + q + xl * xl


def hypot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``math.hypot(x, y)`` elementwise, the same bits (CPython 3.11's vector_norm).

    ``np.hypot`` (libm) differs from ``math.hypot`` in the last bit for about one pair in a
    thousand; a gate decision on such a bit would let the engines part. Short arrays go
    through ``math.hypot`` itself (cheaper than 40 numpy calls), long ones through its
    algorithm in numpy.
    """
    n = x.size
    if n < _NUMPY_HYPOT_FROM:
        out = np.fromiter(map(math.hypot, x.tolist(), y.tolist()), float, n)
        return out if x.ndim == 1 else out.reshape(x.shape)
    with np.errstate(all="ignore"):
        return _vector_norm(np.abs(x), np.abs(y))


def _vector_norm(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    mx = np.maximum(x, y)
    _, e = np.frexp(mx)
    scale = np.ldexp(1.0, -e)
    csum = 1.0
    f1 = 0.0
    f2 = 0.0
    for v in (x, y):
        v = v * scale
        ph, pl = _dl_square(v)
        sh = csum + ph
        f2 = f2 + ((csum - sh) + ph)
        csum = sh
        f1 = f1 + pl
    h = np.sqrt(csum - 1.0 + (f1 + f2))
    ph, pl = _dl_mul(-h, h)
    sh = csum + ph
    f2 = f2 + ((csum - sh) + ph)
    f1 = f1 + pl
    h = h + (sh - 1.0 + (f1 + f2)) / (2.0 * h)
    out = h / scale
    # min and max propagate NaN: a NaN takes the branch below too
    if mx.size and not (mx.min() >= 1e-290 and mx.max() <= 1e290):
        out[mx == 0.0] = 0.0  # vector_norm returns max
        # Subnormals, inf and NaN take other branches of vector_norm: math.hypot itself.
        odd = ~((mx >= 1e-290) & (mx <= 1e290)) & (mx != 0.0)
        if odd.any():
            out[odd] = [math.hypot(a, b) for a, b in zip(x[odd].tolist(), y[odd].tolist())]
    return out


def _hypot_above(x: np.ndarray, y: np.ndarray, bound) -> tuple[np.ndarray, np.ndarray]:
    """Where ``not hypot(x, y) <= bound``, and hypot there (1.0 elsewhere).

    The exact hypot is only computed where ``x*x + y*y`` (within a few ulps of the square)
    does not settle the comparison by a wide margin: most vectors are well inside their limit."""
    q = x * x + y * y
    maybe = np.flatnonzero(~(q <= bound * bound * (1.0 - 1e-9)))
    norm = np.ones(q.shape)
    above = np.zeros(q.shape, dtype=bool)
    if len(maybe):
        h = hypot(x[maybe], y[maybe])
        norm[maybe] = h
        above[maybe] = ~(h <= (bound[maybe] if np.ndim(bound) else bound))
    return above, norm


def _hypot_below(x: np.ndarray, y: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """``hypot(x, y) < bound``, the exact hypot only where ``x*x + y*y`` leaves it open."""
    q = x * x + y * y
    b2 = bound * bound
    below = q < b2 * (1.0 - 1e-9)
    maybe = np.flatnonzero(~below & ~(q > b2 * (1.0 + 1e-9)))
    if len(maybe):
        below[maybe] = hypot(x[maybe], y[maybe]) < (bound[maybe] if np.ndim(bound) else bound)
    return below


def _hypot_within(x: np.ndarray, y: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """``~(hypot(x, y) > bound)`` (NaN within), the exact hypot only where ``x*x + y*y`` leaves it open."""
    q = x * x + y * y
    b2 = bound * bound
    within = q <= b2 * (1.0 - 1e-9)
    maybe = np.flatnonzero(~within & ~(q > b2 * (1.0 + 1e-9)))
    if len(maybe):
        within[maybe] = ~(hypot(x[maybe], y[maybe]) > bound[maybe])
    return within


def _limit(vn: np.ndarray, ve: np.ndarray, max_norm) -> tuple[np.ndarray, np.ndarray]:
    """apf.limit, elementwise: scaled to ``max_norm`` where longer. In place (pass arrays of
    your own): the exact hypot and the scaling only where ``x*x + y*y`` leaves it open."""
    q = vn * vn + ve * ve
    m = (~(q <= max_norm * max_norm * (1.0 - 1e-9))).nonzero()[0]
    if len(m):
        x, y, mx = vn.take(m), ve.take(m), _at(max_norm, m)
        h = hypot(x, y)
        scale = np.where(h <= mx, 1.0, mx / h)  # NaN clips (apf.limit's `norm <= max_norm`)
        vn[m], ve[m] = x * scale, y * scale
    return vn, ve


def _run_starts(x: np.ndarray) -> np.ndarray:
    """Where ``x`` (grouped, not empty) starts a run of equal values: the first of each."""
    m = np.empty(len(x), dtype=bool)
    m[0] = True
    np.not_equal(x[1:], x[:-1], out=m[1:])
    return m


def _coop_need(nvn, nve, rel_n, rel_e, dist, closing_max) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """apf._no_closing's unit vector from the neighbour to us and its need (apf._coop_need_m_s),
    elementwise: what does not depend on the command. It acts where ``dist > COINCIDENT_M``
    and ``not command . (un, ue) >= need``; then :func:`_no_closing`."""
    un, ue = rel_n / dist, rel_e / dist  # from it to us
    need = nvn * un + nve * ue - 2.0 * closing_max
    need = np.where(need > -closing_max, need, -closing_max)
    return un, ue, need


def _no_closing(c0, c1, un, ue, away, need, v_max) -> tuple[np.ndarray, np.ndarray]:
    """apf._no_closing elementwise where it acts (see :func:`_coop_need`; ``away`` is the command
    ``(c0, c1)`` along ``(un, ue)``): the command moved to ``need``, within v_max."""
    cn, ce = c0 + (need - away) * un, c1 + (need - away) * ue
    vm2 = v_max * v_max
    past = np.flatnonzero(~(cn * cn + ce * ce <= vm2))
    if len(past):  # pushed past v_max: the radial part kept, the part across scaled
        vm = _at(v_max, past)
        nd = need[past]
        nd = np.where(nd < vm, nd, vm)
        u0, u1 = un[past], ue[past]
        tn, te = cn[past] - nd * u0, ce[past] - nd * u1
        tnorm = hypot(tn, te)
        room = np.sqrt(_at(vm2, past) - nd * nd)
        scale = np.where(tnorm > room, room / tnorm, 1.0)
        cn[past] = nd * u0 + tn * scale
        ce[past] = nd * u1 + te * scale
    return cn, ce


def _on_somewhere(x) -> bool:
    """A feature's parameter is above 0 for some pair: always where it varies (an array),
    else its one value (a uniform row is read as a scalar, see :meth:`Params.take`)."""
    return isinstance(x, np.ndarray) or x > 0.0


def _where_on(mask: np.ndarray, x) -> np.ndarray:
    """``mask`` where the feature's parameter ``x`` is above 0 (given :func:`_on_somewhere`)."""
    return mask & (x > 0.0) if isinstance(x, np.ndarray) else mask


def _pmax0(x: np.ndarray) -> np.ndarray:
    """Python's ``max(0.0, x)``."""
    return np.where(x > 0.0, x, 0.0)


# --------------------------------------------------------------------------------------
# The controller, vectorised

class Params:
    """The controller parameters of many vehicles: one row per ApfParams field (one column per
    vehicle), plus constants derived through :mod:`math` (cos of the tie-break angles). Two
    matrices (floats, flags), so that selecting vehicles is two numpy calls.

    A row with the same value (the same bits) for every vehicle reads as that one numpy
    scalar, here and in every ``take``: a swarm flies one preset, and a scalar spares the
    controller a gather per row and tick (index such a row with :func:`_at`)."""

    __slots__ = ("floats", "flags", "_row", "uniform")
    DERIVED = ("cos_front", "right_cos", "right_sin", "left_cos", "left_sin")

    def __init__(self, floats: np.ndarray, flags: np.ndarray, rows: dict[str, tuple[bool, int]]) -> None:
        self.floats, self.flags, self._row = floats, flags, rows
        self.uniform: dict[str, np.generic] = {}
        for name, (flag, i) in rows.items():
            row = flags[i] if flag else floats[i]
            bits = row if flag else row.view(np.int64)
            if len(row) and (bits == bits[0]).all():
                self.uniform[name] = row[0]

    @staticmethod
    def of(params: Sequence[ApfParams]) -> "Params":
        check_params()
        fl, fg, rows = [], [], {}
        for f in dataclasses.fields(ApfParams):
            if f.name == "preset":
                continue
            flag = f.type in ("bool", bool)
            (fg if flag else fl).append([getattr(p, f.name) for p in params])
            rows[f.name] = (flag, len(fg if flag else fl) - 1)
        right = [-1 * math.radians(p.tie_break_angle_deg) for p in params]  # side +1 (apf._tie_break)
        left = [1 * math.radians(p.tie_break_angle_deg) for p in params]  # side -1
        for name, values in zip(Params.DERIVED, (
                [math.cos(math.radians(p.tie_break_front_deg)) for p in params],
                [math.cos(x) for x in right], [math.sin(x) for x in right],
                [math.cos(x) for x in left], [math.sin(x) for x in left])):
            fl.append(values)
            rows[name] = (False, len(fl) - 1)
        return Params(np.array(fl, dtype=float).reshape(len(fl), len(params)),
                      np.array(fg, dtype=bool).reshape(len(fg), len(params)), rows)

    def __getitem__(self, name: str) -> np.ndarray | np.generic:
        one = self.uniform.get(name)
        if one is not None:
            return one
        flag, i = self._row[name]
        return self.flags[i] if flag else self.floats[i]

    def take(self, idx: np.ndarray) -> "_Taken":
        return _Taken(self, idx)


class _Taken:
    """``Params`` of the columns ``idx``, each row gathered when first read (a tick reads about
    half of them; gathering all at once cost a tenth of the controller's time)."""

    __slots__ = ("base", "idx", "_rows")

    def __init__(self, base: Params, idx: np.ndarray) -> None:
        self.base, self.idx, self._rows = base, idx, {}

    def __getitem__(self, name: str) -> np.ndarray | np.generic:
        row = self._rows.get(name)
        if row is None:
            row = self.base[name]
            row = self._rows[name] = row.take(self.idx) if isinstance(row, np.ndarray) else row
        return row

    def take(self, idx: np.ndarray) -> "_Taken":
        return _Taken(self.base, self.idx[idx])


def _at(x: np.ndarray | np.generic, idx: np.ndarray) -> np.ndarray | np.generic:
    """``x[idx]`` for a row of :class:`Params`; a uniform row (a scalar) is itself."""
    return x.take(idx) if isinstance(x, np.ndarray) else x


class Pairs(NamedTuple):
    """The neighbours of the ticking vehicles, one entry per (vehicle, neighbour), grouped by
    vehicle (``owner``, ascending) and within it by sender id, as the daemon passes them.

    ``has_side``/``side``/``side_since`` and ``gated_at`` (``-inf``: none) are the vehicle's
    controller memory about that neighbour."""

    owner: np.ndarray
    sender_id: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    down_m: np.ndarray
    vn: np.ndarray
    ve: np.ndarray
    age_s: np.ndarray
    kind: np.ndarray  # KIND_CODES
    has_side: np.ndarray
    side: np.ndarray
    side_since: np.ndarray
    gated_at: np.ndarray
    speed: np.ndarray | None = None  # math.hypot(vn, ve), as the beacon carries it (else computed)


class Own(NamedTuple):
    north_m: np.ndarray
    east_m: np.ndarray
    down_m: np.ndarray
    vn: np.ndarray
    ve: np.ndarray


class Mission(NamedTuple):
    """Waypoints per vehicle, padded to the longest mission (``count`` per vehicle)."""

    north_m: np.ndarray  # (vehicles, waypoints)
    east_m: np.ndarray
    down_m: np.ndarray
    count: np.ndarray
    arrival_radius_m: np.ndarray


class StepOut(NamedTuple):
    cmd_n: np.ndarray
    cmd_e: np.ndarray
    cmd_d: np.ndarray
    progress: np.ndarray
    mission_done: np.ndarray
    last_t_s: np.ndarray  # the new memory: time of this tick...
    last_cmd_n: np.ndarray  # ... and the command (for the rate limit)
    last_cmd_e: np.ndarray
    has_side: np.ndarray  # per pair: the new tie-break memory
    side: np.ndarray
    side_since: np.ndarray
    gated_at: np.ndarray  # per pair: -inf where the memory drops it
    gated_in: np.ndarray  # per pair (diagnostics)
    caution: np.ndarray  # per vehicle (diagnostics)


def step_batch(t_s: np.ndarray, own: Own, own_id: np.ndarray, progress: np.ndarray, plan: Mission, P: Params,
               last_t_s: np.ndarray, last_cmd_n: np.ndarray, last_cmd_e: np.ndarray, nb: Pairs) -> StepOut:
    """:func:`apfd.core.tick.step` for many vehicles at once (one entry per vehicle; ``last_t_s``
    NaN = no previous tick). Same operations in the same order, so the same bits."""
    with np.errstate(all="ignore"):
        return _step_batch(t_s, own, own_id, progress, plan, P, last_t_s, last_cmd_n, last_cmd_e, nb)


def _step_batch(t_s, own, own_id, progress, plan, P, last_t_s, last_cmd_n, last_cmd_e, nb) -> StepOut:
    A = P
    nv = len(own.north_m)
    rows = np.arange(nv)
    on, oe, od, ovn, ove = own
    # --- mission.advance / mission.target
    idx = progress.astype(np.int64, copy=True)
    last_col = max(plan.north_m.shape[1] - 1, 0)
    has_t = idx < plan.count
    j = np.minimum(idx, last_col)
    tgt_n, tgt_e = plan.north_m[rows, j], plan.east_m[rows, j]
    dn, de = tgt_n - on, tgt_e - oe
    radius_m = plan.arrival_radius_m
    a = (has_t & ~(dn * dn + de * de > radius_m * radius_m * (1.0 + 1e-9))).nonzero()[0]  # within, maybe
    a = a[_hypot_within(dn[a], de[a], radius_m[a])]
    while len(a):  # the vehicles still advancing: within arrival_radius_m of their waypoint
        idx[a] += 1
        a = a[idx[a] < plan.count[a]]
        j = np.minimum(idx[a], last_col)
        a = a[_hypot_within(plan.north_m[a, j] - on[a], plan.east_m[a, j] - oe[a], plan.arrival_radius_m[a])]
    if (idx != progress).any():  # someone advanced: its new target
        has_t = idx < plan.count
        j = np.minimum(idx, last_col)
        tgt_n, tgt_e = plan.north_m[rows, j], plan.east_m[rows, j]
        dn, de = tgt_n - on, tgt_e - oe
    tgt_d = plan.down_m[rows, j]
    # Done: hold the last waypoint's altitude (tick.step), none: 0.
    last_d = plan.down_m[rows, np.maximum(plan.count - 1, 0)]

    v_max = A["v_max"]
    # --- eq. 1
    to_n = np.where(has_t, dn, 0.0)
    to_e = np.where(has_t, de, 0.0)
    tdist = hypot(to_n, to_e)  # 0 without a target (hypot(0, 0))
    half = v_max / 2.0
    inner = v_max / (A["ds"] - tdist)
    inner = np.where(inner < half, inner, half)
    speed = np.where(tdist > A["d0"], v_max, np.where((tdist > A["ds"]) | (A["ds"] - tdist <= 0.0), half, inner))
    ok = has_t & (tdist > COINCIDENT_M)
    att_n = np.where(ok, to_n / tdist * speed, 0.0)
    att_e = np.where(ok, to_e / tdist * speed, 0.0)
    o = nb.owner
    Q = P.take(o)  # the owner's parameters, per pair
    vert_m = Q["vertical_margin_m"]
    vertical = (vert_m > 0.0) & (np.abs(nb.down_m - od[o]) > vert_m) if _on_somewhere(vert_m) else None
    # apf.target_occupant / _wait (safe, feature 8): wait at a distance from the nearest
    # neighbour with priority that holds the target
    yield_r = A["yield_radius_m"]
    reach = np.where(yield_r > 0.0, 2.0 * yield_r + apf.RETREAT_M, 0.0)
    near_goal = has_t & (tdist < reach)
    pk = near_goal.take(o).nonzero()[0] if near_goal.any() else o[:0]  # the pairs of vehicles near their goal
    if len(pk):
        op = o[pk]
        off_n = nb.north_m[pk] - tgt_n[op]
        off_e = nb.east_m[pk] - tgt_e[op]
        yr = _at(yield_r, op)
        m = (off_n * off_n + off_e * off_e <= yr * yr * (1.0 + 1e-9)).nonzero()[0]  # dg < yield_r maybe
        pk, op, off_n, off_e = pk[m], op[m], off_n[m], off_e[m]
        dg = hypot(off_n, off_e)
        leaving = np.where(dg > COINCIDENT_M, (off_n * nb.vn[pk] + off_e * nb.ve[pk]) / dg, 0.0)
        prio = (nb.kind[pk] != 0) | (nb.sender_id[pk] < own_id[op])
        occ = prio & (dg < _at(yield_r, op)) & (leaving < apf.LEAVING_M_S)
        if vertical is not None:
            occ &= ~vertical[pk]
        if occ.any():  # per vehicle the nearest occupant (the first of equal gaps, as the scalar loop)
            k = pk[occ]
            away_n = on[o[k]] - nb.north_m[k]
            away_e = oe[o[k]] - nb.east_m[k]
            gap = hypot(away_n, away_e)
            ok_ = o[k]
            first = np.lexsort((k, gap, ok_))  # by vehicle, then gap, then pair order
            of = ok_[first]
            pick = first[_run_starts(of)]
            i, away_n, away_e, gap = ok_[pick], away_n[pick], away_e[pick], gap[pick]
            # apf._wait: Python's max(-half, min(half, x)), towards or away from the occupant
            half = _at(v_max, i) / 2.0
            x = apf.WAIT_GAIN_1_S * (_at(yield_r, i) + apf.RETREAT_M - gap)
            x = np.where(x < half, x, half)
            x = np.where(x > -half, x, -half)
            apart_ = gap > COINCIDENT_M
            att_n[i] = np.where(apart_, away_n / gap * x, 0.0)
            att_e[i] = np.where(apart_, away_e / gap * x, 0.0)

    # --- eq. 2 and 3, per (vehicle, neighbour)
    n_pairs = len(o)
    now_all = t_s[o]
    nvn, nve = nb.vn, nb.ve
    predict = Q["predict"]
    if _on_somewhere(predict):
        lead = np.minimum(nb.age_s, Q["max_predict_s"])
        lead = _pmax0(lead)
    if isinstance(predict, np.ndarray):
        rel_n = on[o] - np.where(predict, nb.north_m + nvn * lead, nb.north_m)
        rel_e = oe[o] - np.where(predict, nb.east_m + nve * lead, nb.east_m)
    elif predict:
        rel_n = on[o] - (nb.north_m + nvn * lead)
        rel_e = oe[o] - (nb.east_m + nve * lead)
    else:
        rel_n = on[o] - nb.north_m
        rel_e = oe[o] - nb.east_m
    kind = nb.kind
    adsb = kind == 2
    any_adsb = adsb.any()
    gps_m = Q["gps_margin_m"]
    margin = np.where(adsb, gps_m + Q["adsb_margin_m"], gps_m) if any_adsb else gps_m
    ttr_b = Q["time_to_react"]
    ttr_a = Q["adsb_time_to_react"]
    ttr = np.where(adsb, np.where(ttr_a > 0, ttr_a, ttr_b), ttr_b) if any_adsb else ttr_b
    r = hypot(nvn, nve) if nb.speed is None else nb.speed
    dot = (nvn - ovn[o]) * rel_n + (nve - ove[o]) * rel_e
    min_r = Q["min_radius_m"]
    hold_s_all = Q["gate_hold_s"]
    caution_r = Q["stale_caution_radius_m"]
    # The pairs that may gate in (or hold, or caution): the exact hypot and eq. 2-3 for those
    # only. Elsewhere sqrt(x*x + y*y) (a few ulps from math.hypot) and the reach it bounds
    # (gate_m <= |ttr| * max(speed, |closing|)) settle `not d < max(min_r, gate_m)` with a
    # margin of 1e-9 relative; NaN and inf stay open.
    dq = np.sqrt(rel_n * rel_n + rel_e * rel_e)
    reach = np.abs(ttr) * np.maximum(r, np.abs(dot / dq))
    reach = np.maximum(reach, min_r)
    open_ = ~((dq - margin) - reach > 1e-9 * (dq + reach + (np.abs(margin) + 1.0)))
    if _on_somewhere(hold_s_all):  # gate hold
        open_ |= _where_on(now_all - nb.gated_at < hold_s_all, hold_s_all)
    if _on_somewhere(caution_r):  # stale caution
        open_ |= _where_on(nb.age_s > Q["stale_after_s"], caution_r)
    if vertical is not None:
        open_ &= ~vertical
    po = open_.nonzero()[0]
    has_side, side, since, gated0 = nb.has_side, nb.side, nb.side_since, nb.gated_at
    if len(po) < n_pairs:
        o, now, nvn, nve, rel_n, rel_e, r, dot, kind = (
            x.take(po) for x in (o, now_all, nvn, nve, rel_n, rel_e, r, dot, kind))
        has_side, side, since, gated0 = (x.take(po) for x in (has_side, side, since, gated0))
        margin, ttr = _at(margin, po), _at(ttr, po)
        Q = Q.take(po)
        min_r = Q["min_radius_m"]
    else:
        now = now_all
        has_side, side, since = has_side.copy(), side.copy(), since.copy()
    d_true = hypot(rel_n, rel_e)
    d = d_true - margin
    d = np.where(d < COINCIDENT_M, COINCIDENT_M, d)
    apart = d_true > COINCIDENT_M
    closing = np.where(apart, dot / d_true, 0.0)
    r = np.where(Q["closing_gate"] & (closing > r), closing, r)
    caution_r = Q["stale_caution_radius_m"]
    caution_pair = (caution_r > 0.0) & (_at(nb.age_s, po) > Q["stale_after_s"]) & (d < caution_r)
    gate_m = ttr * r
    hold_s = Q["gate_hold_s"]
    by_min = d < min_r
    by_ttr = ~by_min & (d < gate_m)
    by_hold = ~by_min & ~by_ttr & (hold_s > 0.0) & (now - gated0 < hold_s)
    gin = by_min | by_ttr | by_hold
    alpha = Q["alpha"]
    vm = Q["v_max"]
    mag = np.where(d * alpha * REPULSION_CEILING_M_S <= vm, REPULSION_CEILING_M_S, vm / (alpha * d))
    fade = Q["gate_fade_m"]
    depth = np.where(min_r > gate_m, min_r, gate_m) - d
    mag = np.where((fade > 0.0) & (depth < fade), mag * np.where(depth > 0.0, depth / fade, 0.0), mag)
    dir_n = rel_n / d_true
    dir_e = rel_e / d_true
    if not apart.all():  # positions coincide: the scalar rule, per pair (rare)
        for k in np.flatnonzero(~apart & gin):
            i = o[k]
            dn, de = apf._coincident_direction((float(to_n[i]), float(to_e[i])), int(own_id[i]))
            dir_n[k], dir_e[k] = dn, de

    # --- tie-break (safe, feature 1) with its side hysteresis
    ev = gin & Q["evade_noncoop"] & (kind != 0)
    tb = gin & Q["tie_break"] & ~ev
    if ev.any() or tb.any():  # per vehicle: the course (to the target, else the velocity), its norm
        use_t = tdist > COINCIDENT_M  # tdist is hypot(to_n, to_e), 0 without a target
        course_n = np.where(use_t, to_n, ovn)
        course_e = np.where(use_t, to_e, ove)
        course_norm = tdist.copy()
        nu = (~use_t).nonzero()[0]
        if len(nu):
            course_norm[nu] = hypot(ovn[nu], ove[nu])
    if ev.any():  # apf._evade (safe, feature 7): square to the relative velocity, the wider side
        k = np.flatnonzero(ev)
        ok_ = o[k]
        vr0 = ovn[ok_] - nvn[k]
        vr1 = ove[ok_] - nve[k]
        vr2 = vr0 * vr0 + vr1 * vr1
        rn, re = rel_n[k], rel_e[k]
        approach = rn * vr0 + re * vr1
        act = ~((vr2 < 1e-9) | (approach >= 0.0))
        k, ok_, vr0, vr1, vr2, rn, re, approach = (x[act] for x in (k, ok_, vr0, vr1, vr2, rn, re, approach))
        t_cpa = -approach / vr2
        cpa0 = rn + vr0 * t_cpa
        cpa1 = re + vr1 * t_cpa
        norm = np.sqrt(vr2)
        right0 = -vr1 / norm
        right1 = vr0 / norm
        miss = right0 * cpa0 + right1 * cpa1
        along = right0 * ovn[ok_] + right1 * ove[ok_]
        vm_ = _at(v_max, ok_)
        push = mag[k]
        push = np.where(vm_ / 2.0 > push, vm_ / 2.0, push)  # Python's max(push, v_max / 2)
        g_r = _pmax0(vm_ - along)
        g_r = np.where(g_r < push, g_r, push)
        g_l = _pmax0(vm_ + along)
        g_l = np.where(g_l < push, g_l, push)
        right_m = miss + g_r * t_cpa
        left_m = -miss + g_l * t_cpa
        c0, c1 = course_n[ok_], course_e[ok_]
        want = np.where(np.abs(right_m - left_m) >= _at(A["tie_break_miss_m"], ok_),
                        np.where(right_m > left_m, 1, -1),
                        np.where(np.abs(miss) > apf.EVADE_TIE_M, np.where(miss > 0.0, 1, -1),
                                 np.where(right1 * c0 - right0 * c1 >= 0.0, 1, -1))).astype(side.dtype)
        held = has_side[k] & ((side[k] == want) | (now[k] - since[k] < _at(A["tie_break_hold_s"], ok_))
                              | (d[k] < _at(min_r, k)))  # committed inside min_radius_m
        side[k] = np.where(held, side[k], want)
        since[k] = np.where(held, since[k], now[k])
        has_side[k] = True
        dir_n[k] = side[k] * right0
        dir_e[k] = side[k] * right1
    if tb.any():
        k = np.flatnonzero(tb)
        ok_ = o[k]
        c0, c1 = course_n[ok_], course_e[ok_]
        cnorm = course_norm[ok_]
        d0_, d1_ = dir_n[k], dir_e[k]
        s_k, has_k, since_k, now_k, coop_k = side[k], has_side[k], since[k], now[k], kind[k] == 0
        cos_b = (c0 * -d0_ + c1 * -d1_) / cnorm
        ahead = (cnorm > COINCIDENT_M) & (cos_b > _at(P["cos_front"], ok_))
        vr0 = ovn[ok_] - nvn[k]
        vr1 = ove[ok_] - nve[k]
        vr2 = vr0 * vr0 + vr1 * vr1
        rn, re = rel_n[k], rel_e[k]
        t_cpa = np.where(vr2 > 1e-9, _pmax0(-(rn * vr0 + re * vr1) / vr2), 0.0)
        cpa0 = rn + vr0 * t_cpa
        cpa1 = re + vr1 * t_cpa
        cross = c0 * cpa1 - c1 * cpa0
        tie = coop_k | _hypot_below(cpa0, cpa1, _at(A["tie_break_miss_m"], ok_))
        want = np.where(tie | (cross > 0), 1, -1)
        turn_m_s = _at(A["tie_break_coop_turn_m_s"], ok_)
        coop = coop_k & (turn_m_s > 0.0)
        if coop.any():  # apf._tie_break: an apfd vehicle is passed on the side its bearing turns to
            spin = rn * vr1 - re * vr0
            kept = np.where(has_k & (s_k != 0), s_k, 1)
            want_c = np.where(np.abs(spin) >= turn_m_s * d_true[k], np.where(spin < 0.0, 1, -1), kept)
            want = np.where(coop, want_c, want)
        want = np.where(ahead, want, 0).astype(side.dtype)
        held = has_k & ((s_k == want) | (now_k - since_k < _at(A["tie_break_hold_s"], ok_)))
        s = np.where(held, s_k, want)
        side[k] = s
        since[k] = np.where(held, since_k, now_k)
        has_side[k] = True
        c = np.where(s > 0, _at(P["right_cos"], ok_), _at(P["left_cos"], ok_))
        sn = np.where(s > 0, _at(P["right_sin"], ok_), _at(P["left_sin"], ok_))
        turn = s != 0
        dir_n[k] = np.where(turn, d0_ * c - d1_ * sn, d0_)
        dir_e[k] = np.where(turn, d0_ * sn + d1_ * c, d1_)
    gated_at = np.where(gin & ~by_hold, now, gated0)

    rep_n = np.zeros(nv)
    rep_e = np.zeros(nv)
    gk = np.flatnonzero(gin)
    if len(gk):
        og = o[gk]
        # bincount adds sequentially, in pair order, from 0.0: the scalar sum's order
        rep_n = np.bincount(og, weights=dir_n[gk] * mag[gk], minlength=nv)
        rep_e = np.bincount(og, weights=dir_e[gk] * mag[gk], minlength=nv)
        gv = og[_run_starts(og)]  # the vehicles repelled (pairs are grouped by owner): the others' is 0
        rep_n[gv], rep_e[gv] = _limit(rep_n[gv], rep_e[gv], _at(v_max, gv))
    caution = np.zeros(nv, dtype=bool)
    caution[o[caution_pair]] = True

    tot_n, tot_e = _limit(att_n + rep_n, att_e + rep_e, v_max)
    # apf.coop_closing_max_m_s (safe, feature 1): 0 within coop_guard_m, braking room beyond it
    guard_m, brake = Q["coop_guard_m"], Q["coop_brake_m_s2"]
    closing_max = np.where(d < guard_m, 0.0, np.sqrt(brake * _pmax0(d - guard_m)))
    cg = gin & (kind == 0) & ((d < guard_m) | ((brake > 0.0) & (closing_max < vm)))
    if ev.any() or cg.any():  # apf.guard_all (safe, features 7 and 1): per vehicle, its pairs in pair order
        mixed = np.zeros(nv, dtype=bool)  # a non-avoider guarded: apf.guard_all itself, below
        mixed[o[ev]] = True
        kc = np.flatnonzero(cg & ~mixed[o])
        # apfd vehicles alone: guard_all is apf._no_closing in turn. A guard the command already
        # meets returns it unchanged, so per vehicle only the first guard that acts (after the one
        # applied last) changes it: each round applies that one guard of every vehicle at once.
        if len(kc):
            i = o[kc]  # grouped by owner, in pair order
            dist = d_true[kc]
            un, ue, need = _coop_need(nvn[kc], nve[kc], rel_n[kc], rel_e[kc], dist, closing_max[kc])
            judged = ~(dist > COINCIDENT_M)  # a guard that returns the command as it is
            pos = np.arange(len(kc))
            while True:
                away = tot_n[i] * un + tot_e[i] * ue
                a = np.flatnonzero(~judged & ~(away >= need))
                if not len(a):
                    break
                f = a[_run_starts(i[a])]  # the first acting guard of each vehicle
                fi = i[f]
                tot_n[fi], tot_e[fi] = _no_closing(tot_n[fi], tot_e[fi], un[f], ue[f], away[f], need[f],
                                                   _at(v_max, fi))
                at = np.full(nv, len(kc))  # per vehicle: where its acting guard was (none: all judged)
                at[fi] = f
                judged |= pos <= at[i]
        radius = Q["ds"] + margin  # per pair (both may be uniform scalars)
        radius = radius if isinstance(radius, np.ndarray) else np.full(len(o), radius)
        # the guards apf.compute keeps: a non-avoider's guard goes before braking room
        kg = np.flatnonzero((ev | (cg & (closing_max <= 0.0))) & mixed[o])
        og = o[kg]
        s1 = kg[(np.bincount(og, minlength=nv)[og] == 1) & ev[kg]]
        if len(s1):  # one guard, a non-avoider's: where apf._guard returns the command as it is, skip it
            i = o[s1]
            dist = d_true[s1]
            un, ue = rel_n[s1] / dist, rel_e[s1] / dist
            cn, ce = tot_n[i], tot_e[i]
            need = nvn[s1] * un + nve[s1] * ue
            need = np.where(need > 0.0, need, 0.0)
            inside = dist <= radius[s1]
            wn, we = cn - nvn[s1], ce - nve[s1]
            as_is = (dist <= COINCIDENT_M) | np.where(inside, cn * un + ce * ue >= need, wn * un + we * ue >= 0.0)
            m = np.flatnonzero(~as_is & ~inside)  # closing from outside: as it is if it misses by radius_m anyway
            if len(m):  # apf._cpa_miss_m
                miss = (wn[m] * ue[m] - we[m] * un[m]) * dist[m] / hypot(wn[m], we[m])
                as_is[m] = np.abs(miss) >= radius[s1[m]]
            skip = np.zeros(nv, dtype=bool)
            skip[i[as_is]] = True
            kg = kg[~skip[og]]
        per_vehicle: dict[int, list[apf.Guard]] = {}
        for k in kg.tolist():
            it = apf.NeighborState(0, 0.0, 0.0, 0.0, float(nvn[k]), float(nve[k]), 0.0, 0.0)
            per_vehicle.setdefault(int(o[k]), []).append(
                (it, (float(rel_n[k]), float(rel_e[k])), float(d_true[k]),
                 None if cg[k] else float(radius[k]), int(side[k]) if has_side[k] and not cg[k] else 0,
                 float(closing_max[k]) if cg[k] else 0.0))
        for i, guards in per_vehicle.items():
            tot_n[i], tot_e[i] = apf.guard_all((float(tot_n[i]), float(tot_e[i])), guards, float(_at(v_max, i)))
    if caution_pair.any():
        ci = caution.nonzero()[0]
        tot_n[ci], tot_e[ci] = _limit(tot_n[ci], tot_e[ci], _at(A["stale_speed_m_s"], ci))
    accel = A["accel_limit_m_s2"]
    rate = (accel > 0.0) & ~np.isnan(last_t_s)
    if rate.any():
        dt = _pmax0(t_s - last_t_s)
        sn_, se_ = _limit(tot_n - last_cmd_n, tot_e - last_cmd_e, accel * dt)
        tot_n = np.where(rate, last_cmd_n + sn_, tot_n)
        tot_e = np.where(rate, last_cmd_e + se_, tot_e)

    # apf.vertical_speed towards the target (or, done, the last waypoint)
    goal_d = np.where(has_t, tgt_d, last_d)
    vd = A["altitude_gain_1_s"] * (goal_d - od)
    descent = A["descent_max_m_s"]
    vd = np.where(vd < descent, vd, descent)
    neg_climb = -A["climb_max_m_s"]
    vd = np.where(vd > neg_climb, vd, neg_climb)
    vd = np.where(has_t | (plan.count > 0), vd, 0.0)
    if len(po) < n_pairs:  # every pair again: the others none gated in, their memory as it was
        gin_c, gin = gin, np.zeros(n_pairs, dtype=bool)
        gin[po] = gin_c
        full = []
        for x, x_c in ((nb.has_side, has_side), (nb.side, side), (nb.side_since, since), (nb.gated_at, gated_at)):
            x = x.copy()
            x[po] = x_c
            full.append(x)
        has_side, side, since, gated_at = full
    gated_at = np.where(now_all - gated_at < hold_s_all, gated_at, -np.inf)
    return StepOut(tot_n, tot_e, vd, idx, ~has_t, t_s.astype(float), tot_n, tot_e, has_side, side, since,
                   gated_at, gin, caution)


# --------------------------------------------------------------------------------------
# The engine

_U53 = 1.0 / 9007199254740992.0
_K = {name: np.uint64(v) for name, v in (("gold", 0x9E3779B97F4A7C15), ("m1", 0xBF58476D1CE4E5B9),
                                          ("m2", 0x94D049BB133111EB), ("kind", 0xD1B54A32D192ED03),
                                          ("snd", 0xABA0B3A5F1B5A9C5), ("rcv", 0x8CB92BA72F3D8DD7))}


def _pair_key(seed_key: np.ndarray, sender: np.ndarray, receiver: np.ndarray) -> np.ndarray:
    """The part of fast._u's sum that one (run, sender, receiver) keeps for every beacon."""
    with np.errstate(over="ignore"):
        return seed_key + sender.astype(np.uint64) * _K["snd"] + receiver.astype(np.uint64) * _K["rcv"]


def _u(pair_key: np.ndarray, kind: int, seq: np.ndarray) -> np.ndarray:
    """fast._u elementwise (``pair_key`` from :func:`_pair_key`): uint64 arithmetic wraps modulo
    2**64 as the scalar masks, so the sum may be taken in any order."""
    with np.errstate(over="ignore"):
        x = pair_key + seq.astype(np.uint64) * _K["gold"] + (np.uint64(kind) * _K["kind"] + _K["gold"])
        x = (x ^ (x >> np.uint64(30))) * _K["m1"]
        x = (x ^ (x >> np.uint64(27))) * _K["m2"]
        x = x ^ (x >> np.uint64(31))
    return (x >> np.uint64(11)).astype(np.float64) * _U53


def _sqrt_controller(error: np.ndarray, p: float, accel: float) -> np.ndarray:
    linear = accel / (p * p)
    up = np.sqrt(np.maximum(2.0 * accel * (error - 0.5 * linear), 0.0))
    dn = -np.sqrt(np.maximum(2.0 * accel * (-error - 0.5 * linear), 0.0))
    return np.where(error > linear, up, np.where(error < -linear, dn, error * p))


def _prefill_templates(wanted: set[tuple[float, model.VehicleParams]]) -> None:
    """``fast._airborne_template`` of every (altitude, parameters) in ``wanted`` that it does not
    know yet, all at once: takeoff and settling are :func:`apfd.sim.model.step` in GUIDED
    without a setpoint (horizontally at rest; vertically the sqrt controller towards
    ``target_down_m``), the same operations elementwise, so the same bits. Few missing: the
    scalar loop itself (cheaper than a vector loop's fixed cost per step)."""
    by_params: dict[model.VehicleParams, list[float]] = defaultdict(list)
    for alt, p in wanted:
        if (alt, p) not in fast.TEMPLATES:
            by_params[p].append(alt)
    for p, alts in by_params.items():
        if len(alts) < _VECTOR_TEMPLATES_FROM:
            continue  # fast._airborne_template computes them as they come
        s0 = [fast.takeoff_state(a) for a in alts]
        if any(s.north_m or s.east_m or s.vn_m_s or s.ve_m_s or s.vd_m_s or s.down_m or not s.taking_off
               or s.guided_velocity or s.mode != Mode.GUIDED for s in s0):
            raise RuntimeError("takeoff_state is not a vehicle at rest on the ground taking off in GUIDED")
        n = len(alts)
        target = np.array([s.target_down_m for s in s0])
        down, vd = np.zeros(n), np.zeros(n)
        phase = np.array([s.phase_s for s in s0])
        taking = np.ones(n, dtype=bool)
        held = np.zeros(n, dtype=np.int64)
        odd = np.zeros(n, dtype=bool)  # a touchdown branch: left to the scalar loop
        dt, up, dn, acc_z = fast.DT_S, p.PILOT_SPEED_UP_M_S, p.WPNAV_SPEED_DN_M_S, p.WPNAV_ACCEL_Z_M_S2
        z = 1.0 - math.exp(-dt / p.vel_z_tc_s)
        for _ in range(fast.TAKEOFF_MAX_STEPS + fast.HOLD_STEPS):
            go = (taking | (held < fast.HOLD_STEPS)) & ~odd  # the scalar loop's steps
            if not go.any():
                break
            vd_t = _sqrt_controller(target - down, p.PSC_POSZ_P, acc_z)
            vd_t = np.where(vd_t < -up, -up, np.where(vd_t > dn, dn, vd_t))
            az = (vd_t - vd) * z / dt
            az = np.where(az > acc_z, acc_z, np.where(az < -acc_z, -acc_z, az))
            vd_n = vd + az * dt
            down_n = down + 0.5 * (vd + vd_n) * dt
            odd |= go & (down_n >= 0.0) & (vd_n >= 0.0)
            held += go & ~taking
            taking = np.where(go, taking & ~(target - down_n > -0.1), taking)
            down, vd, phase = np.where(go, down_n, down), np.where(go, vd_n, vd), np.where(go, phase + dt, phase)
        for i, (a, s) in enumerate(zip(alts, s0)):
            if not (odd[i] or taking[i]):
                fast.remember_template(a, p, dataclasses.replace(s, down_m=float(down[i]), vd_m_s=float(vd[i]),
                                                                 taking_off=False, phase_s=float(phase[i])))


_VECTOR_TEMPLATES_FROM = 48  # fewer missing than this: the scalar loop (measured: crossover ~32 at 35 m)


class _Fleet:
    """Every vehicle of every group as arrays (index = group * size + slot, scenario order)."""

    def __init__(self, scenarios: Sequence[Scenario], seeds: Sequence[int], cutoff: bool,
                 vparams: model.VehicleParams, max_time_s: float | Sequence[float | None] | None) -> None:
        check_params()
        self.size = size = max(len(s.vehicles) for s in scenarios)
        self.groups = g_n = len(scenarios)
        V = g_n * size
        self.vp = vparams
        self.specs: list = [None] * V
        vehicles: list[fast._Vehicle | None] = [None] * V
        self.limit_s = np.zeros(g_n)
        self.seed_key = np.zeros(g_n, dtype=np.uint64)
        self.loss = np.zeros(g_n)
        self.dup = np.zeros(g_n)
        self.reorder = np.zeros(g_n)
        self.delay_steps = np.zeros(g_n, dtype=np.int64)
        self.deliver_r2 = np.full(g_n, np.inf)
        self.cut_on = np.zeros(g_n, dtype=bool)
        self.faulty = np.zeros(g_n, dtype=bool)  # beacon loss, duplication or reordering drawn per delivery
        self.info = []
        _prefill_templates({(scen.start_altitude_for(spec), vparams) for scen in scenarios for spec in scen.vehicles})
        for g, (scen, seed) in enumerate(zip(scenarios, seeds)):
            f = scen.faults
            limit = max_time_s[g] if isinstance(max_time_s, (list, tuple)) else max_time_s
            self.limit_s[g] = limit or _default_limit_s(scen)
            self.seed_key[g] = np.uint64(fast._mix64(seed & fast._M64))
            group, cut_on, deliver_r = fast.setup(scen, seed, vparams, cutoff)
            for i, (spec, v) in enumerate(zip(scen.vehicles, group)):
                vehicles[g * size + i] = v
                self.specs[g * size + i] = spec
            self.cut_on[g] = cut_on
            self.deliver_r2[g] = deliver_r * deliver_r
            self.loss[g], self.dup[g], self.reorder[g] = f.beacon_loss, f.beacon_duplicate, f.beacon_reorder
            self.faulty[g] = f.beacon_loss > 0 or f.beacon_duplicate > 0 or f.beacon_reorder > 0
            self.delay_steps[g] = int(math.ceil(f.beacon_delay_s * fast.PHYSICS_HZ - 1e-9))
            self.info.append({"cutoff": cut_on, "delivery_radius_m": deliver_r, "limit_s": float(self.limit_s[g])})
        self.vehicles = vehicles
        cuts = [v.cutoff if v is not None else None for v in vehicles]
        self.cut_m = np.array([[getattr(c, a) if c is not None else 0.0 for a in ("base_m", "ttr_s", "margin_m",
                                                                                  "predict_s")]
                               for c in cuts]).reshape(V, 4)  # one row per vehicle: gathered by take
        self.cut_enabled = np.array([c is not None and c.enabled for c in cuts], dtype=bool)
        self.cut_closing = np.array([c is not None and c.closing for c in cuts], dtype=bool)
        present = np.array([v is not None for v in vehicles])
        self.present = present
        self.group = np.repeat(np.arange(g_n), size)
        self.slot = np.tile(np.arange(size), g_n)

        def col(fn, dtype=float, pad=0):
            return np.array([fn(v) if v is not None else pad for v in vehicles], dtype=dtype)

        self.id = col(lambda v: v.id, np.int64, -1)
        self.avoid = col(lambda v: v.avoid, bool, False)
        self.hover = col(lambda v: v.hover, bool, False)
        self.start_s = col(lambda v: v.start_s, float, math.inf)  # its daemon starts the mission then
        self.receiver = present & self.avoid & ~self.hover
        self.noncoop = (~(self.avoid & ~self.hover)).astype(np.int64)  # what a receiver learns from the beacon
        self.tel_phase = col(lambda v: v.tel_phase, np.int64)
        self.ctl_phase = col(lambda v: v.ctl_phase, np.int64)
        self.bcn_phase = col(lambda v: v.bcn_phase, np.int64)
        self.gps_n = col(lambda v: v.gps.north_m if v.gps is not None else 0.0)
        self.gps_e = col(lambda v: v.gps.east_m if v.gps is not None else 0.0)
        self.has_gps = col(lambda v: v.gps is not None, bool, False)
        # The vehicle model's state (the fields GUIDED and LAND use).
        for name in ("north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "sp_vn_m_s", "sp_ve_m_s",
                     "sp_vd_m_s", "sp_age_s", "target_down_m"):
            setattr(self, name, col(lambda v, n=name: getattr(v.state, n)))
        for name in ("guided_velocity", "landed", "armed"):
            setattr(self, name, col(lambda v, n=name: getattr(v.state, n), bool, True if name == "landed" else False))
        self.mode = col(lambda v: v.state.mode, np.int64, int(Mode.GUIDED))
        self.spc_n = np.zeros(V)  # the setpoint as model.step flies it (clipped to WPNAV_SPEED)
        self.spc_e = np.zeros(V)
        if any(v is not None and v.state.guided_velocity for v in vehicles):
            raise RuntimeError("the batch engine starts from a hover without a velocity setpoint")
        if any(v is not None and (v.state.taking_off or v.state.mode != Mode.GUIDED) for v in vehicles):
            raise RuntimeError("the batch engine starts from the fast engine's airborne GUIDED hover")
        self.alive = present.copy()
        self.landing = np.zeros(V, dtype=bool)
        self.t_landed = np.full(V, np.nan)
        # Telemetry (the daemon's OwnState) and the beacon contents.
        # One row per vehicle, columns OWN_ROWS: ``take(rows, axis=0)`` gathers whole rows at
        # once, several times faster than fancy-indexing columns of a (7, V) matrix.
        self.own_m = np.zeros((V, 7))
        self.own = {k: self.own_m[:, i] for i, k in enumerate(OWN_ROWS)}
        self.seq = np.zeros(V, dtype=np.int64)
        # Controller: parameters, mission, memory.
        pad = next(v.params for v in vehicles if v is not None)  # never ticks; keeps rows uniform
        self.P = Params.of([v.params if v is not None else pad for v in vehicles])
        w = max([len(v.plan.waypoints) for v in vehicles if v is not None] + [1])
        wp = np.zeros((3, V, w))
        for i, v in enumerate(vehicles):
            if v is not None:
                for k, t in enumerate(v.plan.waypoints):
                    wp[:, i, k] = (t.north_m, t.east_m, t.down_m)
        self.plan = Mission(wp[0], wp[1], wp[2], col(lambda v: len(v.plan.waypoints), np.int64),
                            col(lambda v: v.plan.arrival_radius_m))
        self.progress = np.zeros(V, dtype=np.int64)
        self.last_t = np.full(V, np.nan)
        self.last_cn = np.zeros(V)
        self.last_ce = np.zeros(V)
        # Per (receiver, sender slot): the neighbour table and the controller memory about it.
        # Columns are the group's senders in ascending id (the order of NeighborTable.snapshot).
        ids = self.id.reshape(g_n, size)
        order = np.argsort(np.where(ids < 0, np.iinfo(np.int64).max, ids), axis=1, kind="stable")
        self.col_vehicle = (order + (np.arange(g_n) * size)[:, None])  # (group, column) -> vehicle
        self.col_of = np.empty(V, dtype=np.int64)
        self.col_of[self.col_vehicle.ravel()] = np.tile(np.arange(size), g_n)
        self.col_sender = self.col_vehicle.take(self.group, axis=0).ravel()  # (receiver, column) -> sender
        # Per (sender, receiver slot), flat (sender * size + slot), for each kind of beacon fault
        # a run draws: the pairs, fast._u's key for them and the probability.
        pv = np.repeat(np.arange(V), size)
        pw = self.group.take(pv) * size + np.tile(np.arange(size), V)
        pair = present.take(pv) & present.take(pw) & (pv != pw)
        self.fault_draws = {}
        for kind, prob in (("loss", self.loss), ("dup", self.dup), ("reorder", self.reorder)):
            fp = np.flatnonzero(pair & (prob.take(self.group.take(pv)) > 0))
            gp = self.group.take(pv.take(fp))
            self.fault_draws[kind] = (fp, _pair_key(self.seed_key.take(gp), self.id.take(pv.take(fp)),
                                                    self.id.take(pw.take(fp))), prob.take(gp))
        shape = (V, size)
        self.held_seq = np.zeros(shape, dtype=np.int64)  # 0: no entry (sequence numbers start at 1)
        self.rx_s = np.zeros(shape)
        self.upd = np.zeros(shape, dtype=np.int64)  # update order, for least-recently-updated eviction
        self.entries = np.zeros(V, dtype=np.int64)
        self.has_side = np.zeros(shape, dtype=bool)
        self.side = np.zeros(shape, dtype=np.int8)
        self.side_since = np.zeros(shape)
        self.gated_at = np.full(shape, -np.inf)
        self.mem_any = np.zeros(V, dtype=bool)  # the vehicle's memory holds anything (a row of the two above)
        # Beacons sent, by sender and sequence number (a ring long enough for any held entry).
        delay_max = max(float(d) for d in self.delay_steps) / fast.PHYSICS_HZ + fast.REORDER_DELAY_S[1]
        self.ring = int(2 ** math.ceil(math.log2((fast.NEIGHBOR_TIMEOUT_S + delay_max + 1.0) * fast.BEACON_HZ + 4)))
        # Row sender * ring + seq % ring: the sender's own_m row (OWN_ROWS; vd unused) when it sent
        self.bcn = np.zeros((V * self.ring, 7))


def _default_limit_s(scen: Scenario) -> float:
    """fast.run's time limit when it is given none."""
    return scen.max_time_s or 3.0 * fast.estimate_time_s(scen)


#: A run's time limit from another run's end (see run_many's ``limit_from``): that run's index,
#: and the limit from its touchdown times by vehicle id (None: did not land); None: the default.
LimitRule = tuple[int, Callable[[dict[int, float | None]], float | None]]


def run(scenario: Scenario, seed: int = 0, *, progress: Callable[[str], None] | None = None,
        max_time_s: float | None = None, cutoff: bool = True,
        vehicle_params: model.VehicleParams = model.DEFAULT_PARAMS) -> RunResult:
    """Fly ``scenario`` as :func:`apfd.sim.fast.run` does, vectorised (same arguments)."""
    return run_many([scenario], [seed], progress=progress, max_time_s=max_time_s, cutoff=cutoff,
                    vehicle_params=vehicle_params, hand_off=False)[0]


def run_many(scenarios: Sequence[Scenario], seeds: Sequence[int], *, progress: Callable[[str], None] | None = None,
             max_time_s: float | Sequence[float | None] | None = None, cutoff: bool = True,
             vehicle_params: model.VehicleParams = model.DEFAULT_PARAMS,
             hand_off: bool = True, limit_from: Sequence[LimitRule | None] | None = None) -> list[RunResult]:
    """Fly independent runs at once (one group each); each result is what
    :func:`apfd.sim.fast.run` gives for that scenario and seed (``max_time_s``: one for all,
    or one per run). ``wall_time_s`` of each is the whole batch's wall time divided by the
    number of runs. The Monte Carlo's drop-in for ``[fast.run(s, seed) for ...]``.

    Runs are batched by width (2, 4, 8, ... vehicles: a run of 3 rides in a group of 4).
    ``hand_off``: a batch costs a fixed number of numpy calls per step however few runs are
    in it, so the runs of a width with fewer than ``MIN_BATCH_RUNS`` runs are flown on the fast
    engine instead (``info["flown_by"] = "fast"``), and once at most ``HAND_OFF_VEHICLES``
    vehicles are left flying in a batch (its last stragglers, and deadlocks flying to their time
    limit), the fast engine goes on with their runs from the batch's state (``"batch, then
    fast"``, ``info["handed_over_s"]``). Either gives the same tracks bit for bit.

    ``limit_from``: per run, None or ``(i, rule)``: the run's time limit is ``rule(landed)`` of
    run ``i``'s touchdown times, known when run ``i`` ends; until then it has none. So a run
    and the one its limit comes from (the Monte Carlo's presets and their reference) fly in
    one batch. Run ``i`` must be as wide and have no rule itself, and the rule's limit must not
    fall before run ``i``'s end (the Monte Carlo's is a multiple of its times; were it earlier
    than the run has flown, the run is flown again on the fast engine)."""
    if len(scenarios) != len(seeds):
        raise ValueError("one seed per scenario")
    rules = list(limit_from) if limit_from is not None else [None] * len(scenarios)
    if len(rules) != len(scenarios):
        raise ValueError("one limit_from per scenario")
    check_params()
    _keep_freed_memory()
    if isinstance(max_time_s, (list, tuple)):
        if len(max_time_s) != len(scenarios):
            raise ValueError("one max_time_s per scenario")
        max_time_s = list(max_time_s)
    if not scenarios:
        return []
    limits = max_time_s if isinstance(max_time_s, list) else [max_time_s] * len(scenarios)
    for j, r in enumerate(rules):
        if r is not None:
            i = r[0]
            if not 0 <= i < len(scenarios) or rules[i] is not None or limits[j] is not None:
                raise ValueError(f"limit_from[{j}]: run {i} must exist and have no rule, and run {j} no max_time_s")
            if _width(scenarios[i]) != _width(scenarios[j]):
                raise ValueError(f"limit_from[{j}]: run {i} is not as wide as run {j}")
    # Runs of about one size together (a group is as wide as the largest run in the batch):
    # widths 2, 4, 8, ... so that rare sizes still fill a batch, at most half of it padding.
    by_size: dict[int, list[int]] = defaultdict(list)
    for i, s in enumerate(scenarios):
        by_size[_width(s)].append(i)
    out: list[RunResult | None] = [None] * len(scenarios)
    with np.errstate(all="ignore"):  # masked-out lanes divide by zero; np.where drops them
        for idx in by_size.values():
            if hand_off and len(idx) < MIN_BATCH_RUNS:  # too few to pay for a batch's fixed cost
                for i in sorted(idx, key=lambda i: rules[i] is not None):  # the runs limits come from first
                    r = rules[i]
                    res = fast.run(scenarios[i], seeds[i], cutoff=cutoff, vehicle_params=vehicle_params,
                                   max_time_s=limits[i] if r is None else r[1](_landed(out[r[0]])))
                    res.info["flown_by"] = "fast"
                    out[i] = res
                continue
            local = {i: n for n, i in enumerate(idx)}
            part = _run_many([scenarios[i] for i in idx], [seeds[i] for i in idx], progress,
                             [limits[i] if rules[i] is None else math.inf for i in idx], cutoff, vehicle_params,
                             hand_off, [None if rules[i] is None else (local[rules[i][0]], rules[i][1]) for i in idx])
            for i, r in zip(idx, part):
                out[i] = r
    return out


@functools.cache
def _keep_freed_memory() -> None:
    """Let glibc's malloc keep freed memory for reuse (this process, from now on).

    A step allocates and frees a few MB of numpy temporaries; by default glibc hands the top
    of the heap back to the kernel whenever 128 kB of it are free, and maps arrays above a
    threshold afresh, so the next step page-faults that memory in again: 2.75 million minor
    faults and 4.5-5 s of system time in the 256-vehicle circle's 27 s (measured). Keeping
    up to 128 MB (arrays under 32 MB from the heap) cuts that to 0.3 s. Elsewhere (no
    glibc) nothing changes."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    mallopt(-3, 32 << 20)  # M_MMAP_THRESHOLD
    mallopt(-1, 128 << 20)  # M_TRIM_THRESHOLD


def _width(s: Scenario) -> int:
    """A run's group width: 2, then SMALL_WIDTH, then powers of two (a run of 3 rides in a
    group of SMALL_WIDTH): a batch's fixed cost per step is paid once for all the few runs
    of three to eight vehicles (a Monte Carlo's), not once per width."""
    n = len(s.vehicles)
    return 2 if n <= 2 else max(SMALL_WIDTH, 1 << (n - 1).bit_length())


SMALL_WIDTH = 8


def _landed(res: RunResult) -> dict[int, float | None]:
    return {vid: tr.t_landed_s for vid, tr in res.tracks.items()}


#: A track sample's fields (Track's arrays) and their types, as :func:`_run_many` records them.
_TRACK_FIELDS = (("t_s", np.float64), ("north_m", np.float64), ("east_m", np.float64), ("down_m", np.float64),
                 ("vn_m_s", np.float64), ("ve_m_s", np.float64), ("vd_m_s", np.float64), ("airborne", np.int8),
                 ("wp_reached", np.intc))
MIN_BATCH_RUNS = 16  # fewer runs of one size than this: the fast engine flies them (same tracks)
# A batch's step costs about 0.5 ms however few vehicles it carries, the fast engine's about
# 7 us per vehicle (measured, two-vehicle encounters): with this many vehicles left in the
# batch's runs, the fast engine goes on with them from where they are.
HAND_OFF_VEHICLES = 64
HAND_OFF_AFTER_S = 30.0  # not before the batch has flown this long (short batches end by themselves)


def _in_flight(pending: dict[int, list[tuple[np.ndarray, bool]]], F: _Fleet, groups: np.ndarray
               ) -> dict[int, np.ndarray]:
    """The deliveries still due to the vehicles of ``groups`` (a mask of runs): per run, one
    array of rows (due step, receiver, sender column, sequence number, creation order)."""
    parts = [np.vstack((np.full(E.shape[1], d), E)) for d, items in pending.items() for E, _ in items]
    if not parts:
        return {}
    D = np.concatenate(parts, axis=1)
    g = F.group.take(D[1])
    keep = groups.take(g)
    D, g = D.compress(keep, axis=1), g.compress(keep)
    return {int(h): D.compress(g == h, axis=1).T for h in np.unique(g)}


def _handed_over(F: _Fleet, scen: Scenario, g: int, due: np.ndarray | None
                 ) -> tuple[list[fast._Vehicle], fast.Pending]:
    """Run ``g``'s vehicles as fast.fly needs them where the batch handed the run over (its
    state stays as it was then): the fast engine's own vehicles (``fast.setup``'s, kept in
    ``F``) given the batch's state, and the deliveries ``due`` (from :func:`_in_flight`) as
    their beacons in flight.

    The vehicle model's state takes every field GUIDED and LAND read or write (the batch
    flies only those); RTL's clock (``phase_s``) stays at the hover's: neither reads it."""
    size = F.size
    first = g * size
    vehicles = F.vehicles[first:first + len(scen.vehicles)]
    by_index = {first + i: v for i, v in enumerate(vehicles)}
    first_send = [-int(fast.WARMUP_S * fast.PHYSICS_HZ)] * len(vehicles)
    for i, v in enumerate(vehicles):  # each sends once per beacon period from the warm-up on
        first_send[i] += (v.bcn_phase - first_send[i]) % fast.BCN_STEPS

    def beacon(sender: int, seq: int) -> fast.SimBeacon:
        v = by_index[sender]
        n, e, d, vn, ve, vd, speed = F.bcn[sender * F.ring + seq % F.ring].tolist()
        t = (first_send[sender - first] + (seq - 1) * fast.BCN_STEPS) / fast.PHYSICS_HZ
        return fast.SimBeacon(v.id, v.epoch, seq, v.timestamp_us(t), n, e, d, vn, ve, vd, speed)

    for x, v in by_index.items():
        v.state = dataclasses.replace(
            v.state, **{f: float(getattr(F, f)[x]) for f in ("north_m", "east_m", "down_m", "vn_m_s", "ve_m_s",
                                                            "vd_m_s", "sp_vn_m_s", "sp_ve_m_s", "sp_vd_m_s",
                                                            "sp_age_s", "target_down_m")},
            **{f: bool(getattr(F, f)[x]) for f in ("guided_velocity", "landed", "armed")}, mode=Mode(int(F.mode[x])))
        row = F.own_m[x].tolist()
        v.own, v.own_speed = OwnState(*row[:6]), row[6]
        v.seq, v.alive, v.landing = int(F.seq[x]), bool(F.alive[x]), bool(F.landing[x])
        v.progress = Progress(int(F.progress[x]))
        senders = F.col_sender[x * size:(x + 1) * size]
        sid = F.id.take(senders).tolist()
        cols = np.flatnonzero(F.has_side[x]).tolist()
        gated = np.flatnonzero(F.gated_at[x] > -np.inf).tolist()
        last_t = float(F.last_t[x])
        v.memory = ControllerMemory(
            None if math.isnan(last_t) else last_t, (float(F.last_cn[x]), float(F.last_ce[x])),
            tuple(sorted((sid[c], int(F.side[x, c]), float(F.side_since[x, c])) for c in cols)),
            tuple(sorted((sid[c], float(F.gated_at[x, c])) for c in gated)))
        table = NeighborTable(v.id, timeout_s=fast.NEIGHBOR_TIMEOUT_S, max_senders=fast.MAX_NEIGHBORS)
        held = np.flatnonzero(F.held_seq[x])
        for c in held[np.argsort(F.upd[x, held], kind="stable")].tolist():  # least recently updated first
            table.offer(beacon(int(senders[c]), int(F.held_seq[x, c])), float(F.rx_s[x, c]))
        v.table = table
    pending: fast.Pending = defaultdict(list)
    if due is not None:
        for d, r, col, seq, _ in due[np.argsort(due[:, 4], kind="stable")].tolist():  # in the order sent
            pending[d].append((by_index[r], beacon(int(F.col_sender[r * size + col]), seq)))
    return vehicles, pending


def _run_many(scenarios, seeds, progress, max_time_s, cutoff, vehicle_params, hand_off=False,
              rules: Sequence[LimitRule | None] | None = None) -> list[RunResult]:
    wall0 = time.perf_counter()
    F = _Fleet(scenarios, seeds, cutoff, vehicle_params, max_time_s)
    vp = vehicle_params
    DT = fast.DT_S
    V, size, G = len(F.id), F.size, F.groups
    timeout = fast.NEIGHBOR_TIMEOUT_S
    max_senders = fast.MAX_NEIGHBORS
    can_fill = size - 1 > max_senders  # a neighbour table can fill up (else every offer is accepted or stale)
    counters = [defaultdict(int) for _ in range(G)]
    cnt = {k: np.zeros(G, dtype=np.int64) for k in fast.RUN_COUNTERS}
    cnt_v = {k: np.zeros(V, dtype=np.int64) for k in ("beacons_sent", "deliveries", "ticks", "neighbors_passed",
                                                       "neighbors_cut")}  # per vehicle, summed per run at the end
    handed = np.zeros(G, dtype=bool)  # runs the fast engine flies again from the start
    handed_at = np.full(G, -1)  # the step from which the fast engine goes on with a run (see run_many)
    due: dict[int, np.ndarray] = {}  # by run handed over: its deliveries in flight (_in_flight)
    ctl_ok = np.zeros(V, dtype=bool)  # may tick (see the loop)
    rules = rules or [None] * G
    waiting: dict[int, list[tuple[int, Callable]]] = defaultdict(list)  # run -> the runs whose limit it gives
    for g, r in enumerate(rules):
        if r is not None:
            waiting[r[0]].append((g, r[1]))

    def set_limit(g: int, limit: float | None) -> float:
        F.limit_s[g] = limit = limit or _default_limit_s(scenarios[g])
        F.info[g]["limit_s"] = float(limit)
        return limit

    def landed(h: int) -> dict[int, float | None]:
        vs = range(h * size, h * size + len(scenarios[h].vehicles))
        return {int(F.id[v]): None if math.isnan(F.t_landed[v]) else float(F.t_landed[v]) for v in vs}
    flying = F.present & ~F.hover
    remaining = np.bincount(F.group[flying], minlength=G)
    running = np.ones(G, dtype=bool)  # the group's loop still runs
    end_t = np.zeros(G)
    # (time, vehicle indices, their fields of TRACK_FIELDS from north_m on), in time order: the
    # 10 Hz samples and the touchdown samples as they happen
    samples: list[tuple[float, np.ndarray, list[np.ndarray | None]]] = []
    pending: dict[int, list[tuple[np.ndarray, bool]]] = defaultdict(list)  # due step -> (send's E, twice)
    ctr = 0  # creation order of deliveries (the scalar engine's offer order within a step)
    # model constants, through math as model.step computes them
    gain = (1.0 - math.exp(-DT / vp.vel_tc_s)) / DT
    z_gain = 1.0 - math.exp(-DT / vp.vel_z_tc_s)
    land_high = vp.LAND_SPEED_HIGH_M_S if vp.LAND_SPEED_HIGH_M_S > 0.0 else vp.WPNAV_SPEED_DN_M_S

    def telemetry(sel: np.ndarray) -> None:
        n, e, vn, ve = F.north_m.take(sel), F.east_m.take(sel), F.vn_m_s.take(sel), F.ve_m_s.take(sel)
        gps = F.has_gps.take(sel)
        # whole rows of own_m (OWN_ROWS) at once
        F.own_m[sel] = np.stack((np.where(gps, n + F.gps_n.take(sel), n), np.where(gps, e + F.gps_e.take(sel), e),
                                 F.down_m.take(sel), vn, ve, F.vd_m_s.take(sel), hypot(vn, ve)), axis=1)

    # Beacon faults (fast._u) depend only on the run, the sender, the receiver and the
    # sequence number: drawn for every faulty pair's next beacon once per beacon period (each
    # vehicle sends once in it), not per step. Per pair: lost, duplicated, and the extra delay
    # of each copy when reordered (0: not).
    drawn_lost = np.zeros(V * size, dtype=bool)
    drawn_dup = np.zeros(V * size, dtype=bool)
    drawn_extra = np.zeros((2, V * size), dtype=np.int64)

    def draw_faults() -> None:
        for kind, (fp, key, prob) in F.fault_draws.items():
            if not len(fp):
                continue
            seq = F.seq.take(fp // size) + 1
            if kind == "loss":
                drawn_lost[fp] = _u(key, 1, seq) < prob
            elif kind == "dup":
                drawn_dup[fp] = _u(key, 2, seq) < prob
            else:
                lo, hi = fast.REORDER_DELAY_S
                for c in (0, 1):
                    hit = _u(key, 3 + c, seq) < prob
                    extra = np.ceil((lo + (hi - lo) * _u(key, 5 + c, seq)) * fast.PHYSICS_HZ - 1e-9).astype(np.int64)
                    drawn_extra[c, fp] = np.where(hit, extra, 0)

    def send(senders: np.ndarray, k: int) -> None:
        nonlocal ctr
        seq_s = F.seq.take(senders) + 1
        F.seq[senders] = seq_s
        F.bcn[senders * F.ring + seq_s % F.ring] = F.own_m.take(senders, axis=0)
        g = F.group.take(senders)
        cnt_v["beacons_sent"][senders] += 1
        # every (sender, receiver slot) of the same group, in the scalar engine's order: one row
        # of the group's vehicles per sender (row gathers; the receiver is g * size + slot)
        ok = (F.receiver & F.alive).reshape(G, size).take(g, axis=0)
        ok[np.arange(len(senders)), F.slot.take(senders)] = False  # not to itself
        cut = F.cut_on.take(g)
        if cut.any():
            dn = F.north_m.reshape(G, size).take(g, axis=0) - F.north_m.take(senders)[:, None]
            de = F.east_m.reshape(G, size).take(g, axis=0) - F.east_m.take(senders)[:, None]
            ok &= ~(cut[:, None] & (dn * dn + de * de > F.deliver_r2.take(g)[:, None]))
        f = ok.ravel().nonzero()[0]  # row-major: by sender, then receiver
        if not len(f):
            return
        i_s = f // size
        s, gg = senders.take(i_s), g.take(i_s)
        j = f - i_s * size
        r = gg * size + j
        pair = s * size + j
        seq = seq_s.take(i_s)
        delay = F.delay_steps.take(gg)
        if not F.faulty.take(gg).any() and delay.min() == delay.max():  # nothing drawn, one due step
            order = ctr + np.arange(len(s))
            ctr += len(s)
            pending[k + int(delay[0])].append((np.stack((r, F.col_of.take(s), seq, order)), False))
            return
        lost = drawn_lost.take(pair)
        if lost.any():  # the deliveries' fields as one array: one compress (and take below), not six
            np.add.at(cnt["lost"], gg[lost], 1)
            s, r, gg, seq, pair, delay = np.stack((s, r, gg, seq, pair, delay)).compress(~lost, axis=1)
        c = np.zeros(len(s), dtype=np.int64)  # copy c of each delivery; order: sender, receiver, copy
        dupe = drawn_dup.take(pair)
        twice = bool(dupe.any())
        if twice:
            copies = 1 + dupe
            np.add.at(cnt["duplicated"], gg[dupe], 1)
            rep = np.repeat(np.arange(len(s)), copies)
            c = np.arange(len(rep)) - np.repeat(np.cumsum(copies) - copies, copies)
            s, r, gg, seq, pair, delay = np.stack((s, r, gg, seq, pair, delay)).take(rep, axis=1)
        extra = drawn_extra.ravel().take(c * (V * size) + pair)
        hit = extra > 0
        if hit.any():
            np.add.at(cnt["reordered"], gg[hit], 1)
            twice = True
        due = k + delay + extra
        if not len(due):
            return
        # per delivery: receiver, sender column, sequence number, creation order (one array)
        E = np.stack((r, F.col_of.take(s), seq, ctr + np.arange(len(s))))
        ctr += len(s)
        # deliver() may skip its sort where no (receiver, sender) can be offered twice in a step:
        # one send per sender and step, so only duplicates and reordering make that possible
        if due.min() == due.max():  # no delay or reordering in this batch: one due step
            pending[int(due[0])].append((E, twice))
            return
        by = np.argsort(due, kind="stable")  # per due step, in send order (as due == d selects)
        ds = due.take(by)
        at = np.flatnonzero(np.r_[True, ds[1:] != ds[:-1]])
        E = E.take(by, axis=1)
        for a, b, d in zip(at.tolist(), at[1:].tolist() + [len(ds)], ds.take(at).tolist()):
            pending[d].append((E[:, a:b], twice))

    def deliver(k: int, t: float, live: np.ndarray) -> None:
        items = pending.pop(k, None)
        if not items:
            return
        E = items[0][0] if len(items) == 1 else np.concatenate([x[0] for x in items], axis=1)
        twice = any(x[1] for x in items)
        ok = live.take(E[0])
        if not ok.all():
            E = E.compress(ok, axis=1)
        r, col, seq, order = E
        if not len(r):
            return
        cnt_v["deliveries"] += np.bincount(r, minlength=V)
        # The common case: per (receiver, sender) the highest sequence number offered wins.
        flat = r * size + col
        if twice:
            srt = np.lexsort((order, -seq, flat))  # per entry: highest seq first, then earliest offer
            flat_s = flat[srt]
            first = np.ones(len(flat_s), dtype=bool)
            first[1:] = flat_s[1:] != flat_s[:-1]
            best = srt[first]
            bflat, bseq, border, br = flat[best], seq[best], order[best], r[best]
        else:  # every (receiver, sender) offered once
            bflat, bseq, border, br = flat, seq, order, r
        held = F.held_seq.ravel()
        h = held.take(bflat)
        if not can_fill:  # every newer beacon is taken (the entry counts matter only where a table can fill)
            acc = (bseq > h).nonzero()[0]
            bf = bflat.take(acc)
            held[bf] = bseq.take(acc)
            F.rx_s.ravel()[bf] = t
            return
        new = h == 0
        refuse = np.zeros(len(br), dtype=bool)
        need = np.bincount(br[new], minlength=V)
        full = (F.entries + need) > max_senders
        if full.any():
            # A table that is full and holds no timed-out entry refuses every sender it does not
            # hold, in any order (updates only refresh entries: nothing can be evicted during this
            # step), and takes its held senders' newer beacons as the common case does.
            cand = np.flatnonzero(full & (F.entries >= max_senders))
            if len(cand):
                stale = ((F.held_seq[cand] > 0) & (F.rx_s[cand] < t - timeout)).any(axis=1)
                sat = np.zeros(V, dtype=bool)
                sat[cand[~stale]] = True
                refused = sat[r] & (held[flat] == 0)  # every such offer counts (NeighborTable.offer)
                if refused.any():
                    for gi, n in zip(*np.unique(F.group[r[refused]], return_counts=True)):
                        counters[int(gi)]["table_table_full"] += int(n)
                refuse = sat[br] & new
                full &= ~sat
        slow = full[br]
        acc = ~slow & ~refuse & (bseq > h)
        held[bflat[acc]] = bseq[acc]
        F.rx_s.ravel()[bflat[acc]] = t
        F.upd.ravel()[bflat[acc]] = k * (1 << 40) + border[acc]  # least recently updated: for eviction
        F.entries += np.bincount(br[acc & new], minlength=V)
        if slow.any():  # a receiver whose table may fill up: NeighborTable.offer, one by one
            sl = full[r]
            idx = np.flatnonzero(sl)
            idx = idx[np.argsort(order[idx], kind="stable")]
            rx, upd = F.rx_s.ravel(), F.upd.ravel()
            for i in idx:
                ri, f_, sq = int(r[i]), int(flat[i]), int(seq[i])
                if held[f_] == 0:
                    if F.entries[ri] >= max_senders:
                        row = slice(ri * size, ri * size + size)
                        occupied = np.flatnonzero(held[row] > 0)
                        lru = ri * size + occupied[np.argmin(upd[row][occupied])]
                        if rx[lru] < t - timeout:
                            held[lru] = 0
                            counters[F.group[ri]]["table_evicted"] += 1
                        else:
                            counters[F.group[ri]]["table_table_full"] += 1
                            continue
                    else:
                        F.entries[ri] += 1
                elif sq <= held[f_]:
                    continue
                held[f_] = sq
                rx[f_] = t
                upd[f_] = k * (1 << 40) + int(order[i])

    def control(tick: np.ndarray, t: float) -> None:
        nt = len(tick)
        pairs_o = np.zeros(0, dtype=np.int64)
        pflat = np.zeros(0, dtype=np.int64)
        av = F.avoid[tick]
        if av.any():
            rows = tick[av]
            # Per (vehicle, sender column) as one flat index: 1-D nonzero and take are several
            # times faster than their 2-D and fancy-index counterparts at these sizes.
            held_r = F.held_seq.take(rows, axis=0).ravel()
            f = (held_r > 0).nonzero()[0]  # row-major: by vehicle, then sender id
            ri = f // size
            cj = f - ri * size
            veh = rows.take(ri)
            flat = veh * size + cj
            seq_h = held_r.take(f)
            rx = F.rx_s.ravel().take(flat)
            expired = rx < t - timeout
            if expired.any():  # NeighborTable's expiry at the receiver's tick
                F.held_seq.ravel()[flat[expired]] = 0
                if can_fill:
                    F.entries -= np.bincount(veh[expired], minlength=V)
                live_ = ~expired
                ri, cj, veh, flat, seq_h, rx = (x.compress(live_) for x in (ri, cj, veh, flat, seq_h, rx))
            owner = av.nonzero()[0].take(ri)
            snd = F.col_sender.take(flat)
            B = F.bcn.take(snd * F.ring + seq_h % F.ring, axis=0)  # one row per pair: OWN_ROWS
            keep = None
            en_r = F.cut_enabled.take(rows)
            if len(flat) and en_r.any():
                # the cutoff's parameters per receiver; one scalar each where the ticking vehicles
                # share them (a swarm, or the Monte Carlo's runs of one model)
                cut_r = F.cut_m.take(rows, axis=0)
                cl_r = F.cut_closing.take(rows)
                if en_r.all() and (cut_r == cut_r[0]).all() and (cl_r == cl_r[0]).all():
                    base, ttr, margin, pred = cut_r[0]
                    closing, cut_enabled = cl_r[0], en_r[0]
                else:
                    base, ttr, margin, pred = (cut_r[:, c].take(ri) for c in range(4))
                    closing, cut_enabled = cl_r.take(ri), en_r.take(ri)
                O = F.own_m.take(veh, axis=0)
                s_own = O[:, 6]
                bsp = B[:, 6]
                dn = B[:, 0] - O[:, 0]
                de = B[:, 1] - O[:, 1]
                d2 = dn * dn + de * de

                def reach2(rel, m=None):  # fast._Cutoff.reach_m squared, elementwise; rises with rel
                    b_sp, s_o, cl, bs, tt, mg, pr = (x if m is None else _at(x, m)
                                                     for x in (bsp, s_own, closing, base, ttr, margin, pred))
                    if isinstance(cl, np.ndarray):
                        rr = np.where(cl & (rel > b_sp), rel, b_sp)
                        rr = np.where(cl & (s_o > rr), s_o, rr)
                    elif cl:
                        rr = np.where(rel > b_sp, rel, b_sp)
                        rr = np.where(s_o > rr, s_o, rr)
                    else:
                        rr = b_sp
                    reach = tt * rr
                    reach = np.where(reach < bs, bs, reach)
                    reach = reach + (mg + pr * b_sp)
                    return reach * reach

                # |v_j - v_own| is math.hypot's: sqrt(x*x + y*y) is within a few ulps of it, which
                # moves the reach (monotone in it, at most proportionally) by far less than 1e-9
                # of itself; only where d2 is that close to the bound is the exact norm needed.
                rvn, rve = B[:, 3] - O[:, 3], B[:, 4] - O[:, 4]
                r2 = reach2(np.sqrt(rvn * rvn + rve * rve))
                is_far = d2 >= r2
                maybe = (np.abs(d2 - r2) <= 1e-8 * r2).nonzero()[0]
                if len(maybe):
                    is_far[maybe] = d2[maybe] >= reach2(hypot(rvn[maybe], rve[maybe]), maybe)
                keep = ~(cut_enabled & is_far)
                if F.mem_any.take(rows).any():  # a pair the receiver's memory holds is kept
                    keep |= F.has_side.ravel().take(flat) | (F.gated_at.ravel().take(flat) > -np.inf)
            n_cut = 0 if keep is None else len(keep) - int(np.count_nonzero(keep))
            if n_cut:
                held_n = np.bincount(ri, minlength=len(rows))  # per ticking row (rows are distinct)
                pairs_o, pflat, snd, ri, rx = (x.compress(keep) for x in (owner, flat, snd, ri, rx))
                B = B.compress(keep, axis=0)
            else:
                pairs_o, pflat = owner, flat
            nb = Pairs(pairs_o, F.id.take(snd), B[:, 0], B[:, 1], B[:, 2], B[:, 3], B[:, 4], _pmax0(t - rx),
                       F.noncoop.take(snd), F.has_side.ravel().take(pflat),
                       F.side.ravel().take(pflat), F.side_since.ravel().take(pflat),
                       F.gated_at.ravel().take(pflat), B[:, 6])
            passed_n = np.bincount(ri, minlength=len(rows))
            cnt_v["neighbors_passed"][rows] += passed_n
            if n_cut:
                cnt_v["neighbors_cut"][rows] += held_n - passed_n
        else:
            nb = Pairs(*([np.zeros(0, dtype=np.int64)] * 2 + [np.zeros(0)] * 6 + [np.zeros(0, dtype=np.int64)]
                         + [np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int8), np.zeros(0), np.zeros(0)]))
        O = F.own_m.take(tick, axis=0)
        plan = F.plan
        out = step_batch(np.full(nt, t), Own(O[:, 0], O[:, 1], O[:, 2], O[:, 3], O[:, 4]),
                         F.id.take(tick), F.progress.take(tick),
                         Mission(plan.north_m.take(tick, axis=0), plan.east_m.take(tick, axis=0),
                                 plan.down_m.take(tick, axis=0), plan.count.take(tick), plan.arrival_radius_m.take(tick)),
                         F.P.take(tick), F.last_t.take(tick), F.last_cn.take(tick), F.last_ce.take(tick), nb)
        cnt_v["ticks"][tick] += 1
        # the new memory: rows of the ticking vehicles are replaced by what the tick kept
        F.has_side[tick] = False
        F.gated_at[tick] = -np.inf
        F.mem_any[tick] = False
        if len(pflat):
            F.has_side.ravel()[pflat] = out.has_side
            F.side.ravel()[pflat] = out.side
            F.side_since.ravel()[pflat] = out.side_since
            F.gated_at.ravel()[pflat] = out.gated_at
            F.mem_any[pflat[out.has_side | (out.gated_at > -np.inf)] // size] = True
        F.progress[tick] = out.progress
        F.last_t[tick], F.last_cn[tick], F.last_ce[tick] = out.last_t_s, out.last_cmd_n, out.last_cmd_e
        # model.set_velocity_setpoint (GUIDED: every ticking vehicle is)
        finite = np.isfinite(out.cmd_n) & np.isfinite(out.cmd_e) & np.isfinite(out.cmd_d)
        if finite.all():
            sp, cn, ce, cd = tick, out.cmd_n, out.cmd_e, out.cmd_d
        else:
            sp, cn, ce, cd = tick[finite], out.cmd_n[finite], out.cmd_e[finite], out.cmd_d[finite]
        F.sp_vn_m_s[sp], F.sp_ve_m_s[sp], F.sp_vd_m_s[sp] = cn, ce, cd
        over, speed = _hypot_above(cn, ce, vp.WPNAV_SPEED_M_S)  # model.step's clip (its `> vmax`)
        F.spc_n[sp] = np.where(over, cn * vp.WPNAV_SPEED_M_S / speed, cn)
        F.spc_e[sp] = np.where(over, ce * vp.WPNAV_SPEED_M_S / speed, ce)
        F.sp_age_s[sp] = 0.0
        F.guided_velocity[sp] = ~F.landed[sp]
        if not out.mission_done.any():
            return
        # mission done: LAND (model.set_mode)
        done = tick[out.mission_done]
        F.mode[done] = int(Mode.LAND)
        F.guided_velocity[done] = False
        F.sp_age_s[done] = np.inf
        F.target_down_m[done] = F.down_m[done]
        F.landing[done] = True
        ctl_ok[done] = False

    def physics(moving: np.ndarray) -> np.ndarray:
        """model.step for the vehicles where ``moving`` (a mask; airborne, GUIDED or LAND);
        returns those that touched down in LAND (disarmed). While most vehicles move, computed
        over every vehicle and written where they move (cheaper than gathering a subset);
        once most have landed or their runs ended, over the gathered movers only."""
        n_moving = int(np.count_nonzero(moving))
        if n_moving * 2 >= len(moving):
            idx = None
            sel = moving

            def get(a):
                return a

            def put(a, v):
                np.copyto(a, v, where=moving)
        else:
            idx = np.flatnonzero(moving)
            sel = np.ones(n_moving, dtype=bool)

            def get(a):
                return a[idx]

            def put(a, v):
                a[idx] = v
        down = get(F.down_m)
        vn0, ve0, vd0 = get(F.vn_m_s), get(F.ve_m_s), get(F.vd_m_s)
        sp_age = get(F.sp_age_s) + DT
        mode = get(F.mode)
        land = mode == int(Mode.LAND)
        gv = (mode == int(Mode.GUIDED)) & get(F.guided_velocity)
        fly = gv & (sp_age <= vp.GUID_TIMEOUT)
        dropped = gv & ~fly
        # the setpoint clipped to WPNAV_SPEED (computed when it was set: the same every step)
        tn = np.where(fly, get(F.spc_n), 0.0)
        te = np.where(fly, get(F.spc_e), 0.0)
        target_down = np.where(gv | land, down, get(F.target_down_m))  # gv: fly | dropped
        vd_t = np.where(land, np.where(-down > vp.LAND_ALT_LOW_M, land_high, vp.LAND_SPEED_M_S), get(F.sp_vd_m_s))
        speed_dn = np.where(land, np.maximum(vp.WPNAV_SPEED_DN_M_S, vd_t), vp.WPNAV_SPEED_DN_M_S)
        accel_h = vp.WPNAV_ACCEL_M_S2
        an = (tn - vn0) * gain
        ae = (te - ve0) * gain
        over, a = _hypot_above(an, ae, accel_h)
        an = np.where(over, an * accel_h / a, an)
        ae = np.where(over, ae * accel_h / a, ae)
        vn = vn0 + an * DT
        ve = ve0 + ae * DT
        hold = sel & ~(fly | land)
        if hold.any():  # hovering vehicles hold their altitude (ArduPilot's sqrt controller)
            vd_t[hold] = _sqrt_controller(target_down[hold] - down[hold], vp.PSC_POSZ_P, vp.WPNAV_ACCEL_Z_M_S2)
        # model.step's clips, x < lo -> lo, x > hi -> hi (lo < hi; NaN stays NaN), in place
        vd_t = np.minimum(np.maximum(vd_t, -vp.PILOT_SPEED_UP_M_S, out=vd_t), speed_dn, out=vd_t)
        az = (vd_t - vd0) * z_gain / DT
        az = np.minimum(np.maximum(az, -vp.WPNAV_ACCEL_Z_M_S2, out=az), vp.WPNAV_ACCEL_Z_M_S2, out=az)
        vd = vd0 + az * DT
        north = get(F.north_m) + 0.5 * (vn0 + vn) * DT
        east = get(F.east_m) + 0.5 * (ve0 + ve) * DT
        down = down + 0.5 * (vd0 + vd) * DT
        touch = sel & (down >= 0.0) & (vd >= 0.0)
        if touch.any():
            if not (touch <= land).all():
                raise RuntimeError("a vehicle touched down outside LAND: not a fast-engine run")
            for v in (down, vn, ve, vd, target_down):
                v[touch] = 0.0
        for dst, src in ((F.north_m, north), (F.east_m, east), (F.down_m, down), (F.vn_m_s, vn), (F.ve_m_s, ve),
                         (F.vd_m_s, vd), (F.sp_age_s, sp_age), (F.target_down_m, target_down)):
            put(dst, src)
        put(F.guided_velocity, get(F.guided_velocity) & ~dropped & ~touch)  # put: only where moving
        if touch.any():
            put(F.landed, get(F.landed) | touch)
            put(F.armed, get(F.armed) & ~(touch & land))
        hit = np.flatnonzero(touch & land)
        return hit if idx is None else idx[hit]

    def record(t: float, sel: np.ndarray) -> None:
        samples.append((t, sel, list(a.take(sel) for a in (F.north_m, F.east_m, F.down_m, F.vn_m_s, F.ve_m_s,
                                                          F.vd_m_s, F.landed, F.progress))))

    telemetry(np.flatnonzero(F.present))
    k = -int(fast.WARMUP_S * fast.PHYSICS_HZ)
    last_report = time.perf_counter()
    tel_m = [F.tel_phase == p for p in range(fast.TEL_STEPS)]
    ctl_m = [F.ctl_phase == p for p in range(fast.CTL_STEPS)]
    bcn_m = [F.bcn_phase == p for p in range(fast.BCN_STEPS)]
    live = F.alive & running[F.group]  # kept up to date: touchdowns and runs that end
    # Who may tick: not hovering, not landing, its mission started (recomputed when a start
    # time passes; control() clears the vehicles that go to LAND).
    starts = sorted(set(F.start_s[np.isfinite(F.start_s)].tolist()))
    while True:
        t = k / fast.PHYSICS_HZ
        if k >= 0 and k % fast.TRACK_STEPS == 0:
            record(t, np.flatnonzero(live))
        stop = running & ((remaining == 0) | (t >= F.limit_s))
        if waiting and stop.any():
            for h in np.flatnonzero(stop):  # runs that give others their limit, ending now
                for g, rule in waiting.pop(int(h), ()):
                    limit = set_limit(g, rule(landed(h)))
                    if running[g] and t >= limit:  # fast.run stops at the first step at or past it
                        stop[g] = True
                        handed[g] |= (k - 1) / fast.PHYSICS_HZ >= limit  # it has flown past its limit
                    elif not running[g]:
                        handed[g] |= end_t[g] > limit
        if hand_off and k % fast.PHYSICS_HZ == 0 and t >= HAND_OFF_AFTER_S:
            going = running & ~stop
            if 0 < np.count_nonzero(live & np.repeat(going, size)) <= HAND_OFF_VEHICLES:
                handed_at[going] = k
                due.update(_in_flight(pending, F, going))
                stop |= going
        if stop.any():
            end_t[stop] = t
            running &= ~stop
            live &= np.repeat(running, size)  # F.group: each run's vehicles one after another
            if not running.any():
                break
        telemetry(np.flatnonzero(live & tel_m[k % fast.TEL_STEPS]))
        if k % fast.BCN_STEPS == 0:
            draw_faults()
        senders = np.flatnonzero(live & bcn_m[k % fast.BCN_STEPS])
        if len(senders):
            send(senders, k)
        deliver(k, t, live)
        if k >= 0:
            if starts and t >= starts[0]:
                ctl_ok[:] = ~F.hover & ~F.landing & (t >= F.start_s)
                while starts and t >= starts[0]:
                    starts.pop(0)
            tick = np.flatnonzero(live & ctl_m[k % fast.CTL_STEPS] & ctl_ok)
            if len(tick):
                control(tick, t)
        t_next = (k + 1) / fast.PHYSICS_HZ
        moving = live & ~F.landed
        if moving.any():
            down = physics(moving)
            if len(down):
                F.alive[down] = False
                live[down] = False
                F.t_landed[down] = t_next
                record(t_next, down)
                np.subtract.at(remaining, F.group[down], 1)
        k += 1
        if progress is not None and k % (10 * fast.PHYSICS_HZ) == 0:
            now = time.perf_counter()
            if now - last_report >= 5.0:
                last_report = now
                progress(f"  batch engine: t={t_next:.0f} s, {int(remaining.sum())} vehicles still flying in "
                         f"{int(running.sum())}/{G} runs, {t_next / (now - wall0):.1f}x real time")
    for key, per_vehicle in cnt_v.items():
        cnt[key] = np.bincount(F.group, weights=per_vehicle, minlength=G).astype(np.int64)
    out = _results(F, scenarios, seeds, samples, end_t, cnt, counters,
                   (time.perf_counter() - wall0) / G)

    def fly_fast(g: int) -> None:
        res = fast.run(scenarios[g], seeds[g], max_time_s=float(F.limit_s[g]), cutoff=cutoff,
                       vehicle_params=vehicle_params)
        res.info["flown_by"] = "fast"
        out[g] = res

    def fly_on(g: int) -> None:
        k_g, part = int(handed_at[g]), out[g]
        vehicles, in_flight = _handed_over(F, scenarios[g], g, due.get(g))
        res = fast.fly(scenarios[g], seeds[g], vehicles, part.info["cutoff"], part.info["delivery_radius_m"], k_g,
                       float(F.limit_s[g]), pending=in_flight, counters=part.counters, recorded=True,
                       vehicle_params=vehicle_params, cutoff=cutoff)
        # The tables' counts the batch keeps (it does not count what NeighborTable accepts).
        counters = {c: n for c, n in res.counters.items()
                    if not c.startswith("table_") or c in part.counters or (n and c in _BATCH_TABLE_COUNTS)}
        out[g] = dataclasses.replace(res, engine=part.engine, wall_time_s=part.wall_time_s + res.wall_time_s,
                                     counters=counters, info={**part.info, **res.info, "flown_by": "batch, then fast",
                                                              "handed_over_s": k_g / fast.PHYSICS_HZ})

    def finish(first: bool) -> None:  # the runs limits come from (first), or the others
        for g in range(G):
            if (rules[g] is None) == first:
                if handed_at[g] >= 0:
                    fly_on(g)
                elif handed[g]:
                    fly_fast(g)

    finish(True)
    for h, deps in waiting.items():  # finished by the fast engine: the limits it gives, from its result
        for g, rule in deps:
            out[g].info["limit_s"] = limit = set_limit(g, rule(_landed(out[h])))
            if handed_at[g] >= 0 and (handed_at[g] - 1) / fast.PHYSICS_HZ >= limit:  # flown past its limit
                handed_at[g] = -1
                handed[g] = True
            elif handed_at[g] < 0:
                handed[g] |= end_t[g] > limit
    finish(False)
    return out


_BATCH_TABLE_COUNTS = ("table_table_full", "table_evicted")  # the table counts a batch run reports


def _results(F: _Fleet, scenarios, seeds, samples, end_t, cnt, counters, wall_each) -> list[RunResult]:
    # Every sample moved once, to its vehicle's place: a vehicle's samples are laid out one
    # after another in the order they were taken (``samples`` is in time order). One field at
    # a time, through one buffer: memory touched for the first time costs more than the
    # scatter, and each field's samples are freed once moved (the tracks' arrays reuse it).
    counts = np.zeros(len(F.id), dtype=np.int64)
    for _, sel, _ in samples:
        counts[sel] += 1
    first = np.cumsum(counts) - counts
    dest = []  # per sample call: where its vehicles' samples go
    taken = first.copy()
    for _, sel, _ in samples:
        dest.append(taken.take(sel))
        taken[sel] += 1
    tracks: list[list[tuple[int, Track]]] = []  # per run: (vehicle index, track)
    for g, scen in enumerate(scenarios):
        tracks.append([(g * F.size + i, F.vehicles[g * F.size + i].track) for i in range(len(scen.vehicles))])
    buf = np.empty(int(counts.sum()))
    for f, (name, dtype) in enumerate(_TRACK_FIELDS):
        col = buf.view(dtype)[:len(buf)]
        for d, (t, _, c) in zip(dest, samples):
            # record's fields are the track's from north_m on (airborne from ``landed``)
            col[d] = t if f == 0 else ~c[f - 1] if name == "airborne" else c[f - 1]
            if f:
                c[f - 1] = None
        for run in tracks:
            for v, tr in run:
                getattr(tr, name).frombytes(memoryview(col[first[v]:first[v] + counts[v]]).cast("B"))
    out = []
    for g, (scen, seed) in enumerate(zip(scenarios, seeds)):
        for v, tr in tracks[g]:
            if not math.isnan(F.t_landed[v]):
                tr.t_landed_s = float(F.t_landed[v])
        c = {k: int(a_[g]) for k, a_ in cnt.items()}
        c.update(counters[g])
        info = {**F.info[g], "timed_out": bool(any(F.alive[g * F.size + i] for i, s in enumerate(scen.vehicles)
                                                    if not s.hover)),
                "physics_hz": fast.PHYSICS_HZ, "control_hz": fast.CONTROL_HZ, "beacon_hz": fast.BEACON_HZ,
                "telemetry_hz": fast.TELEMETRY_HZ, "batch_runs": F.groups}
        out.append(RunResult(scen.name, "batch", seed, {tr.vehicle_id: tr for _, tr in tracks[g]},
                             max(0.0, float(end_t[g])), wall_each, None, c, info))
    return out
