"""Issue 4: the fast engine predicts the full stack. Scenario A, test case #1 (the paper's
head-on, timeToReact 15 s, paper preset): minimum separation within 10 %, excess time
within 1.5 s. One real-time stack run (both groups, avoiding and reference, fly at once).

The paper's close encounter is sensitive to the phase of the daemons' timers (beacon, tick,
telemetry), which a real stack run draws at random; the fast engine draws them from its
seed (docs/paper-reproduction.md shows two clusters, near 20 m and near 23.5 m, over ten
seeds). So the stack run must agree with the fast engine run of at least one of ten seeds,
on both numbers at once: it is one of the outcomes the fast engine predicts.
"""

from pathlib import Path

import pytest

from apfd.sim import fast, metrics, scenario, stack

REPO = Path(__file__).resolve().parents[1]
SEEDS = range(10)


@pytest.mark.slow
def test_fast_and_stack_agree_on_scenario_a_case_1(tmp_path):
    scen = scenario.load(REPO / "configs" / "scenarios" / "head_on.yaml", ("apf.time_to_react=15",))
    fast_reps = [metrics.evaluate(fast.run(scen, s), fast.run(scen.reference(), s), scen.separation_m)
                 for s in SEEDS]
    res = stack.run_scenario(scen, 0, out_dir=tmp_path, start_delay_s=25)
    assert res.info["failed_daemons"] == {} and res.reference.info["failed_daemons"] == {}
    stack_rep = metrics.evaluate(res, res.reference, scen.separation_m)
    assert all(v.completed for v in stack_rep.vehicles)

    def agrees(f: metrics.Report) -> bool:
        sep_ok = abs(stack_rep.min_separation_m - f.min_separation_m) <= 0.10 * f.min_separation_m
        excess_ok = all(fv.id == sv.id and abs(sv.excess_time_s - fv.excess_time_s) <= 1.5
                        for fv, sv in zip(f.vehicles, stack_rep.vehicles))
        return sep_ok and excess_ok

    assert any(agrees(f) for f in fast_reps), (
        stack_rep.min_separation_m, [v.excess_time_s for v in stack_rep.vehicles],
        [(f.min_separation_m, [v.excess_time_s for v in f.vehicles]) for f in fast_reps])
