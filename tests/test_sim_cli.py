"""apfd-sim: the JSON shape of the issue, the sweep's CSV and plot, plots, clear errors, and
the lazy dispatch to the stack engine's run_scenario(scenario, seed, *, progress)."""

import csv
import json
import sys
import types

import pytest

from apfd.sim import cli, fast

SHORT = """
name: short_head_on
altitude_m: 10
apf: {preset: paper, time_to_react: 15}
vehicles:
  - {id: 0, start: {north: 0, east: 0},   waypoints: [{north: 150, east: 0}]}
  - {id: 1, start: {north: 150, east: 1}, waypoints: [{north: 0, east: 1}]}
"""


@pytest.fixture
def scen_file(tmp_path):
    p = tmp_path / "short.yaml"
    p.write_text(SHORT)
    return p


def test_json_has_the_issue_shape(scen_file, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert cli.main([str(scen_file), "--seed", "3", "--json", str(out), "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["scenario"] == "short_head_on" and data["engine"] == "fast" and data["seed"] == 3
    assert data["params"] == {"preset": "paper", "time_to_react": 15.0}
    assert isinstance(data["min_separation_m"], float) and isinstance(data["loss_of_separation"], bool)
    assert [v["id"] for v in data["vehicles"]] == [0, 1]
    for v in data["vehicles"]:
        assert {"id", "total_time_s", "reference_time_s", "excess_time_s", "min_distance_m", "completed"} <= set(v)
        assert v["completed"] is True
        assert v["excess_time_s"] == pytest.approx(v["total_time_s"] - v["reference_time_s"], abs=0.002)
        assert v["min_distance_m"] == pytest.approx(data["min_separation_m"])
    table = capsys.readouterr().out
    assert "short_head_on" in table and "min separation" in table


def test_set_reaches_the_run(scen_file, tmp_path):
    out = tmp_path / "r.json"
    cli.main([str(scen_file), "--set", "apf.time_to_react=5", "--set", "vehicles.1.v_max=5",
              "--json", str(out), "--quiet", "--no-reference"])
    data = json.loads(out.read_text())
    assert data["params"]["time_to_react"] == 5.0
    assert data["overrides"] == ["apf.time_to_react=5", "vehicles.1.v_max=5"]
    assert data["vehicles"][0]["reference_time_s"] is None


def test_bad_set_is_exit_2_naming_the_key(scen_file, capsys):
    assert cli.main([str(scen_file), "--set", "apf.time_to_react=soon"]) == 2
    err = capsys.readouterr().err
    assert "apf.time_to_react = 'soon'" in err and "short.yaml" in err


def test_sweep_writes_csv_and_plot(scen_file, tmp_path):
    csv_path = tmp_path / "sweep.csv"
    assert cli.main([str(scen_file), "--sweep", "apf.time_to_react=5:15:5", "--csv", str(csv_path), "--quiet"]) == 0
    rows = list(csv.DictReader(csv_path.open()))
    assert [float(r["apf.time_to_react"]) for r in rows] == [5.0, 10.0, 15.0]
    for r in rows:
        assert float(r["min_separation_m"]) > 0
        assert r["excess_time_worst_s"] != ""
        assert r["loss_of_separation"] in ("True", "False")
    assert csv_path.with_suffix(".png").stat().st_size > 1000


def test_bad_sweep_is_exit_2(scen_file, capsys):
    assert cli.main([str(scen_file), "--sweep", "apf.time_to_react=5:1:1"]) == 2
    assert "start <= stop" in capsys.readouterr().err
    assert cli.main([str(scen_file), "--sweep", "apf.nonsense=1:2:1"]) == 2
    assert "apf.nonsense" in capsys.readouterr().err


def test_plot_writes_three_pngs(scen_file, tmp_path):
    d = tmp_path / "plots"
    assert cli.main([str(scen_file), "--plot", str(d), "--quiet", "--no-reference"]) == 0
    for name in ("trajectories.png", "speed.png", "distance.png"):
        assert (d / name).stat().st_size > 1000


def test_strict_exit_1_on_loss_of_separation(tmp_path):
    p = tmp_path / "crash.yaml"
    p.write_text(SHORT.replace("waypoints: [{north: 150, east: 0}]}", "waypoints: [{north: 150, east: 0}], avoid: false}")
                 .replace("east: 1}, waypoints: [{north: 0, east: 1}]}", "east: 0}, waypoints: [{north: 0, east: 0}], avoid: false}"))
    assert cli.main([str(p), "--quiet", "--no-reference"]) == 0
    assert cli.main([str(p), "--quiet", "--no-reference", "--strict"]) == 1


def test_stack_engine_is_dispatched_lazily_with_the_contract(scen_file, tmp_path, monkeypatch):
    calls = []

    def run_scenario(scenario, seed, *, progress=None):
        calls.append((scenario.name, seed, scenario.reference().vehicles[0].avoid))
        r = fast.run(scenario, seed)
        r.engine = "stack"
        r.reference = fast.run(scenario.reference(), seed)
        return r

    monkeypatch.setitem(sys.modules, "apfd.sim.stack", types.SimpleNamespace(run_scenario=run_scenario))
    import apfd.sim
    monkeypatch.setattr(apfd.sim, "stack", sys.modules["apfd.sim.stack"], raising=False)
    out = tmp_path / "s.json"
    assert cli.main([str(scen_file), "--engine", "stack", "--seed", "4", "--json", str(out), "--quiet"]) == 0
    assert calls == [("short_head_on", 4, False)]  # one call: the stack flies the reference itself
    data = json.loads(out.read_text())
    assert data["engine"] == "stack" and data["vehicles"][0]["reference_time_s"] > 0
