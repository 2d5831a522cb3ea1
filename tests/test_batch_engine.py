"""The batch engine against the scalar references: its controller against tick.step on random
states (random parameters: every ApfParams field perturbed, so a field the batch engine does
not implement shows up here), its runs against the fast engine's tracks.

The contract is 1e-9 m/s for commands and 1 cm for tracks; on this CPython the two engines
agree bit for bit (the tests also report the largest difference seen)."""

import dataclasses
import math
import random
from pathlib import Path

import numpy as np
import pytest

from apfd.core import tick
from apfd.core.apf import ApfParams, ControllerMemory, Target
from apfd.core.mission import Mission, Progress
from apfd.core.presets import PRESETS, make_params
from apfd.core.state import NeighborState, OwnState
from apfd.sim import batch, fast, scenario

REPO = Path(__file__).resolve().parents[1]
COMMAND_TOL_M_S = 1e-9
TRACK_TOL_M = 0.01


def test_hypot_is_math_hypot_bit_for_bit():
    rng = np.random.default_rng(3)
    n = 5000
    x = rng.normal(size=n) * rng.choice([1e-300, 1e-8, 1.0, 1e3, 1e150], n)
    y = rng.normal(size=n) * rng.choice([0.0, 1e-3, 1.0, 1e5], n)
    x[:4], y[:4] = [0.0, -0.0, math.inf, 3.0], [0.0, 5.0, math.nan, -4.0]
    want = [math.hypot(a, b) for a, b in zip(x.tolist(), y.tolist())]
    for from_n in (0, 10**9):  # the numpy algorithm and the math.hypot loop
        old = batch._NUMPY_HYPOT_FROM
        batch._NUMPY_HYPOT_FROM = from_n
        try:
            got = batch.hypot(x, y).tolist()
        finally:
            batch._NUMPY_HYPOT_FROM = old
        assert [a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(got, want)] == [True] * n


def random_params(rng: random.Random) -> ApfParams:
    """A preset, then every field perturbed (features switched on and off at random)."""
    base = make_params(rng.choice(sorted(PRESETS)))
    values = {}
    for f in dataclasses.fields(ApfParams):
        v = getattr(base, f.name)
        if f.type in ("bool", bool):
            values[f.name] = rng.random() < 0.6
        elif f.type in ("float", float):
            if v == 0.0:
                values[f.name] = rng.uniform(1.0, 40.0) if rng.random() < 0.6 else 0.0
            else:
                values[f.name] = v * rng.uniform(0.5, 2.0)
        elif f.type in ("str", str):
            values[f.name] = v
        else:
            raise AssertionError(f"ApfParams.{f.name}: type {f.type} the test does not perturb yet")
    return ApfParams(**values)


def random_case(rng: random.Random, vid: int, params: ApfParams | None = None,
                kinds: tuple[str, ...] = ("beacon", "noncoop", "adsb")):
    params = params or random_params(rng)
    own = OwnState(rng.uniform(-50, 50), rng.uniform(-50, 50), -rng.uniform(5, 15),
                   rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-1, 1))
    wps = tuple(Target(rng.uniform(-300, 300), rng.uniform(-300, 300), -rng.uniform(5, 15))
                for _ in range(rng.randrange(4)))
    if wps and rng.random() < 0.2:  # standing on a waypoint: the sequencer moves on
        wps = (Target(own.north_m + 0.3, own.east_m, wps[0].down_m),) + wps[1:]
    plan = Mission(wps, rng.choice([1.0, 3.0]))
    t = rng.uniform(0, 100)
    ids = sorted(rng.sample(range(1, 60), rng.randrange(13)))
    neighbors = []
    for sid in ids:
        r = rng.choice([0.0, rng.uniform(0, 5), rng.uniform(5, 80), rng.uniform(80, 300)])
        a = rng.uniform(0, 2 * math.pi)
        neighbors.append(NeighborState(sid, own.north_m + r * math.cos(a), own.east_m + r * math.sin(a),
                                       own.down_m + rng.choice([0.0, rng.uniform(-30, 30)]),
                                       rng.uniform(-12, 12), rng.uniform(-12, 12), 0.0,
                                       rng.choice([0.0, rng.uniform(0, 0.3), rng.uniform(0, 3)]),
                                       rng.choice(kinds)))
    remembered = ids + [61, 62]  # memory about neighbours no longer passed is dropped
    sides = tuple((sid, rng.choice([-1, 0, 1]), t - rng.uniform(0, 8)) for sid in remembered if rng.random() < 0.4)
    gated = tuple((sid, t - rng.uniform(0, 6)) for sid in remembered if rng.random() < 0.4)
    memory = ControllerMemory(None if rng.random() < 0.2 else t - rng.choice([0.1, 0.3]),
                              (rng.uniform(-10, 10), rng.uniform(-10, 10)), sides, gated)
    progress = Progress(rng.randrange(len(wps) + 1))
    return tick.TickInput(t, own, tuple(neighbors), progress, memory), plan, params, vid


def batch_inputs(cases):
    inputs = [c[0] for c in cases]
    nv = len(cases)
    w = max([len(c[1].waypoints) for c in cases] + [1])
    wp = np.zeros((3, nv, w))
    for i, (_, plan, _, _) in enumerate(cases):
        for k, t in enumerate(plan.waypoints):
            wp[:, i, k] = (t.north_m, t.east_m, t.down_m)
    plan = batch.Mission(wp[0], wp[1], wp[2], np.array([len(c[1].waypoints) for c in cases]),
                         np.array([c[1].arrival_radius_m for c in cases]))
    cols = {k: [] for k in batch.Pairs._fields}
    for i, inp in enumerate(inputs):
        sides = {s: (side, since) for s, side, since in inp.memory.sides}
        gated = dict(inp.memory.gated)
        for n in inp.neighbors:
            held = sides.get(n.sender_id)
            for k, v in (("owner", i), ("sender_id", n.sender_id), ("north_m", n.north_m), ("east_m", n.east_m),
                         ("down_m", n.down_m), ("vn", n.vn_m_s), ("ve", n.ve_m_s), ("age_s", n.age_s),
                         ("kind", batch.KIND_CODES[n.kind]), ("has_side", held is not None),
                         ("side", held[0] if held else 0), ("side_since", held[1] if held else 0.0),
                         ("gated_at", gated.get(n.sender_id, -math.inf)),
                         ("speed", math.hypot(n.vn_m_s, n.ve_m_s))):
                cols[k].append(v)
    dtypes = {"owner": np.int64, "sender_id": np.int64, "kind": np.int64, "has_side": bool, "side": np.int8}
    nb = batch.Pairs(**{k: np.array(v, dtype=dtypes.get(k, float)) for k, v in cols.items()})
    own = batch.Own(*(np.array([getattr(inp.own, f) for inp in inputs])
                      for f in ("north_m", "east_m", "down_m", "vn_m_s", "ve_m_s")))
    last_t = np.array([math.nan if inp.memory.last_t_s is None else inp.memory.last_t_s for inp in inputs])
    return (np.array([inp.t_s for inp in inputs]), own, np.array([c[3] for c in cases]),
            np.array([inp.progress.index for inp in inputs]), plan, batch.Params.of([c[2] for c in cases]), last_t,
            np.array([inp.memory.last_command[0] for inp in inputs]),
            np.array([inp.memory.last_command[1] for inp in inputs]), nb)


@pytest.mark.parametrize("shared, kinds", [(False, None), (True, None), (True, ("beacon", "noncoop"))],
                         ids=["own-params", "shared-params", "shared-params-no-adsb"])
def test_commands_equal_tick_step_on_random_states(shared, kinds):
    """Each state with its own random parameters, then all with one random set (a row the same
    for every vehicle is read as one scalar: that path too), and that without ADS-B traffic
    (the per-kind margins and horizons uniform as well)."""
    rng = random.Random(13)
    params = [random_params(rng) for _ in range(40)] if shared else [None]
    cases = [random_case(rng, vid, params[vid % len(params)] if shared else None, *([kinds] if kinds else []))
             for vid in range(600)]
    if shared:  # 40 batches of 15 states, one parameter set each
        for k in range(40):
            part = [c for i, c in enumerate(cases) if i % 40 == k]
            args = batch_inputs(part)
            assert set(args[5].uniform) == set(args[5]._row)  # every row one scalar
            _check_commands(part, args)
        return
    _check_commands(cases, batch_inputs(cases))


def _check_commands(cases, args):
    out = batch.step_batch(*args)
    nb = args[-1]
    worst = 0.0
    for i, (inp, plan, params, vid) in enumerate(cases):
        ref = tick.step(inp, plan, params, vid)
        got = (out.cmd_n[i], out.cmd_e[i], out.cmd_d[i])
        want = (ref.command.vn_m_s, ref.command.ve_m_s, ref.command.vd_m_s)
        err = max(abs(a - b) for a, b in zip(got, want))
        assert err <= COMMAND_TOL_M_S, f"case {i}: {got} != {want} ({params})"
        worst = max(worst, err)
        assert out.progress[i] == ref.progress.index and bool(out.mission_done[i]) == ref.mission_done
        m = np.flatnonzero(nb.owner == i)
        sides = tuple(sorted((int(nb.sender_id[k]), int(out.side[k]), float(out.side_since[k]))
                             for k in m if out.has_side[k]))
        gated = tuple(sorted((int(nb.sender_id[k]), float(out.gated_at[k])) for k in m if out.gated_at[k] > -math.inf))
        assert sides == ref.memory.sides, f"case {i}: tie-break memory"
        assert gated == ref.memory.gated, f"case {i}: gate memory"
        assert (out.last_cmd_n[i], out.last_cmd_e[i]) == pytest.approx(ref.memory.last_command, abs=COMMAND_TOL_M_S)
        assert out.gated_in[m].tolist() == [t.gated_in for t in ref.diagnostics.neighbors]
        assert bool(out.caution[i]) == ref.diagnostics.caution
    print(f"largest command difference over {len(cases)} random states: {worst:.3g} m/s")


def _scenarios():
    suite = sorted((REPO / "configs/scenarios/suite").glob("*.yaml"))
    out = [(p.stem, scenario.load(p)) for p in suite]
    for case, ttr in (("1", 15), ("2", 5), ("3", 25)):  # the paper's scenarios A and B, test cases 1-3
        for key in ("head_on", "overtake"):
            out.append((f"paper_{key}_{case}", scenario.load(REPO / f"configs/scenarios/{key}.yaml",
                                                             (f"apf.time_to_react={ttr}",))))
    faults = ("faults.gps_error_m=5", "faults.beacon_loss=0.3", "faults.beacon_delay_s=0.3",
              "faults.beacon_duplicate=0.2", "faults.beacon_reorder=0.2")
    out.append(("four_way_faults", scenario.load(REPO / "configs/scenarios/suite/four_way.yaml", faults)))
    out.append(("circle_faults", scenario.load(REPO / "configs/scenarios/suite/circle.yaml", faults)))
    out.append(("overtake_delayed_climbing", scenario.load(
        REPO / "configs/scenarios/suite/overtake.yaml",
        ("vehicles.1.start_delay_s=4", "vehicles.1.altitude_m=20", "vehicles.1.start_altitude_m=30"))))
    return out


def assert_tracks_close(name, a, b) -> float:
    assert a.tracks.keys() == b.tracks.keys()
    worst = 0.0
    for vid, ta in a.tracks.items():
        tb = b.tracks[vid]
        assert list(ta.t_s) == list(tb.t_s), f"{name}, vehicle {vid}: sample times differ"
        for f in ("north_m", "east_m", "down_m"):
            d = float(np.max(np.abs(np.array(getattr(ta, f)) - np.array(getattr(tb, f))), initial=0.0))
            assert d <= TRACK_TOL_M, f"{name}, vehicle {vid}: {f} off by {d} m"
            worst = max(worst, d)
        assert list(ta.wp_reached) == list(tb.wp_reached) and list(ta.airborne) == list(tb.airborne)
        assert ta.t_landed_s == tb.t_landed_s, f"{name}, vehicle {vid}: landing time"
    assert a.sim_time_s == b.sim_time_s
    for key in ("beacons_sent", "deliveries", "lost", "duplicated", "reordered", "ticks", "neighbors_passed",
                "neighbors_cut"):
        assert a.counters.get(key) == b.counters.get(key), f"{name}: counter {key}"
    return worst


@pytest.mark.slow
def test_suite_and_paper_tracks_match_the_fast_engine():
    """Every encounter of the suite, the paper's scenarios and two fault-laden runs, flown as one
    batch (independent groups) and each on the fast engine."""
    named = _scenarios()
    seeds = [3] * len(named)
    results = batch.run_many([s for _, s in named], seeds, hand_off=False)  # every run on the batch engine
    worst = 0.0
    for (name, s), seed, got in zip(named, seeds, results):
        worst = max(worst, assert_tracks_close(name, fast.run(s, seed), got))
    print(f"largest track difference over {len(named)} runs: {worst:.3g} m")


@pytest.mark.slow
def test_full_neighbour_tables_match(monkeypatch):
    """Tables that fill up (new senders refused, timed-out ones evicted) follow NeighborTable."""
    monkeypatch.setattr(fast, "MAX_NEIGHBORS", 3)
    s = scenario.load(REPO / "configs/scenarios/suite/circle.yaml",
                      ("faults.beacon_loss=0.5", "faults.beacon_delay_s=0.2", "faults.beacon_reorder=0.3"))
    got = batch.run(s, 1)
    assert "flown_by" not in got.info and got.counters.get("table_table_full", 0) > 0  # the slow path ran
    assert_tracks_close("circle, 3-sender tables", fast.run(s, 1), got)


def test_refuses_parameters_it_does_not_implement(monkeypatch):
    monkeypatch.setattr(batch, "SUPPORTED_FIELDS", batch.SUPPORTED_FIELDS - {"gate_fade_m"})
    with pytest.raises(batch.UnsupportedParams, match="gate_fade_m"):
        batch.run(scenario.load(REPO / "configs/scenarios/head_on.yaml"), 0)


def test_run_many_takes_a_time_limit_per_run():
    s = scenario.load(REPO / "configs/scenarios/suite/head_on.yaml")
    short, full = batch.run_many([s, s], [0, 0], max_time_s=[30.0, None], hand_off=False)
    assert short.sim_time_s == 30.0 and short.info["timed_out"] and not full.info["timed_out"]
    assert_tracks_close("head_on, 30 s", fast.run(s, 0, max_time_s=30.0), short)


def assert_same_run(name, want, got) -> None:
    """Bit for bit: tracks, landing times, the run's length, and every counter the batch reports."""
    assert_tracks_close(name, want, got)
    for ta, tb in zip(want.tracks.values(), got.tracks.values()):
        for f in ("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s"):
            assert getattr(ta, f) == getattr(tb, f), f"{name}, vehicle {ta.vehicle_id}: {f} not bit for bit"
    for key, n in got.counters.items():
        assert want.counters.get(key) == n, f"{name}: counter {key}"
    assert got.info["timed_out"] == want.info["timed_out"] and got.info["limit_s"] == want.info["limit_s"]


@pytest.mark.slow
def test_stragglers_are_handed_to_the_fast_engine(monkeypatch):
    head_on = scenario.load(REPO / "configs/scenarios/suite/head_on.yaml")
    long = scenario.load(REPO / "configs/scenarios/suite/overtake.yaml")  # 151 s: the straggler
    runs = [head_on] * batch.MIN_BATCH_RUNS + [long]
    monkeypatch.setattr(batch, "HAND_OFF_VEHICLES", 2)  # only the straggler's two vehicles left
    got = batch.run_many(runs, list(range(len(runs))))
    assert [r.info.get("flown_by") for r in got] == [None] * batch.MIN_BATCH_RUNS + ["batch, then fast"]
    assert max(r.sim_time_s for r in got[:-1]) <= got[-1].info["handed_over_s"] < got[-1].sim_time_s
    alone = batch.run_many([head_on], [0])  # a size with too few runs for a batch
    assert alone[0].info.get("flown_by") == "fast"
    for seed, (s, r) in enumerate(zip(runs, got)):
        assert_same_run(f"run {seed}", fast.run(s, seed), r)


@pytest.mark.parametrize("at_s", [12.0, 40.0])
def test_a_run_handed_over_in_mid_flight_is_the_fast_engines(monkeypatch, at_s):
    """Every run handed to the fast engine at ``at_s``, in mid-encounter: model state, tables,
    controller memory (safe preset), beacons in flight (delay, reordering, duplicates) and the
    counters carry over; a full table's least-recently-updated order too."""
    named = [n for n in _scenarios() if n[0] in ("head_on", "four_way_faults", "overtake_delayed_climbing")]
    monkeypatch.setattr(batch, "MIN_BATCH_RUNS", 1)
    monkeypatch.setattr(batch, "HAND_OFF_VEHICLES", 10**6)
    monkeypatch.setattr(batch, "HAND_OFF_AFTER_S", at_s)
    got = batch.run_many([s for _, s in named], [3] * len(named))
    for (name, s), r in zip(named, got):
        assert r.info["flown_by"] == "batch, then fast" and r.info["handed_over_s"] == at_s
        assert_same_run(name, fast.run(s, 3), r)
    monkeypatch.setattr(fast, "MAX_NEIGHBORS", 2)  # of three senders: tables fill, evict by update order
    full = scenario.load(REPO / "configs/scenarios/suite/four_way.yaml",
                         ("faults.beacon_loss=0.3", "faults.beacon_delay_s=0.2", "faults.beacon_reorder=0.3"))
    r = batch.run_many([full], [1])[0]
    assert r.info["flown_by"] == "batch, then fast" and r.counters.get("table_table_full", 0) > 0
    assert_same_run("four_way, 2-sender tables", fast.run(full, 1), r)


@pytest.mark.parametrize("max_neighbors", [fast.MAX_NEIGHBORS, 2])  # 2 of three senders: tables fill
def test_the_state_handed_over_is_the_fast_engines(monkeypatch, max_neighbors):
    """What the fast engine is handed in mid-flight is what it has itself at that step: each
    vehicle's model state, telemetry, progress, controller memory (gate hold included), beacon
    sequence, and table entries (beacons, receive times, update order where a table can fill)."""
    monkeypatch.setattr(fast, "MAX_NEIGHBORS", max_neighbors)
    s = scenario.load(REPO / "configs/scenarios/suite/four_way.yaml",
                      ("apf.gate_hold_s=20", "faults.beacon_delay_s=0.2", "faults.beacon_reorder=0.3",
                       "faults.beacon_duplicate=0.2", "faults.clock_offset_s=0.05"))
    at_s, seed = 18.0, 2

    def state(vehicles):
        return [(dataclasses.replace(v.state, phase_s=0.0), v.own, v.own_speed, v.progress, v.memory, v.seq, v.alive,
                 v.landing, list(v.table._entries.items()) if max_neighbors < len(vehicles) - 1 else
                 sorted(v.table._entries.items())) for v in vehicles]  # RTL's clock is not carried (phase_s)

    handed = []
    real_fly = fast.fly

    def spy(scen, z, vehicles, *args, **kwargs):
        handed.append((args[2], state(vehicles)))
        return real_fly(scen, z, vehicles, *args, **kwargs)

    monkeypatch.setattr(fast, "fly", spy)
    monkeypatch.setattr(batch, "MIN_BATCH_RUNS", 1)
    monkeypatch.setattr(batch, "HAND_OFF_VEHICLES", 10**6)
    monkeypatch.setattr(batch, "HAND_OFF_AFTER_S", at_s)
    batch.run_many([s], [seed])
    vehicles, cut_on, deliver_r = fast.setup(s, seed)
    for v in vehicles:
        v.sample_telemetry()
    real_fly(s, seed, vehicles, cut_on, deliver_r, -int(fast.WARMUP_S * fast.PHYSICS_HZ), at_s)  # to at_s
    assert [k for k, _ in handed] == [int(at_s * fast.PHYSICS_HZ)]
    want = state(vehicles)
    assert any(v.memory.gated for v in vehicles) and all(len(v.table) for v in vehicles)  # something to carry
    for i, (got_i, want_i) in enumerate(zip(handed[0][1], want)):
        assert got_i == want_i, f"vehicle {i}"


def _every_run_on_the_batch_engine(monkeypatch) -> None:
    """No run is too small a batch for the batch engine, and none is handed to the fast engine."""
    monkeypatch.setattr(batch, "MIN_BATCH_RUNS", 1)
    monkeypatch.setattr(batch, "HAND_OFF_VEHICLES", 0)


def _untimed(rows: list[dict]) -> list[dict]:
    """Monte Carlo rows without their timing fields (the only ones allowed to differ)."""
    from apfd.mc import store
    return [{k: v for k, v in r.items() if k not in store.TIMING_FIELDS} for r in rows]


@pytest.mark.slow
def test_monte_carlo_rows_are_the_fast_engines(monkeypatch):
    """run_batch on the batch engine gives the fast engine's rows (timing fields aside), with
    every run flown by the batch engine (no hand-off), stored references and resumed presets
    included."""
    from apfd.mc import model as mc_model, runner

    _every_run_on_the_batch_engine(monkeypatch)
    m = mc_model.load(REPO / "configs/mc/default.yaml")
    presets = ("off", "paper", "safe")
    jobs = [(i, presets, None) for i in range(10)]
    fast_rows = runner.run_batch(m, 7, jobs, "fast")
    ref = {r["i"]: r["ref_times_s"] for r in fast_rows if r["preset"] == "off"}
    jobs += [(i, ("safe",), ref[i]) for i in range(3)]  # a resume: safe alone, against the stored off run
    fast_rows += runner.run_batch(m, 7, jobs[10:], "fast")
    flown_by = []
    real = batch.run_many

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        flown_by.extend(r.info.get("flown_by", "batch") for r in out)
        return out

    monkeypatch.setattr(batch, "run_many", spy)
    batch_rows = runner.run_batch(m, 7, jobs, "batch")
    assert set(flown_by) == {"batch"} and len(flown_by) == 10 * 3 + 3

    assert _untimed(batch_rows) == _untimed(fast_rows)


def test_three_non_avoiders_guarded_together_match_the_fast_engine(monkeypatch):
    """apf.guard_all's joint answer (three or more non-avoiders guarded at once) on the batch
    engine: MC encounter 6452 (three non-avoiders, 5 vehicles) gives the fast engine's row."""
    from apfd.core import apf
    from apfd.mc import model as mc_model, runner

    _every_run_on_the_batch_engine(monkeypatch)
    fired = []
    real = apf.guard_all

    def spy(command, guards, v_max):
        fired.append(sum(g[3] is not None for g in guards) >= apf.JOINT_MIN_NONCOOP)
        return real(command, guards, v_max)

    monkeypatch.setattr(apf, "guard_all", spy)
    m = mc_model.load(REPO / "configs/mc/default.yaml")
    jobs = [(6452, ("off", "safe"), None)]

    fast_rows = _untimed(runner.run_batch(m, 2026, jobs, "fast"))
    assert any(fired)  # the joint rule was exercised
    assert _untimed(runner.run_batch(m, 2026, jobs, "batch")) == fast_rows


@pytest.mark.slow
def test_braking_room_and_non_avoiders_first_match_the_fast_engine(monkeypatch):
    """apf.compute's braking room before coop_guard_m (MC encounter 13109, 6 apfd vehicles) and a
    non-avoider's guard going before it (2499, 8 vehicles, one non-avoider) on the batch engine
    give the fast engine's rows."""
    from apfd.core import apf
    from apfd.mc import model as mc_model, runner

    _every_run_on_the_batch_engine(monkeypatch)
    roomy = []
    real = apf.guard_all

    def spy(command, guards, v_max):
        roomy.append(any(g[3] is None and g[5] > 0.0 for g in guards))
        return real(command, guards, v_max)

    monkeypatch.setattr(apf, "guard_all", spy)
    m = mc_model.load(REPO / "configs/mc/default.yaml")
    jobs = [(13109, ("off", "safe"), None), (2499, ("off", "safe"), None)]

    fast_rows = _untimed(runner.run_batch(m, 2026, jobs, "fast"))
    assert any(roomy)  # the braking room was exercised
    assert _untimed(runner.run_batch(m, 2026, jobs, "batch")) == fast_rows
