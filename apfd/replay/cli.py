"""apfd-replay: run the core again over recorded flights.

Two kinds of input:

* **apfd flight logs** (``*.jsonl`` from ``log.dir``, ``/var/log/apfd`` on the Pi). Every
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

Public API: :func:`group_logs`, :func:`replay_run`, :func:`counterfactual_params`,
:func:`recorded_params`, :func:`diff_paths`, :func:`main`. Exit codes: 0 replayed (and
bit-exact where no ``--set`` was given), 1 a replay was not bit-exact, 2 bad input.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import re
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence, TextIO

from apfd import config as config_mod
from apfd.core import tick
from apfd.core.apf import ApfParams, ControllerMemory, Target
from apfd.core.mission import Mission, Progress
from apfd.core.presets import make_params
from apfd.core.supervisor import COMMANDING

EXIT_OK, EXIT_DIVERGED, EXIT_INPUT = 0, 1, 2
COMMANDING_STATES = frozenset(s.value for s in COMMANDING)
LARGE_LOG_BYTES = 20_000_000  # show progress on a non-TTY stderr beyond this much log
NAMED_PARAMS = ("v_max", "d0", "ds", "alpha", "time_to_react")  # apf.X keys of the config
MAX_DIFF_PATHS = 8
_PART_RE = re.compile(r"^(?P<stem>.+?)(?:\.(?P<part>\d+))?\.jsonl$")


class ReplayError(Exception):
    """Input the replay cannot use (missing start record, bad --set, unknown parameters)."""


# ---------------------------------------------------------------------------------------
# Progress on stderr

class ProgressBar:
    """A plain text bar on stderr: redrawn in place on a TTY, a line per 10 % otherwise."""

    def __init__(self, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_draw_s = 0.0
        self._last_decile = -1
        self._label = ""

    def update(self, done: float, total: float, label: str) -> None:
        if not self.enabled or total <= 0:
            return
        frac = max(0.0, min(1.0, done / total))
        if self.tty:
            now = time.monotonic()
            if now - self._last_draw_s < 0.1 and frac < 1.0:
                return
            self._last_draw_s = now
            width = 30
            bar = "#" * int(frac * width)
            self.stream.write(f"\r{label[:40]:<40} [{bar:<{width}}] {frac * 100:5.1f}%")
            self.stream.flush()
        else:
            decile = int(frac * 10)
            if decile != self._last_decile or label != self._label:
                self._last_decile, self._label = decile, label
                self.stream.write(f"{label}: {decile * 10}%\n")
                self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------------------------------
# Reading and grouping flight logs

@dataclass
class LogFile:
    path: Path
    stem: str  # the run's file stem: every rotated part shares it
    part: int  # 0 = the first file (no suffix), then .1, .2, ...
    start: dict | None  # the "start" record, in the first file only
    size_bytes: int


@dataclass
class RunLog:
    """One daemon process's log: its files in order and its start record."""

    name: str
    vehicle_id: int
    files: list[LogFile]
    start: dict

    @property
    def size_bytes(self) -> int:
        return sum(f.size_bytes for f in self.files)


@dataclass
class ReadCounts:
    torn_lines: int = 0  # incomplete last line (SIGKILL, power cut): skipped
    garbled_lines: int = 0  # a complete line that is not JSON: skipped


def _first_record(path: Path) -> dict | None:
    with open(path, "rb") as f:
        raw = f.readline()
    if not raw.endswith(b"\n"):
        return None
    try:
        rec = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return rec if isinstance(rec, dict) else None


def scan_file(path: str | Path) -> LogFile:
    p = Path(path)
    if not p.is_file():
        raise ReplayError(f"{p}: no such file")
    m = _PART_RE.match(p.name)
    stem, part = (m.group("stem"), int(m.group("part") or 0)) if m else (p.stem, 0)
    first = _first_record(p)
    start = first if first is not None and first.get("kind") == "start" else None
    return LogFile(p, stem, part, start, p.stat().st_size)


def group_logs(paths: Sequence[str | Path]) -> list[RunLog]:
    """Flight log files -> runs: rotated parts joined in order, one run per daemon process.

    A file that opens with a ``start`` record begins a run; a file without one is a later
    part of the run whose first file has the same stem (``apfd-ID-STAMP-PID``). Raises
    :class:`ReplayError` for a part whose first file is missing.
    """
    files: dict[Path, LogFile] = {}
    for path in paths:
        lf = scan_file(path)
        files.setdefault(lf.path.resolve(), lf)  # the same file given twice counts once
    heads: dict[str, LogFile] = {}
    for lf in files.values():
        if lf.start is not None:
            if lf.stem in heads:
                raise ReplayError(f"{lf.path} and {heads[lf.stem].path}: two start records for run {lf.stem}")
            heads[lf.stem] = lf
    runs: dict[str, RunLog] = {}
    for stem, head in heads.items():
        vid = head.start.get("vehicle_id")
        if not isinstance(vid, int):
            raise ReplayError(f"{head.path}: start record has no vehicle_id")
        runs[stem] = RunLog(stem, vid, [head], head.start)
    for lf in sorted(files.values(), key=lambda f: (f.stem, f.part)):
        if lf.start is not None:
            continue
        run = runs.get(lf.stem)
        if run is None:
            hint = "" if lf.part else " (empty, torn or not an apfd flight log?)"
            raise ReplayError(
                f"{lf.path}: no start record{hint}; the first file of this run ({lf.stem}.jsonl) "
                "holds the parameters: give it too")
        run.files.append(lf)
    for run in runs.values():
        run.files.sort(key=lambda f: f.part)
    return sorted(runs.values(), key=lambda r: (r.vehicle_id, r.name))


def iter_records(run: RunLog, counts: ReadCounts,
                 on_bytes: Callable[[int], None] | None = None) -> Iterator[tuple[dict, Path, int]]:
    """(record, file, line number) for every complete record of the run, parts in order.

    Like :func:`apfd.shell.flightlog.read` (a torn last line or a garbled line is skipped), but
    counted, and with where each record came from for the report.
    """
    done = 0
    for lf in run.files:
        with open(lf.path, "rb") as f:
            for lineno, raw in enumerate(f, 1):
                done += len(raw)
                if on_bytes is not None and lineno % 256 == 0:
                    on_bytes(done)
                if not raw.endswith(b"\n"):
                    counts.torn_lines += 1
                    break
                try:
                    rec = json.loads(raw)
                except (json.JSONDecodeError, UnicodeDecodeError):
                    counts.garbled_lines += 1
                    continue
                if isinstance(rec, dict):
                    yield rec, lf.path, lineno
    if on_bytes is not None:
        on_bytes(done)


# ---------------------------------------------------------------------------------------
# Parameters: as recorded, and with --set

def missing_params(start: dict) -> list[str]:
    """Parameters this apfd has that the log does not record (an older log): defaults used."""
    raw = start.get("params")
    names = [f.name for f in dataclasses.fields(ApfParams)]
    return [n for n in names if isinstance(raw, dict) and n not in raw]


def recorded_params(start: dict) -> ApfParams:
    """The controller parameters the flight ran with, from its start record.

    A parameter the log lacks (the log is older than this apfd) takes its default; the
    replay reports it (``params_missing_in_log``): bit-exactness then holds only if the
    default does what the older version did.
    """
    raw = start.get("params")
    if not isinstance(raw, dict):
        raise ReplayError("start record has no controller parameters (params)")
    names = {f.name for f in dataclasses.fields(ApfParams)}
    unknown = sorted(set(raw) - names)
    if unknown:
        raise ReplayError(f"the log's controller parameters {unknown} are unknown to this apfd version: "
                          "replay with the apfd version that flew it")
    return ApfParams(**raw)


def _config_base(params: ApfParams) -> dict[str, Any]:
    """The ``apf:`` config section that gives ``params``: its preset, then what differs."""
    preset_values = dataclasses.asdict(make_params(params.preset))
    section: dict[str, Any] = {"preset": params.preset}
    overrides: dict[str, Any] = {}
    for key, value in dataclasses.asdict(params).items():
        if key == "preset" or preset_values.get(key) == value:
            continue
        if key in NAMED_PARAMS:
            section[key] = value  # named keys, so that --set apf.KEY replaces them
        else:
            overrides[key] = value
    if overrides:
        section["overrides"] = overrides
    return section


@dataclass(frozen=True)
class Counterfactual:
    params: ApfParams
    avoid: bool = True  # False: neighbours dropped, as the daemon does with apf.avoid false
    sets: tuple[str, ...] = ()

    def changed(self, recorded: ApfParams) -> dict[str, list[Any]]:
        """Parameter -> [recorded, counterfactual] for every parameter that differs."""
        a, b = dataclasses.asdict(recorded), dataclasses.asdict(self.params)
        return {k: [a[k], b[k]] for k in a if a[k] != b[k]}


def counterfactual_params(recorded: ApfParams, sets: Sequence[str]) -> Counterfactual:
    """Apply ``--set apf.KEY=VALUE`` to the recorded parameters, validated like a config.

    ``apf.preset=NAME`` switches preset and keeps every value the flight's config set
    explicitly (the recorded values that differ from the recorded preset's). Only ``apf.*``
    keys are accepted: the rest of a flight (positions, times, mission) is fixed by the log.
    """
    problems: list[str] = []
    usable: list[str] = []
    for s in sets:
        key = s.partition("=")[0].strip()
        if "=" not in s or not key:
            problems.append(f"--set {s!r}: expected apf.KEY=VALUE")
        elif not key.startswith("apf."):
            problems.append(f"--set {s!r}: only apf.* keys can change in a replay "
                            "(positions, times and the mission are what the log recorded)")
        elif key == "apf.rate_hz":
            problems.append(f"--set {s!r}: the tick rate cannot change in a replay: the inputs "
                            "were recorded at the flight's rate")
        else:
            usable.append(s)
    cfg = None
    try:
        cfg = config_mod.from_dict({"apf": _config_base(recorded)}, "--set", tuple(usable))
    except config_mod.ConfigError as exc:
        problems += exc.problems
    if problems or cfg is None:
        raise ReplayError("\n".join(problems))
    return Counterfactual(cfg.apf.params(), cfg.apf.avoid, tuple(sets))


def plan_from(origin: dict, start: dict) -> Mission:
    """The mission the daemon flew: the origin record's NED waypoints, the start's radius."""
    wps = origin.get("waypoints")
    if not isinstance(wps, list):
        raise ReplayError("origin record has no waypoints")
    radius = (start.get("mission") or {}).get("arrival_radius_m")
    if not isinstance(radius, (int, float)):
        raise ReplayError("start record has no mission.arrival_radius_m")
    return Mission(tuple(Target(*map(float, w)) for w in wps), radius)


# ---------------------------------------------------------------------------------------
# Comparison

def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True  # a recorded NaN (e.g. a vertically ignored neighbour) replays as NaN
    return a == b


def diff_paths(recorded: Any, replayed: Any, path: str = "") -> list[str]:
    """Where two output records differ: paths like ``command``, ``diag.neighbors[0].repulsion``.

    Leaves compare with ``==`` (NaN equals NaN); lists and tuples alike.
    """
    if isinstance(recorded, dict) and isinstance(replayed, dict):
        out: list[str] = []
        for key in list(recorded) + [k for k in replayed if k not in recorded]:
            sub = f"{path}.{key}" if path else str(key)
            if key not in recorded or key not in replayed:
                out.append(sub)
            else:
                out += diff_paths(recorded[key], replayed[key], sub)
        return out
    if isinstance(recorded, (list, tuple)) and isinstance(replayed, (list, tuple)):
        if len(recorded) != len(replayed):
            return [path]
        if all(not isinstance(x, (dict, list, tuple)) for x in recorded):
            return [] if all(_same(x, y) for x, y in zip(recorded, replayed)) else [path]
        out = []
        for i, (x, y) in enumerate(zip(recorded, replayed)):
            out += diff_paths(x, y, f"{path}[{i}]")
        return out
    return [] if _same(recorded, replayed) else [path]


# ---------------------------------------------------------------------------------------
# The replay of one run

@dataclass
class Divergence:
    tick: int  # index among the run's tick records, from 0
    t_s: float  # the tick's recorded time (the daemon's monotonic clock)
    t_rel_s: float  # since the run's first tick
    file: str
    line: int
    recorded: list[float] | None
    replayed: list[float] | None
    differs: list[str]
    utc: str | None = None  # wall-clock time of the tick (from the start record), for people

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class NeighborStats:
    id: int
    kind: str
    ticks: int = 0
    min_distance_m: float = math.inf  # horizontal (what the controller uses)
    t_min_s: float | None = None
    state_at_min: str | None = None
    min_distance_3d_m: float = math.inf
    min_distance_in_control_m: float = math.inf  # only while apfd was in control (avoiding)

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "ticks": self.ticks,
                "min_distance_m": _r(self.min_distance_m), "t_min_s": _r(self.t_min_s),
                "state_at_min": self.state_at_min, "min_distance_3d_m": _r(self.min_distance_3d_m),
                "min_distance_in_control_m": _r(self.min_distance_in_control_m)}


@dataclass
class Series:
    """Per-tick values kept for plots and the CSV (compact: floats and small tuples)."""

    t_rel_s: list[float] = field(default_factory=list)
    state: list[str] = field(default_factory=list)
    own: list[tuple[float, float, float, float, float]] = field(default_factory=list)  # n, e, d, vn, ve
    recorded: list[tuple[float, float, float]] = field(default_factory=list)
    replayed: list[tuple[float, float, float]] = field(default_factory=list)
    exact: list[bool] = field(default_factory=list)
    counterfactual: list[tuple[float, float, float]] = field(default_factory=list)
    rec_avoiding: list[bool] = field(default_factory=list)
    cf_avoiding: list[bool] = field(default_factory=list)
    # neighbour id -> (t_rel_s, north_m, east_m, horizontal distance m)
    neighbors: dict[int, list[tuple[float, float, float, float]]] = field(default_factory=dict)


@dataclass
class RunReplay:
    run: RunLog
    params: ApfParams
    counterfactual: Counterfactual | None
    plan: Mission | None = None
    ticks: int = 0
    divergent_ticks: int = 0
    first_divergence: Divergence | None = None
    chain_breaks: int = 0  # recorded memory/progress that the previous tick does not explain
    counts: ReadCounts = field(default_factory=ReadCounts)
    neighbors: dict[int, NeighborStats] = field(default_factory=dict)
    period_s: float = 0.1
    duration_s: float = 0.0
    in_control_ticks: int = 0
    rec_avoiding_ticks: int = 0
    cf_avoiding_ticks: int = 0
    cf_changed_ticks: int = 0
    cf_first_change: Divergence | None = None
    cf_max_diff_m_s: float = 0.0
    cf_t_max_diff_s: float | None = None
    cf_avoiding_intervals: list[tuple[float, float]] = field(default_factory=list)
    rec_avoiding_intervals: list[tuple[float, float]] = field(default_factory=list)
    replay_wall_s: float = 0.0
    stop: dict | None = None
    series: Series = field(default_factory=Series)

    @property
    def bit_exact(self) -> bool:
        return self.ticks > 0 and self.divergent_ticks == 0 and self.chain_breaks == 0

    def summary(self) -> dict[str, Any]:
        """The JSON form of this run's replay (see docs/replay.md)."""
        cf = None
        if self.counterfactual is not None:
            cf = {
                "set": list(self.counterfactual.sets),
                "changed_params": self.counterfactual.changed(self.params),
                "avoid": self.counterfactual.avoid,
                "changed_ticks": self.cf_changed_ticks,
                "first_change": self.cf_first_change.to_json() if self.cf_first_change else None,
                "max_command_diff_m_s": _r(self.cf_max_diff_m_s),
                "t_max_command_diff_s": _r(self.cf_t_max_diff_s),
                "avoiding_ticks": self.cf_avoiding_ticks,
                "avoiding_s": _r(self.cf_avoiding_ticks * self.period_s),
                "avoiding_intervals_s": [[_r(a), _r(b)] for a, b in self.cf_avoiding_intervals],
            }
        return {
            "source": "flightlog",
            "run": self.run.name,
            "vehicle_id": self.run.vehicle_id,
            "files": [str(f.path) for f in self.run.files],
            "mode": self.run.start.get("mode"),
            "params": dataclasses.asdict(self.params),
            "params_missing_in_log": missing_params(self.run.start),
            "mission": None if self.plan is None else {
                "waypoints": [[w.north_m, w.east_m, w.down_m] for w in self.plan.waypoints],
                "arrival_radius_m": self.plan.arrival_radius_m},
            "ticks": self.ticks,
            "duration_s": _r(self.duration_s),
            "tick_period_s": _r(self.period_s, 4),
            "torn_lines": self.counts.torn_lines,
            "garbled_lines": self.counts.garbled_lines,
            "bit_exact": self.bit_exact,
            "divergent_ticks": self.divergent_ticks,
            "chain_breaks": self.chain_breaks,
            "first_divergence": self.first_divergence.to_json() if self.first_divergence else None,
            "in_control_s": _r(self.in_control_ticks * self.period_s),
            "avoiding_ticks": self.rec_avoiding_ticks,
            "avoiding_s": _r(self.rec_avoiding_ticks * self.period_s),
            "avoiding_intervals_s": [[_r(a), _r(b)] for a, b in self.rec_avoiding_intervals],
            "neighbors": [n.to_json() for _, n in sorted(self.neighbors.items())],
            "counterfactual": cf,
            "final_state": None if self.stop is None else self.stop.get("state"),
            "replay_ticks_per_s": _r(self.ticks / self.replay_wall_s, 0) if self.replay_wall_s > 0 else None,
        }


def _r(x: Any, nd: int = 3) -> Any:
    if isinstance(x, float):
        return round(x, nd) if math.isfinite(x) else None
    return x


def _cmd(out_record: dict) -> list[float] | None:
    c = out_record.get("command") if isinstance(out_record, dict) else None
    return list(c) if isinstance(c, list) else None


def _avoiding(out_record: dict) -> bool:
    diag = out_record.get("diag") or {}
    return any(n.get("gated_in") for n in diag.get("neighbors") or ())


def _intervals(flags: list[bool], t: list[float], period_s: float) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    begin = None
    for i, f in enumerate(flags):
        if f and begin is None:
            begin = t[i]
        if begin is not None and (not f or i == len(flags) - 1):
            end = t[i] if not f else t[i] + period_s
            out.append((begin, end))
            begin = None
    return out


def _utc(start: dict, t_s: float) -> str | None:
    wall, mono = start.get("wall_time_s"), start.get("t_s")
    if not isinstance(wall, (int, float)) or not isinstance(mono, (int, float)):
        return None
    unix = wall + (t_s - mono)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(unix)) + f".{int(unix % 1 * 1000):03d}Z"


def replay_run(run: RunLog, cf: Counterfactual | None = None, progress: ProgressBar | None = None,
               keep_series: bool = True) -> RunReplay:
    """Re-run :func:`apfd.core.tick.step` over every tick of ``run``; with ``cf``, the what-if too.

    Bit-exact check: each tick's recorded input through the recorded parameters must give
    the recorded output record exactly, and where the daemon kept the tick's memory and
    progress (it does while it commands: the next tick's memory then carries this tick's
    time) the next tick's recorded memory and progress must be the replayed ones.

    Counterfactual: the recorded own and neighbour states, the counterfactual parameters,
    and the counterfactual memory and progress carried forward wherever the daemon carried
    its own.
    """
    params = recorded_params(run.start)
    rep = RunReplay(run, params, cf)
    ser = rep.series
    plan: Mission | None = None
    t0: float | None = None
    prev: tuple[tick.TickInput, tick.TickOutput] | None = None  # previous tick, replayed
    cf_memory, cf_progress = ControllerMemory(), Progress()
    cf_held = (cf_memory, cf_progress)  # the counterfactual state the last tick started from
    cf_started = False
    intervals: list[float] = []
    last_t: float | None = None
    total = run.size_bytes
    label = f"replaying {run.name}"
    on_bytes = (lambda done: progress.update(done, total, label)) if progress is not None else None
    wall0 = time.perf_counter()
    for rec, path, lineno in iter_records(run, rep.counts, on_bytes):
        kind = rec.get("kind")
        if kind == "origin":
            plan = plan_from(rec, run.start)
            rep.plan = plan
            continue
        if kind == "stop":
            rep.stop = rec
            continue
        if kind != "tick":
            continue
        if plan is None:
            raise ReplayError(f"{path}:{lineno}: tick before the origin record")
        try:
            inp = tick.input_from_record(rec)
            rec_out = rec["out"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ReplayError(f"{path}:{lineno}: not a valid tick record ({exc!r})") from None
        index = rep.ticks
        rep.ticks += 1
        if t0 is None:
            t0 = inp.t_s
        if last_t is not None:
            intervals.append(inp.t_s - last_t)
        last_t = inp.t_s
        t_rel = inp.t_s - t0
        state = rec.get("state", "")

        # The daemon carried the previous tick's memory and progress forward iff the
        # memory it fed this tick carries the previous tick's time (compute() always
        # stamps it), so the chain can be checked and the counterfactual can follow it.
        carried = prev is not None and inp.memory.last_t_s == prev[0].t_s
        if carried and (inp.memory != prev[1].memory or inp.progress != prev[1].progress):
            rep.chain_breaks += 1
            if rep.first_divergence is None:
                which = [n for n, a, b in (("input.memory", inp.memory, prev[1].memory),
                                           ("input.progress", inp.progress, prev[1].progress)) if a != b]
                rep.first_divergence = Divergence(index, inp.t_s, t_rel, str(path), lineno, None, None, which,
                                                  _utc(run.start, inp.t_s))
        elif prev is not None and not carried and (inp.memory != prev[0].memory or inp.progress != prev[0].progress):
            rep.chain_breaks += 1  # changed, yet not by the previous tick
            if rep.first_divergence is None:
                rep.first_divergence = Divergence(index, inp.t_s, t_rel, str(path), lineno, None, None,
                                                  ["input.memory"], _utc(run.start, inp.t_s))

        out = tick.step(inp, plan, params, run.vehicle_id)
        out_rec = tick.output_record(out)
        differs = diff_paths(rec_out, out_rec)
        exact = not differs
        if not exact:
            rep.divergent_ticks += 1
            if rep.first_divergence is None:
                rep.first_divergence = Divergence(index, inp.t_s, t_rel, str(path), lineno, _cmd(rec_out),
                                                  out_rec["command"], differs[:MAX_DIFF_PATHS],
                                                  _utc(run.start, inp.t_s))
        prev = (inp, out)
        rec_cmd = _cmd(rec_out) or [math.nan] * 3
        rec_avoid = _avoiding(rec_out)
        in_control = state in COMMANDING_STATES
        if in_control:
            rep.in_control_ticks += 1
            rep.rec_avoiding_ticks += rec_avoid

        cf_cmd = rec_cmd
        cf_avoid = rec_avoid
        if cf is not None:
            if not cf_started:
                cf_memory, cf_progress, cf_started = inp.memory, inp.progress, True
            elif carried:
                pass  # the state carried from the previous counterfactual tick stays
            else:
                # the daemon did not keep the previous tick's state: neither do we
                cf_memory, cf_progress = cf_held
            cf_inp = tick.TickInput(inp.t_s, inp.own, inp.neighbors if cf.avoid else (), cf_progress, cf_memory)
            cf_out = tick.step(cf_inp, plan, cf.params, run.vehicle_id)
            cf_held = (cf_memory, cf_progress)
            cf_memory, cf_progress = cf_out.memory, cf_out.progress
            c = cf_out.command
            cf_cmd = [c.north_m_s, c.east_m_s, c.down_m_s]
            cf_avoid = cf_out.diagnostics.avoiding
            if in_control:
                rep.cf_avoiding_ticks += cf_avoid
            if cf_cmd != rec_cmd:
                rep.cf_changed_ticks += 1
                if rep.cf_first_change is None:
                    rep.cf_first_change = Divergence(
                        index, inp.t_s, t_rel, str(path), lineno, rec_cmd, cf_cmd,
                        diff_paths(rec_out, tick.output_record(cf_out))[:MAX_DIFF_PATHS], _utc(run.start, inp.t_s))
                diff = math.dist(cf_cmd, rec_cmd)
                if diff > rep.cf_max_diff_m_s:
                    rep.cf_max_diff_m_s, rep.cf_t_max_diff_s = diff, t_rel

        own = inp.own
        for n in inp.neighbors:
            st = rep.neighbors.get(n.sender_id)
            if st is None:
                st = rep.neighbors[n.sender_id] = NeighborStats(n.sender_id, n.kind)
            st.ticks += 1
            d_h = math.hypot(own.north_m - n.north_m, own.east_m - n.east_m)
            d_3 = math.hypot(d_h, own.down_m - n.down_m)
            if d_h < st.min_distance_m:
                st.min_distance_m, st.t_min_s, st.state_at_min = d_h, t_rel, state
            st.min_distance_3d_m = min(st.min_distance_3d_m, d_3)
            if in_control:
                st.min_distance_in_control_m = min(st.min_distance_in_control_m, d_h)
            if keep_series:
                ser.neighbors.setdefault(n.sender_id, []).append((t_rel, n.north_m, n.east_m, d_h))
        if keep_series:
            ser.t_rel_s.append(t_rel)
            ser.state.append(state)
            ser.own.append((own.north_m, own.east_m, own.down_m, own.vel_n_m_s, own.vel_e_m_s))
            ser.recorded.append(tuple(rec_cmd))
            c = out.command
            ser.replayed.append((c.north_m_s, c.east_m_s, c.down_m_s))
            ser.exact.append(exact)
            ser.counterfactual.append(tuple(cf_cmd))
            ser.rec_avoiding.append(rec_avoid and in_control)
            ser.cf_avoiding.append(cf_avoid and in_control)
    rep.replay_wall_s = time.perf_counter() - wall0
    if intervals:
        rep.period_s = statistics.median(intervals)
    if t0 is not None and last_t is not None:
        rep.duration_s = last_t - t0 + rep.period_s
    if keep_series:
        rep.rec_avoiding_intervals = _intervals(ser.rec_avoiding, ser.t_rel_s, rep.period_s)
        if cf is not None:
            rep.cf_avoiding_intervals = _intervals(ser.cf_avoiding, ser.t_rel_s, rep.period_s)
    return rep


# ---------------------------------------------------------------------------------------
# Output: table, JSON, CSV, plots

def _f(x: Any, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _cmd_text(c: list[float] | None) -> str:
    return "-" if c is None else "(" + ", ".join(repr(float(v)) for v in c) + ")"


def format_run(rep: RunReplay) -> str:
    """The printed report of one run's replay."""
    s = rep.summary()
    lines = [f"vehicle {rep.run.vehicle_id}  run {rep.run.name}  ({len(rep.run.files)} file"
             f"{'s' if len(rep.run.files) != 1 else ''}, mode {s['mode']}, preset {rep.params.preset})"]
    extra = []
    if rep.counts.torn_lines:
        extra.append(f"{rep.counts.torn_lines} torn last line skipped")
    if rep.counts.garbled_lines:
        extra.append(f"{rep.counts.garbled_lines} garbled line(s) skipped")
    if s["params_missing_in_log"]:
        lines.append(f"  note: the log predates parameter(s) {', '.join(s['params_missing_in_log'])}: "
                     "replayed with their defaults")
    lines.append(f"  ticks {rep.ticks}  duration {_f(rep.duration_s, 1)} s  period {rep.period_s * 1000:.1f} ms"
                 f"  in control {_f(s['in_control_s'], 1)} s" + (f"  ({'; '.join(extra)})" if extra else ""))
    verdict = "yes" if rep.bit_exact else ("NO" if rep.ticks else "- (no ticks)")
    lines.append(f"  bit-exact: {verdict}  ({rep.divergent_ticks} divergent tick(s), {rep.chain_breaks} memory "
                 f"chain break(s); {_f(s['replay_ticks_per_s'], 0)} ticks/s)")
    d = rep.first_divergence
    if d is not None:
        lines.append(f"  first divergence: tick {d.tick} at t+{d.t_rel_s:.3f} s, {d.utc or '?'} "
                     f"({Path(d.file).name}:{d.line})")
        lines.append(f"    recorded {_cmd_text(d.recorded)}")
        lines.append(f"    replayed {_cmd_text(d.replayed)}")
        lines.append(f"    differs: {', '.join(d.differs)}")
    cf = s["counterfactual"]
    lines.append(f"  avoiding (in control): recorded {_f(s['avoiding_s'], 1)} s"
                 + (f", counterfactual {_f(cf['avoiding_s'], 1)} s" if cf else ""))
    if cf:
        changed = ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in cf["changed_params"].items())
        if not cf["avoid"]:
            changed = ", ".join(filter(None, [changed, "avoid false (neighbours ignored)"]))
        lines.append(f"  counterfactual ({' '.join(cf['set'])}): changed: {changed or 'nothing'}")
        lines.append(f"    commands changed on {cf['changed_ticks']}/{rep.ticks} ticks; max difference "
                     f"{_f(cf['max_command_diff_m_s'])} m/s at t+{_f(cf['t_max_command_diff_s'], 1)} s")
        fc = rep.cf_first_change
        if fc is not None:
            lines.append(f"    first change: tick {fc.tick} at t+{fc.t_rel_s:.3f} s: recorded "
                         f"{_cmd_text(fc.recorded)} -> {_cmd_text(fc.replayed)}")
        for label, iv in (("recorded", rep.rec_avoiding_intervals), ("counterfactual", rep.cf_avoiding_intervals)):
            if iv:
                text = ", ".join(f"{a:.1f}-{b:.1f}" for a, b in iv[:6]) + (" ..." if len(iv) > 6 else "")
                lines.append(f"    avoiding {label}: t+ {text} s")
    if rep.neighbors:
        lines.append(f"  {'neighbour':>9} {'kind':>6} {'ticks':>6} {'min_dist_m':>10} {'at_t+s':>7} "
                     f"{'state':>11} {'min_3d_m':>8} {'in_ctrl_m':>9}")
        for n in sorted(rep.neighbors.values(), key=lambda n: n.id):
            lines.append(f"  {n.id:>9} {n.kind:>6} {n.ticks:>6} {_f(n.min_distance_m):>10} {_f(n.t_min_s, 1):>7} "
                         f"{(n.state_at_min or '-'):>11} {_f(n.min_distance_3d_m):>8} "
                         f"{_f(n.min_distance_in_control_m):>9}")
    else:
        lines.append("  no neighbours in the log (nobody heard, or apf.avoid was false)")
    return "\n".join(lines)


CSV_COLUMNS = ["run", "vehicle_id", "tick", "t_rel_s", "state", "rec_n", "rec_e", "rec_d", "exact",
               "cf_n", "cf_e", "cf_d", "rec_avoiding", "cf_avoiding", "nearest_id", "nearest_m"]


def write_csv(reps: Sequence[RunReplay], path: Path) -> None:
    """One row per tick: recorded and counterfactual command, avoiding flags, nearest."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for rep in reps:
            ser = rep.series
            nearest: dict[float, tuple[int, float]] = {}
            for nid, samples in ser.neighbors.items():
                for t, _, _, d in samples:
                    if t not in nearest or d < nearest[t][1]:
                        nearest[t] = (nid, d)
            for i, t in enumerate(ser.t_rel_s):
                near = nearest.get(t)
                w.writerow([rep.run.name, rep.run.vehicle_id, i, repr(t), ser.state[i], *map(repr, ser.recorded[i]),
                            int(ser.exact[i]), *map(repr, ser.counterfactual[i]), int(ser.rec_avoiding[i]),
                            int(ser.cf_avoiding[i]), "" if near is None else near[0],
                            "" if near is None else repr(near[1])])


def _plot_prefix(rep: RunReplay, reps: Sequence[RunReplay]) -> str:
    same = [r for r in reps if r.run.vehicle_id == rep.run.vehicle_id]
    return f"uav{rep.run.vehicle_id}" if len(same) == 1 else f"uav{rep.run.vehicle_id}-{rep.run.name}"


def _state_changes(ser: Series) -> list[tuple[float, str]]:
    """(time, state) at the first tick of each new supervisor state."""
    out = []
    for i, st in enumerate(ser.state):
        if i == 0 or st != ser.state[i - 1]:
            out.append((ser.t_rel_s[i], st))
    return out


def _mark_states(ax, ser: Series) -> None:
    for t, st in _state_changes(ser):
        ax.axvline(t, color="grey", lw=0.6, ls=":")
        ax.annotate(st, (t, 1.0), xycoords=("data", "axes fraction"), rotation=90, fontsize=6,
                    va="top", ha="right", color="grey")


def plot_run(rep: RunReplay, out_dir: Path, prefix: str) -> list[Path]:
    """Trajectory, speed and neighbour distance PNGs of one replayed run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    ser = rep.series
    cf = rep.counterfactual is not None
    title = f"vehicle {rep.run.vehicle_id} ({rep.run.name})"
    paths = []

    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    if ser.own:
        ax.plot([o[1] for o in ser.own], [o[0] for o in ser.own], lw=1.5, label=f"UAV {rep.run.vehicle_id} (own)")
        ax.plot(ser.own[0][1], ser.own[0][0], "o", color="C0")
    for k, (nid, samples) in enumerate(sorted(ser.neighbors.items())):
        ax.plot([s[2] for s in samples], [s[1] for s in samples], lw=1.0, color=f"C{k + 1}",
                label=f"neighbour {nid} (as received)")
    if rep.plan is not None:
        for w in rep.plan.waypoints:
            ax.plot(w.east_m, w.north_m, "x", color="C0", ms=8)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{title}\ntrajectory (o start, x waypoint)", fontsize=9)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    paths.append(out_dir / f"{prefix}-trajectory.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    t = ser.t_rel_s
    ax.plot(t, [math.hypot(o[3], o[4]) for o in ser.own], lw=1.3, label="measured")
    ax.plot(t, [math.hypot(c[0], c[1]) for c in ser.recorded], lw=1.0, ls="--", label="commanded (recorded)")
    if cf:
        ax.plot(t, [math.hypot(c[0], c[1]) for c in ser.counterfactual], lw=1.0, ls=":",
                label="commanded (counterfactual)")
    _mark_states(ax, ser)
    ax.set_xlabel("time since first tick (s)")
    ax.set_ylabel("horizontal speed (m/s)")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{title}: speed vs time", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / f"{prefix}-speed.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    for k, (nid, samples) in enumerate(sorted(ser.neighbors.items())):
        ax.plot([s[0] for s in samples], [s[3] for s in samples], lw=1.2, color=f"C{k + 1}", label=f"to {nid}")
    for a, b in rep.rec_avoiding_intervals:
        ax.axvspan(a, b, color="tab:red", alpha=0.12, lw=0)
    for a, b in rep.cf_avoiding_intervals:
        ax.axvspan(a, b, ymin=0.0, ymax=0.06, color="tab:purple", alpha=0.5, lw=0)
    ax.axhline(15.0, color="red", ls="--", lw=1.0, label="separation 15 m")
    _mark_states(ax, ser)
    ax.set_xlabel("time since first tick (s)")
    ax.set_ylabel("horizontal distance (m)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    shade = "shaded: avoiding (recorded)" + ("; bar: avoiding (counterfactual)" if cf else "")
    ax.set_title(f"{title}: distance to each neighbour\n{shade}", fontsize=9)
    if ser.neighbors:
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / f"{prefix}-distance.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


# ---------------------------------------------------------------------------------------
# The command

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="apfd-replay",
        description="Re-run the apfd core over flight logs (bit-exact check, counterfactual with --set) "
                    "or over ArduPilot .tlog files (what apfd would have commanded).")
    p.add_argument("logs", nargs="+", metavar="LOG", help="apfd flight logs (*.jsonl, rotated parts "
                   "too) or ArduPilot telemetry logs (*.tlog)")
    p.add_argument("--set", metavar="apf.KEY=VALUE", action="append", default=[],
                   help="counterfactual parameter (validated like the config); repeatable")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON ('-' for stdout)")
    p.add_argument("--plot", metavar="DIR", help="write trajectory, speed and distance PNGs here")
    p.add_argument("--csv", metavar="FILE", help="write one row per tick (recorded vs counterfactual)")
    p.add_argument("--target", choices=("none", "last"), default="none",
                   help=".tlog only: the mission target apfd is given (none: hover, so the command "
                        "is pure avoidance; last: each vehicle's final position)")
    p.add_argument("--rate-hz", type=float, default=10.0, help=".tlog only: tick rate (default 10)")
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


def run_flightlogs(args: argparse.Namespace, paths: list[str]) -> int:
    runs = group_logs(paths)
    if not runs:
        raise ReplayError("no flight log with a start record among the files given")
    cf = counterfactual_params(recorded_params(runs[0].start), args.set) if args.set else None
    bar = _progress_for(args, sum(r.size_bytes for r in runs))
    reps = []
    try:
        for run in runs:
            run_cf = counterfactual_params(recorded_params(run.start), args.set) if cf is not None else None
            reps.append(replay_run(run, run_cf, bar))
    finally:
        bar.close()
    vehicles = sorted({r.run.vehicle_id for r in reps})
    say = _say(args)
    say(f"apfd-replay: {len(reps)} run(s) of vehicle(s) {', '.join(map(str, vehicles))}")
    for rep in reps:
        say(format_run(rep))
    doc = {"tool": "apfd-replay", "source": "flightlog", "set": list(args.set),
           "bit_exact": all(r.bit_exact for r in reps), "runs": [r.summary() for r in reps]}
    if args.plot:
        written = []
        for rep in reps:
            written += plot_run(rep, Path(args.plot), _plot_prefix(rep, reps))
        doc["plots"] = [str(p) for p in written]
        say(f"plots: {', '.join(str(p) for p in written)}")
    if args.csv:
        write_csv(reps, Path(args.csv))
    if args.json:
        _write_json(doc, args.json)
    return EXIT_OK if doc["bit_exact"] else EXIT_DIVERGED


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    tlogs = [p for p in args.logs if p.lower().endswith(".tlog")]
    logs = [p for p in args.logs if not p.lower().endswith(".tlog")]
    try:
        if tlogs and logs:
            raise ReplayError("give either apfd flight logs or .tlog files, not both at once")
        if tlogs:
            from apfd.replay import tlog
            return tlog.run_cli(args, tlogs)
        return run_flightlogs(args, logs)
    except ReplayError as exc:
        print(f"apfd-replay: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
