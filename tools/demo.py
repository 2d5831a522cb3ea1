#!/usr/bin/env python3
"""`make demo`: two fake ArduCopters, two real apfd daemons, a head-on in real time.

Starts one `apfd-fakeap` and one `apfd` per vehicle of configs/demo/head_on.yaml (with the
shared daemon settings of configs/demo/apfd.yaml), plus the same pair with avoidance off
for the reference times, all at once. Prints per vehicle the total time (airborne ->
landed), the minimum true distance to the other vehicle and the excess time; writes the
flight logs, summary.json and PNGs to out/demo/. Exit status: 0 all landed and separation
kept; 1 a daemon failed or a vehicle did not land; 3 separation fell below 15 m.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import yaml

from apfd.sim import metrics, plots, scenario, stack
from apfd.interrupt import interruptible


@interruptible("demo")
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config-dir", default="configs/demo", type=Path)
    p.add_argument("--out", default="out/demo", type=Path)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario override, e.g. apf.preset=paper")
    args = p.parse_args(argv)

    scen = scenario.load(args.config_dir / "head_on.yaml", tuple(args.set))
    base = yaml.safe_load((args.config_dir / "apfd.yaml").read_text()) or {}
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    say = lambda s: print(s, flush=True)  # noqa: E731
    say(f"apfd demo: {scen.description or scen.name}, preset {scen.preset}")
    say("starting 2 fake autopilots + 2 apfd daemons (and the avoidance-off reference pair);"
        f" takeoff, then the mission starts in {stack.TAKEOFF_ALLOWANCE_S:.0f} s and takes about 90 s")
    t0 = time.monotonic()
    result = stack.run_scenario(scen, seed=0, progress=say, out_dir=args.out / "run", base_config=base)
    report = metrics.evaluate(result, result.reference, scen.separation_m, params=scen.apf)
    pngs = plots.plot_run(result, args.out, scen.separation_m, label=f"stack, preset {scen.preset}")
    (args.out / "summary.json").write_text(json.dumps(report.to_json(), indent=2))

    say("")
    say(f"{'vehicle':>7}  {'total time':>10}  {'reference':>9}  {'excess':>7}  {'min distance':>12}  landed")
    for v in report.vehicles:
        say(f"{v.id:>7}  {_s(v.total_time_s, 's'):>10}  {_s(v.reference_time_s, 's'):>9}  "
            f"{_s(v.excess_time_s, 's'):>7}  {_s(v.min_distance_m, 'm'):>12}  {'yes' if v.completed else 'NO'}")
    say("")
    failed = result.info.get("failed_daemons") or {}
    status = 0
    if failed or not all(v.completed for v in report.vehicles):
        say(f"FAILED: daemons with a non-zero exit {failed or '-'}; see {args.out / 'run'}")
        status = 1
    elif report.loss_of_separation:
        say(f"LOSS OF SEPARATION: the vehicles came within {report.min_separation_m:.1f} m "
            f"(< {scen.separation_m:.0f} m)")
        status = 3
    else:
        say(f"separation kept: closest approach {report.min_separation_m:.1f} m (>= {scen.separation_m:.0f} m)")
    say(f"flight logs: {args.out / 'run'}/avoid/flightlogs-*/   plots: {', '.join(str(p) for p in pngs)}")
    say(f"done in {time.monotonic() - t0:.0f} s")
    return status


def _s(x: float | None, unit: str) -> str:
    return "-" if x is None else f"{x:.1f} {unit}"


if __name__ == "__main__":
    sys.exit(main())
