"""run_many's limit_from: a run's time limit from another run's touchdowns, known only when
that run ends in the same batch (the Monte Carlo's presets and their off run). Each result
must be fast.run's with the limit the rule gives on the fast engine's own reference run."""

from pathlib import Path

import pytest

from apfd.mc import model as mc_model
from apfd.mc.runner import flown
from apfd.mc.sampling import encounter
from apfd.sim import batch, fast

REPO = Path(__file__).resolve().parents[1]
FIELDS = ("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "airborne", "wp_reached")


def _same(a, b) -> bool:
    return (a.sim_time_s == b.sim_time_s and a.tracks.keys() == b.tracks.keys()
            and all(getattr(a.tracks[v], f) == getattr(b.tracks[v], f) for v in a.tracks for f in FIELDS)
            and all(a.tracks[v].t_landed_s == b.tracks[v].t_landed_s for v in a.tracks))


def _runs():
    """(scenario, seed, rule or None, source index): encounters 7, 9 and 1 of the default model
    fly longer with preset safe than off + 20 s (so the limit cuts them), 3 with a limit that
    falls before its reference has ended, 4 with the default limit."""
    m = mc_model.load(REPO / "configs/mc/default.yaml")
    plus_20 = lambda landed: max(t for t in landed.values() if t is not None) + 20.0  # noqa: E731
    out = []
    for i, rule in ((7, plus_20), (9, plus_20), (1, plus_20), (3, lambda landed: 1.0), (4, lambda landed: None)):
        e = encounter(m, 7, i)
        out.append((flown(e.scenario, "off"), e.seed, None, None))
        out.append((flown(e.scenario, "safe"), e.seed, rule, len(out) - 1))
    return out


@pytest.mark.parametrize("hand_off", [False, True, "mid-flight"])  # True: too few runs, all on the fast engine
def test_limits_from_a_reference_in_the_same_batch_are_the_fast_engines(hand_off, monkeypatch):
    runs = _runs()
    if hand_off == "mid-flight":  # every run handed over at 40 s, before the references end
        monkeypatch.setattr(batch, "MIN_BATCH_RUNS", 1)
        monkeypatch.setattr(batch, "HAND_OFF_VEHICLES", 10**6)
        monkeypatch.setattr(batch, "HAND_OFF_AFTER_S", 40.0)
    got = batch.run_many([s for s, _, _, _ in runs], [z for _, z, _, _ in runs], hand_off=hand_off,
                         limit_from=[None if r is None else (src, r) for _, _, r, src in runs])
    want = []
    for scen, seed, rule, src in runs:
        limit = None if rule is None else rule(batch._landed(want[src]))
        want.append(fast.run(scen, seed, max_time_s=limit))
    for g, w in zip(got, want):
        assert _same(g, w)
        assert g.info["limit_s"] == w.info["limit_s"] and g.info["timed_out"] == w.info["timed_out"]
    cut = [g.info["timed_out"] for (_, _, r, _), g in zip(runs, got) if r is not None]
    assert cut[:3] == [True] * 3 and not cut[4]  # the limits from the references cut the three
    assert got[7].sim_time_s == 1.0
    assert got[7].info.get("flown_by") == "fast"  # it had flown past the limit: flown again
    if hand_off == "mid-flight":
        assert all(g.info.get("handed_over_s") == 40.0 for i, g in enumerate(got) if i != 7)


def test_limit_from_is_checked():
    (s0, z0, _, _), (s1, z1, _, _) = _runs()[:2]
    with pytest.raises(ValueError, match="no rule"):
        batch.run_many([s0, s1], [z0, z1], limit_from=[(1, lambda landed: None), (0, lambda landed: None)])
    with pytest.raises(ValueError, match="no max_time_s"):
        batch.run_many([s0, s1], [z0, z1], max_time_s=[None, 50.0], limit_from=[None, (0, lambda landed: None)])
