"""apfd-mc, the fast part: the model's validation, counter-based sampling within bounds, the
confidence-bound arithmetic against published values, the results file and its resume, and
the serial path of the CLI end to end on a few encounters (no Dask here: see test_mc_dask.py)."""

import copy
import json
import math
from pathlib import Path

import pytest

from apfd.config import ConfigError, read_yaml
from apfd.mc import cli, model, runner, sampling, stats, store

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "configs/mc/default.yaml"


@pytest.fixture(scope="module")
def default_model():
    return model.load(DEFAULT)


def short_model(**changes):
    """The default model with short encounters (fast tests)."""
    raw = copy.deepcopy(read_yaml(DEFAULT))
    raw["geometry"]["time_to_cpa_s"] = [18, 20]
    raw.update(changes)
    return raw


def write_model(tmp_path, raw, name="m.yaml"):
    import yaml
    p = tmp_path / name
    p.write_text(yaml.safe_dump(raw))
    return p


# --------------------------------------------------------------------------------------
# The model file

def test_default_model_loads_and_documents_every_key(default_model):
    text = DEFAULT.read_text()
    for key in model.FACTOR_KEYS:
        assert key.split(".")[1] in text
    assert default_model.factors["geometry.crossing_angle_deg"] == model.Dist(0.0, 180.0)
    assert sum(w for _, w in default_model.vehicle_count) == pytest.approx(1.0)


@pytest.mark.parametrize("path,value,needle", [
    (("geometry", "miss_distance_m"), [50, 10], "geometry.miss_distance_m"),
    (("geometry", "crossing_angle_deg"), [0, 270], "geometry.crossing_angle_deg"),
    (("speeds", "v_max_m_s"), "fast", "speeds.v_max_m_s"),
    (("faults", "beacon_loss"), {"p": 1.5, "range": [0, 0.2]}, "faults.beacon_loss.p"),
    (("faults", "gps_error_m"), {"p": 0.5, "rnage": [0, 1]}, "faults.gps_error_m.rnage"),
    (("kinds", "noncooperative"), 2, "kinds.noncooperative"),
])
def test_bad_model_names_the_key(tmp_path, path, value, needle):
    raw = short_model()
    raw[path[0]][path[1]] = value
    with pytest.raises(ConfigError) as exc:
        model.from_dict(raw, "m.yaml")
    assert any(needle in p and "expected" in p or needle in p and "unknown" in p for p in exc.value.problems), \
        exc.value.problems


def test_missing_and_unknown_keys_are_errors():
    raw = short_model()
    del raw["geometry"]["time_to_cpa_s"]
    raw["colour"] = "red"
    raw["vehicle_count"] = {1: 1.0}
    with pytest.raises(ConfigError) as exc:
        model.from_dict(raw, "m.yaml")
    text = "\n".join(exc.value.problems)
    assert "geometry.time_to_cpa_s: missing" in text
    assert "colour: unknown key" in text
    assert "vehicle_count.1" in text


def test_cli_bad_model_exits_2_naming_the_key(tmp_path, capsys):
    raw = short_model()
    raw["faults"]["beacon_delay_s"] = [0, 9]
    rc = cli.main([str(write_model(tmp_path, raw)), "--encounters", "2", "--workers", "0",
                   "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "faults.beacon_delay_s" in err and "Traceback" not in err
    assert not (tmp_path / "o" / store.RESULTS).exists()


def test_cli_bad_options_exit_2(tmp_path, capsys):
    assert cli.main([str(DEFAULT), "--encounters", "2", "--presets", "off,turbo", "--workers", "0"]) == 2
    assert "turbo" not in capsys.readouterr().err.split("expected")[1]  # the list of what is known
    assert cli.main([str(DEFAULT), "--encounters", "0", "--workers", "0"]) == 2


# --------------------------------------------------------------------------------------
# Sampling

def test_encounter_is_a_pure_function_of_model_seed_index(default_model):
    a = sampling.encounter(default_model, 7, 123)
    assert a.document == sampling.encounter(default_model, 7, 123).document
    assert a.seed == sampling.run_seed(7, 123)
    # Counter-based: drawing others first changes nothing; neighbours and seeds differ.
    for i in range(5):
        sampling.encounter(default_model, 7, i)
    assert a.document == sampling.encounter(default_model, 7, 123).document
    assert a.document != sampling.encounter(default_model, 7, 124).document
    assert a.document["vehicles"] != sampling.encounter(default_model, 8, 123).document["vehicles"]


def test_changing_one_factor_leaves_the_other_draws_alone():
    raw = short_model()
    m1 = model.from_dict(raw)
    raw2 = copy.deepcopy(raw)
    raw2["faults"]["gps_error_m"] = [3, 4]
    m2 = model.from_dict(raw2)
    for i in range(20):
        a, b = sampling.encounter(m1, 0, i).factors, sampling.encounter(m2, 0, i).factors
        assert a["crossing_angle_deg"] == b["crossing_angle_deg"]
        assert a["beacon_loss"] == b["beacon_loss"]
        assert 3 <= b["gps_error_m"] <= 4


def test_samples_stay_within_the_model_and_cover_it(default_model):
    m = default_model
    encs = [sampling.encounter(m, 3, i) for i in range(400)]
    counts = {n for n, _ in m.vehicle_count}
    angles = []
    for e in encs:
        f = e.factors
        assert f["n_vehicles"] in counts and len(e.scenario.vehicles) == f["n_vehicles"]
        assert 0 <= f["crossing_angle_deg"] <= 180
        assert 0 <= f["miss_distance_m"] <= 40
        assert 18 <= f["time_to_cpa_s"] <= m.max_time_to_cpa_s
        assert f["min_start_separation_m"] >= m.min_start_separation_m
        assert 0 <= f["beacon_loss"] <= 0.5 and 0 <= f["gps_error_m"] <= 5
        own = e.scenario.vehicles[0]
        assert own.avoid and not own.hover and 5 <= own.v_max <= 10
        for v in e.scenario.vehicles:
            assert v.hover or 5 <= v.v_max <= 10
        angles.append(f["crossing_angle_deg"])
        if not f["neighbouring_destination"]:
            dests = [v.waypoints[-1] for v in e.scenario.vehicles if not v.hover]
            assert all(math.dist((a.north, a.east), (b.north, b.east)) >= m.min_destination_separation_m
                       for k, a in enumerate(dests) for b in dests[k + 1:]), e.index
    # Every part of the ranges is reached, in about the model's proportions.
    assert min(angles) < 10 and max(angles) > 170
    pairs = sum(e.factors["n_vehicles"] == 2 for e in encs) / len(encs)
    assert 0.74 < pairs < 0.90  # model: 0.82
    noncoop = sum(not e.factors["cooperative"] for e in encs) / len(encs)
    assert 0.05 < noncoop < 0.30
    assert any(e.factors["neighbouring_destination"] for e in encs)
    assert any(e.factors["climbing"] for e in encs) and any(e.factors["start_delay"] for e in encs)
    assert any(e.factors["n_hover"] for e in encs)


def test_nominal_miss_distance_is_what_off_flies(default_model):
    """The geometry puts the unmitigated CPA where the model says (2 vehicles, same altitude)."""
    checked = 0
    for i in range(60):
        e = sampling.encounter(default_model, 11, i)
        f = e.factors
        if (f["n_vehicles"] != 2 or f["n_hover"] or f["neighbouring_destination"] or f["climbing"]
                or f["altitude_difference_m"] > 0 or f["gps_error_m"] > 0 or f["start_delay"]):
            continue
        (row,) = runner.run_encounter(default_model, 11, i, ["off"])
        assert row["min_sep_m"] == pytest.approx(f["miss_distance_m"], abs=2.5), (i, f)
        assert row["min_sep_all_m"] == row["min_sep_m"]  # a pair: the own vehicle is in it
        checked += 1
        if checked == 4:
            break
    assert checked == 4


def test_off_is_the_paper_attraction_alone_whatever_the_preset(default_model):
    """off must not move when a preset is tuned: every vehicle avoid: false, paper's parameters."""
    scen = sampling.encounter(default_model, 1, 0).scenario
    off = runner.flown(scen, "off")
    assert off.preset == "paper" and not any(v.avoid for v in off.vehicles)
    assert runner.flown(runner.flown(scen, "safe"), "off") == off
    assert runner.flown(scen, "safe").preset == "safe" and runner.flown(scen, "safe").vehicles == scen.vehicles


def test_two_non_avoiding_intruders_meeting_is_not_the_systems_loss():
    """LoS counts pairs with an avoiding (equipped) vehicle in them; every pair is kept beside it."""
    from apfd.sim import fast, metrics, scenario as scenario_mod

    def leg(vid, n0, e0, n1, e1, **kw):
        return {"id": vid, "start": {"north": n0, "east": e0}, "waypoints": [{"north": n1, "east": e1}], **kw}
    scen = scenario_mod.from_dict({"apf": {"preset": "safe"}, "vehicles": [
        leg(0, -300, 0, -100, 0),  # the own vehicle, far from the others
        leg(1, 0, 300, 0, 500, avoid=False), leg(2, 0, 500, 0, 300, avoid=False)]})  # head-on, both non-avoiding
    rep = metrics.evaluate(fast.run(scen, 1), None, 15.0)
    assert rep.loss_of_separation  # between 1 and 2
    sep = runner.equipped_min_separation(rep, {0})
    assert sep is not None and sep > 150


# --------------------------------------------------------------------------------------
# Confidence bounds: published values

@pytest.mark.parametrize("k,n,lo,hi", [
    (0, 10, 0.0, 0.30850),      # 1 - 0.025^(1/10)
    (1, 10, 0.0025286, 0.44502),
    (5, 10, 0.18709, 0.81291),
    (10, 10, 0.69150, 1.0),
    (7, 8, 0.47349, 0.99684),
])
def test_clopper_pearson_known_values(k, n, lo, hi):
    a, b = stats.clopper_pearson(k, n)
    assert a == pytest.approx(lo, abs=2e-5)
    assert b == pytest.approx(hi, abs=2e-5)


@pytest.mark.parametrize("k,n", [(3, 40), (50, 1000), (0, 500)])
def test_clopper_pearson_is_the_binomial_tail_definition(k, n):
    """At the bounds the binomial tails are 2.5 % each (summed directly, exact integers)."""
    lo, hi = stats.clopper_pearson(k, n)

    def cdf(x, p):  # P(X <= x)
        return sum(math.comb(n, j) * p ** j * (1 - p) ** (n - j) for j in range(x + 1))

    assert cdf(k, hi) == pytest.approx(0.025, rel=1e-6)
    if k > 0:
        assert 1 - cdf(k - 1, lo) == pytest.approx(0.025, rel=1e-6)
    assert stats.clopper_pearson(n - k, n)[0] == pytest.approx(1 - hi, abs=1e-12)


def test_one_sided_upper_bound():
    # 0 of 20 000: 1 - 0.05^(1/20000) = 1.4978e-4 (the issue's "below 1.5e-4").
    assert stats.upper_bound(0, 20_000) == pytest.approx(1.4978e-4, rel=1e-4)
    assert stats.upper_bound(0, 19_000) > 1.5e-4
    # k > 0: the beta quantile; it equals the two-sided bound at twice the confidence gap.
    assert stats.upper_bound(3, 100) == pytest.approx(stats.clopper_pearson(3, 100, 0.90)[1], rel=1e-9)
    ub = stats.upper_bound(3, 100)
    assert sum(math.comb(100, j) * ub ** j * (1 - ub) ** (100 - j) for j in range(4)) == pytest.approx(0.05, rel=1e-6)


def test_betainc_against_closed_forms():
    assert stats.betainc(1, 1, 0.3) == pytest.approx(0.3)
    assert stats.betainc(2, 1, 0.5) == pytest.approx(0.25)
    assert stats.betainc(3, 3, 0.5) == pytest.approx(0.5)
    assert stats.betainc(20001, 1, 0.9999) == pytest.approx(0.9999 ** 20001, rel=1e-9)


def test_paired_risk_ratio():
    rr = stats.paired_risk_ratio(both=30, preset_only=10, off_only=60)
    assert rr["value"] == pytest.approx(40 / 90)
    se = math.sqrt(70 / (40 * 90))
    assert rr["lower95"] == pytest.approx(40 / 90 * math.exp(-1.959964 * se), rel=1e-6)
    assert rr["upper95"] == pytest.approx(40 / 90 * math.exp(1.959964 * se), rel=1e-6)
    zero = stats.paired_risk_ratio(both=0, preset_only=0, off_only=200)
    assert zero["value"] == 0.0 and zero["lower95"] == 0.0 and 0 < zero["upper95"] < 0.05
    assert stats.paired_risk_ratio(0, 3, 0)["value"] is None


# --------------------------------------------------------------------------------------
# The results file, resume, the summary

def run_cli(tmp_path, model_path, n, *extra, out="o"):
    return cli.main([str(model_path), "--encounters", str(n), "--seed", "5", "--workers", "0", "--quiet",
                     "--out", str(tmp_path / out), *extra])


def test_serial_run_resume_and_summary_keys(tmp_path, capsys):
    mp = write_model(tmp_path, short_model())
    assert run_cli(tmp_path, mp, 4, "--json", str(tmp_path / "full.json"), out="full") == 0
    # Half, then resumed to the full count, then a partial line from a kill: same rows.
    assert run_cli(tmp_path, mp, 2, out="half") == 0
    with open(tmp_path / "half" / store.RESULTS, "a") as fh:
        fh.write('{"i": 3, "preset": "of')
    assert run_cli(tmp_path, mp, 4, "--resume", "--json", str(tmp_path / "half.json"), out="half") == 0
    full = store.canonical_rows(tmp_path / "full" / store.RESULTS)
    assert len(full) == 12
    assert store.canonical_rows(tmp_path / "half" / store.RESULTS) == full
    s_full, s_half = (json.loads((tmp_path / f).read_text()) for f in ("full.json", "half.json"))
    assert s_full["presets"] == s_half["presets"] and s_full["risk_ratio"] == s_half["risk_ratio"]
    p = s_full["presets"]["safe"]
    for key in ("encounters", "los", "p_los", "p_los_upper95", "deadlocks"):
        assert key in p
    for group in ("cooperative", "noncooperative"):
        assert {"encounters", "los"} <= set(p[group])
    assert set(s_full["risk_ratio"]["safe"]) >= {"value", "lower95", "upper95"}
    assert s_full["presets"]["off"]["encounters"] == 4
    # Nothing left to fly: a resume flies nothing and changes nothing.
    assert run_cli(tmp_path, mp, 4, "--resume", out="half") == 0
    assert store.canonical_rows(tmp_path / "half" / store.RESULTS) == full


def test_a_results_dir_is_never_overwritten_nor_mixed(tmp_path, capsys):
    mp = write_model(tmp_path, short_model())
    assert run_cli(tmp_path, mp, 1, "--presets", "off") == 0
    assert run_cli(tmp_path, mp, 1, "--presets", "off") == 2
    assert "--resume" in capsys.readouterr().err
    other = write_model(tmp_path, short_model(separation_m=20), "other.yaml")
    assert run_cli(tmp_path, other, 1, "--resume") == 2
    assert "another model" in capsys.readouterr().err


def test_later_presets_reuse_the_stored_reference(tmp_path):
    """--presets off first, safe added later with --resume: safe's rows equal a run of both at once."""
    mp = write_model(tmp_path, short_model())
    assert run_cli(tmp_path, mp, 2, "--presets", "off,safe", out="both") == 0
    assert run_cli(tmp_path, mp, 2, "--presets", "off", out="split") == 0
    assert run_cli(tmp_path, mp, 2, "--presets", "off,safe", "--resume", out="split") == 0
    assert store.canonical_rows(tmp_path / "split" / store.RESULTS) == \
        store.canonical_rows(tmp_path / "both" / store.RESULTS)


@pytest.mark.slow
def test_safety_case_renders_a_run(tmp_path):
    """tools/safety_case --no-run on a small run: the report, its JSON, the plots, and worst
    encounters that re-run exactly."""
    import subprocess
    import sys
    from apfd.sim import scenario as scenario_mod
    mp = write_model(tmp_path, short_model())
    assert run_cli(tmp_path, mp, 4, out="res") == 0
    docs, worst = tmp_path / "docs", tmp_path / "worst"
    proc = subprocess.run([sys.executable, str(REPO / "tools/safety_case"), "--results", str(tmp_path / "res"),
                           "--no-run", "--worst", "3", "--docs", str(docs), "--worst-dir", str(worst)],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    md = (docs / "safety-case.md").read_text()
    for heading in ("## The encounter model", "## P(LoS) per encounter", "## Deadlocks and excess time",
                    "## LoS rate against each factor", "worst encounters of `safe`", "## The run"):
        assert heading in md
    assert "4 encounters" in md and "GENERATED" in md
    summary = json.loads((docs / "safety-case.json").read_text())["summary"]
    assert summary["encounters"] == 4
    assert len(list((docs / "img").glob("mc-*.png"))) == len(__import__("apfd.mc.report").mc.report.FACTORS) + 1
    index = json.loads((worst / "index.json").read_text())
    assert 3 <= len(index["encounters"]) <= 4
    rows = {(json.loads(l)["i"], json.loads(l)["preset"]): json.loads(l)
            for l in (tmp_path / "res" / store.RESULTS).read_text().splitlines()}
    for e in index["encounters"]:
        scen = scenario_mod.load(worst / e["file"])
        from apfd.sim.cli import evaluate_pair, run_pair
        rep = evaluate_pair(scen, *run_pair(scen, e["seed"]))
        assert round(rep.min_separation_m, 3) == rows[(e["encounter"], "safe")]["min_sep_all_m"]
    assert cli.main([str(mp), "--encounters", "1", "--workers", "0", "--out", str(tmp_path / "none"), "--quiet",
                     "--presets", "off"]) == 0
    bad = subprocess.run([sys.executable, str(REPO / "tools/safety_case"), "--results", str(tmp_path / "none"),
                          "--no-run", "--docs", str(docs)], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert bad.returncode == 2 and "no encounter has a row for every preset" in bad.stderr


def test_engine_batch_gives_the_same_rows(tmp_path):
    """apfd-mc --engine batch: the rows of --engine fast (timing fields aside); a bad engine exits 2.
    The plumbing only: this few runs run_many hands to the fast engine (test_batch_engine's
    test_monte_carlo_rows_are_the_fast_engines checks the rows of runs the batch engine flies)."""
    mp = write_model(tmp_path, short_model())
    assert run_cli(tmp_path, mp, 3, out="fast") == 0
    assert run_cli(tmp_path, mp, 3, "--engine", "batch", out="batch") == 0
    assert store.canonical_rows(tmp_path / "batch" / store.RESULTS) == \
        store.canonical_rows(tmp_path / "fast" / store.RESULTS)
    with pytest.raises(SystemExit) as exc:
        run_cli(tmp_path, mp, 1, "--engine", "turbo", out="bad")
    assert exc.value.code == 2
