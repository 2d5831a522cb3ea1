"""The worst Monte Carlo encounters of the safety case (configs/mc/worst/, written by
tools/safety_case) as regression tests: each scenario file, flown the way apfd-sim flies it,
reproduces the Monte Carlo's own run of that encounter exactly (the file is the encounter), and
the preset does no worse on it than when the report was made."""

import json
from pathlib import Path

import pytest

from apfd.mc import model as model_mod, runner
from apfd.sim import scenario
from apfd.sim.cli import evaluate_pair, run_pair

REPO = Path(__file__).resolve().parents[1]
WORST = REPO / "configs/mc/worst"
INDEX = json.loads((WORST / "index.json").read_text())
ENTRIES = INDEX["encounters"]


def test_the_report_wrote_its_worst_encounters():
    assert len(ENTRIES) >= 20
    assert all((WORST / e["file"]).exists() for e in ENTRIES)


@pytest.mark.slow
@pytest.mark.parametrize("entry", ENTRIES, ids=[e["file"] for e in ENTRIES])
def test_worst_encounter_reruns_exactly_and_has_not_regressed(entry):
    scen = scenario.load(WORST / entry["file"])
    assert scen.preset == entry["preset"]
    result, ref = run_pair(scen, entry["seed"])
    rep = evaluate_pair(scen, result, ref)
    model = model_mod.from_dict(INDEX["model_document"], INDEX["model"])
    (row,) = runner.run_encounter(model, INDEX["seed"], entry["encounter"], [entry["preset"]])
    assert round(rep.min_separation_m, 3) == row["min_sep_all_m"]  # apfd-sim: every pair
    assert rep.loss_of_separation == (row["min_sep_all_m"] < scen.separation_m)
    resolved = entry["deadlock"] and not row["deadlock"]
    if entry["why"] == "closest" and not resolved:
        assert row["min_sep_m"] >= entry["min_sep_m"] - 0.5, "closer than when the safety case was made"
    else:  # listed for its deadlock, or its deadlock resolved: it must not trade it for a LoS
        assert not row["los"] or entry["los"], "a deadlock encounter now loses separation"
    if not entry["deadlock"]:
        assert not row["deadlock"], "deadlocks now"
