"""apfd-replay: run the core again over recorded flights.

Two kinds of input:

* **apfd flight logs** (``*.jsonl`` or ``*.msgpack`` from ``log.dir``, ``/var/log/apfd`` on the Pi). Every
  tick record holds everything :func:`apfd.core.tick.step` saw, so re-running it with the
  recorded parameters must give every recorded command bit for bit (``bit_exact``); the
  first tick where it does not is reported with what differs. With ``--set apf.KEY=VALUE``
  the same inputs are run through other parameters: what apfd *would have commanded*
  (the counterfactual), an open-loop what-if: the vehicle did not fly it, so the positions
  stay the recorded ones while the controller's own memory (rate limit, tie-break sides)
  and mission progress follow the counterfactual commands.
* **ArduPilot telemetry logs** (``*.tlog``) of vehicles flown without apfd: see
  :mod:`apfd.replay.tlog`.

Several flight logs are either the rotated parts of one run (same file stem, ``.1``, ``.2``
... suffixes: concatenated in order) or the runs of several vehicles (one report each).

The package: :mod:`apfd.replay.flights` (group and re-run flight logs), :mod:`apfd.replay.tlog`
(tlogs), :mod:`apfd.replay.report` (tables, CSV), :mod:`apfd.replay.plots`; this module is the
command. Exit codes: 0 replayed (and bit-exact where no ``--set`` was given), 1 a replay was
not bit-exact, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable

from apfd import config as config_mod
from apfd.interrupt import interruptible
from apfd.replay import export, plots, report, tlog
from apfd.replay.flights import ReplayError, counterfactual_params, group_logs, recorded_params, replay_run
from apfd.replay.progress import ProgressBar

EXIT_OK, EXIT_DIVERGED, EXIT_INPUT = 0, 1, 2
LARGE_LOG_BYTES = 20_000_000  # show progress on a non-TTY stderr beyond this much log


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="apfd-replay",
        description="Re-run the apfd core over flight logs (bit-exact check, counterfactual with --set) "
                    "or over ArduPilot .tlog files (what apfd would have commanded).")
    p.add_argument("logs", nargs="+", metavar="LOG", help="apfd flight logs (*.jsonl or *.msgpack, rotated parts "
                   "too) or ArduPilot telemetry logs (*.tlog)")
    p.add_argument("--set", metavar="apf.KEY=VALUE", action="append", default=[],
                   help="counterfactual parameter (validated like the config); repeatable")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON ('-' for stdout)")
    p.add_argument("--plot", metavar="DIR", help="write trajectory, speed and distance PNGs here")
    p.add_argument("--csv", metavar="FILE", help="write one row per tick (recorded vs counterfactual)")
    p.add_argument("--export", metavar="FORMAT", choices=sorted(export.EXPORTERS),
                   help=f"flight logs only: convert instead of replaying; one of {', '.join(sorted(export.EXPORTERS))} "
                        "(tlog: Mission Planner, MAVExplorer, QGC; csv: spreadsheets, pandas)")
    p.add_argument("--output", metavar="PATH", help="with --export: the file (one run) or an existing directory "
                   "(default: <run>.<format> in the current directory)")
    p.add_argument("--target", choices=("none", "last"), default="none",
                   help=".tlog only: the mission target apfd is given (none: hover, so the command "
                        "is pure avoidance; last: each vehicle's final position)")
    p.add_argument("--rate-hz", type=float, default=tlog.RATE_HZ, help=f".tlog only: tick rate (default {tlog.RATE_HZ:g})")
    bar = p.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None,
                     help="always show the progress bar")
    bar.add_argument("--no-progress", dest="progress", action="store_false", help="never show it")
    return p


def _progress_for(args: argparse.Namespace, size_bytes: int) -> ProgressBar:
    if args.progress is not None:
        return ProgressBar(enabled=args.progress)
    enabled = sys.stderr.isatty() or size_bytes >= LARGE_LOG_BYTES
    return ProgressBar(enabled=enabled)


def _say(args: argparse.Namespace) -> Callable[[str], None]:
    """Where the table goes: stdout, or stderr when the JSON goes to stdout."""
    stream = sys.stderr if args.json == "-" else sys.stdout
    return lambda text: print(text, file=stream)


def _write_json(doc: dict, target: str) -> None:
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    if target == "-":
        sys.stdout.write(text)
    else:
        Path(target).write_text(text, encoding="utf-8")


def _outputs(args: argparse.Namespace, doc: dict, say: Callable[[str], None],
             plot: Callable[[Path], list[Path]], write_csv: Callable[[Path], None]) -> None:
    """--plot DIR, --csv FILE, --json FILE (the plots' paths go into the JSON)."""
    if args.plot:
        written = plot(Path(args.plot))
        doc["plots"] = [str(p) for p in written]
        say(f"plots: {', '.join(str(p) for p in written)}")
    if args.csv:
        write_csv(Path(args.csv))
    if args.json:
        _write_json(doc, args.json)


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse before any work an output that cannot be written: its directory must exist."""
    for option, value, is_dir in (("--plot", args.plot, True), ("--json", args.json, False),
                                  ("--csv", args.csv, False)):
        if not value or value == "-":
            continue
        path = Path(value)
        where = path.parent if not (is_dir and path.is_dir()) else path
        if is_dir and path.exists() and not path.is_dir():
            raise ReplayError(f"{option} {value}: exists and is not a directory")
        if not where.is_dir():
            raise ReplayError(f"{option} {value}: directory {where} does not exist")


def run_flightlogs(args: argparse.Namespace, paths: list[str]) -> int:
    runs = group_logs(paths)
    if not runs:
        raise ReplayError("no flight log with a start record among the files given")
    if args.export:
        for res in export.export(runs, args.export, args.output):
            print(f"apfd-replay: wrote {res.path} ({res.ticks} ticks, {res.rows} {'frames' if args.export == 'tlog' else 'rows'})")
        return EXIT_OK
    cf = counterfactual_params(recorded_params(runs[0].start), args.set) if args.set else None
    bar = _progress_for(args, sum(r.size_bytes for r in runs))
    reps = []
    try:
        for run in runs:
            run_cf = counterfactual_params(recorded_params(run.start), args.set) if cf is not None else None
            reps.append(replay_run(run, run_cf, bar))
    finally:
        bar.close()
    for rep in reps:  # nothing replayed is not "not bit-exact" (exit 1): the input is unusable
        if rep.ticks == 0:
            raise ReplayError(f"{rep.run.name}: a start record but no tick records: nothing to replay")
    vehicles = sorted({r.run.vehicle_id for r in reps})
    say = _say(args)
    say(f"apfd-replay: {len(reps)} run(s) of vehicle(s) {', '.join(map(str, vehicles))}")
    for rep in reps:
        say(report.format_run(rep))
    doc = {"tool": "apfd-replay", "source": "flightlog", "set": list(args.set),
           "bit_exact": all(r.bit_exact for r in reps), "runs": [r.summary() for r in reps]}
    _outputs(args, doc, say, lambda d: [p for r in reps for p in plots.plot_run(r, d, plots.plot_prefix(r, reps))],
             lambda path: report.write_flightlog_csv(reps, path))
    return EXIT_OK if doc["bit_exact"] else EXIT_DIVERGED


def run_tlogs(args: argparse.Namespace, paths: list[str]) -> int:
    """``apfd-replay FILE.tlog ...``: what apfd would have commanded (see :mod:`apfd.replay.tlog`)."""
    sets = list(args.set)
    base = config_mod.ApfConfig()
    cf = counterfactual_params(base.params(), sets)  # the daemon's defaults, then --set
    size = sum(Path(p).stat().st_size for p in paths if Path(p).is_file())
    bar = _progress_for(args, size)
    try:
        doc, tracks, g, reps = tlog.analyse(paths, cf.params, sets, args.target, args.rate_hz, cf.avoid,
                                            on_progress=lambda frac, label: bar.update(frac, 1.0, label))
    except tlog.TlogError as exc:
        raise ReplayError(str(exc)) from None
    finally:
        bar.close()
    say = _say(args)
    say(report.format_tlog(doc))
    for gap in doc["time_gaps"]:
        say(f"note: a time gap of {gap['skipped_s']:.0f} s after Unix time {gap['after_unix_s']:.1f} "
            f"was skipped (shortened to {tlog.KEPT_GAP_S:g} s): gaps over {tlog.MAX_GAP_S:g} s are not flown")
    _outputs(args, doc, say, lambda d: plots.plot_tlog(g, tracks, reps, d), lambda path: report.write_tlog_csv(reps, path))
    return EXIT_OK


@interruptible("apfd-replay")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    tlogs = [p for p in args.logs if p.lower().endswith(".tlog")]
    logs = [p for p in args.logs if not p.lower().endswith(".tlog")]
    try:
        check_outputs(args)
        if tlogs and logs:
            raise ReplayError("give either apfd flight logs or .tlog files, not both at once")
        if tlogs:
            if args.export:
                raise ReplayError("--export converts apfd flight logs (*.jsonl, *.msgpack); a .tlog is already a tlog")
            return run_tlogs(args, tlogs)
        return run_flightlogs(args, logs)
    except ReplayError as exc:
        print(f"apfd-replay: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
