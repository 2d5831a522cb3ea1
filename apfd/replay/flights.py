"""apfd flight logs: group the rotated parts of each run and re-run the core over them.

Every tick record holds everything :func:`apfd.core.tick.step` saw, so re-running it with the
recorded parameters must give every recorded command bit for bit (``bit_exact``); the first
tick where it does not is recorded with what differs. A :class:`Counterfactual` (``--set
apf.KEY=VALUE``) runs the same inputs through other parameters: an open-loop what-if (the
positions stay the recorded ones; the controller's memory and mission progress follow the
counterfactual commands). See :mod:`apfd.replay.cli` for the command, :mod:`apfd.replay.report`
and :mod:`apfd.replay.plots` for the output.
"""

from __future__ import annotations

import dataclasses
import math
import re
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from apfd import config as config_mod
from apfd.core import tick
from apfd.core.apf import ApfParams, ControllerMemory, Target
from apfd.core.mission import Mission, Progress
from apfd.core.presets import PRESETS, make_params
from apfd.core.rounding import rounded as _r
from apfd.core.supervisor import COMMANDING
from apfd.replay.progress import ProgressBar
from apfd.shell import flightlog
from apfd.shell.flightlog import ReadCounts

COMMANDING_STATES = frozenset(s.value for s in COMMANDING)
MAX_DIFF_PATHS = 8
_PART_RE = re.compile(r"^(?P<stem>.+?)(?:\.(?P<part>\d+))?\.(?:jsonl|msgpack)$")  # either encoding


class ReplayError(Exception):
    """Input the replay cannot use (missing start record, bad --set, unknown parameters)."""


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


def scan_file(path: str | Path) -> LogFile:
    p = Path(path)
    if not p.is_file():
        raise ReplayError(f"{p}: no such file")
    m = _PART_RE.match(p.name)
    stem, part = (m.group("stem"), int(m.group("part") or 0)) if m else (p.stem, 0)
    first = flightlog.first_record(p)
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
                f"{lf.path}: no start record{hint}; the first file of this run ({lf.stem}{lf.path.suffix}) "
                "holds the parameters: give it too")
        run.files.append(lf)
    for run in runs.values():
        run.files.sort(key=lambda f: f.part)
    return sorted(runs.values(), key=lambda r: (r.vehicle_id, r.name))


def iter_records(run: RunLog, counts: ReadCounts,
                 on_bytes: Callable[[int], None] | None = None) -> Iterator[tuple[dict, Path, int]]:
    """(record, file, line number) for every complete record of the run, parts in order
    (read by :func:`apfd.shell.flightlog.read_numbered`: torn and garbled lines counted)."""
    for lf in run.files:
        for lineno, rec in flightlog.read_numbered(lf.path, counts):  # counts.bytes_read: the run's so far
            if on_bytes is not None and lineno % 256 == 0:
                on_bytes(counts.bytes_read)
            if isinstance(rec, dict):
                yield rec, lf.path, lineno
    if on_bytes is not None:
        on_bytes(counts.bytes_read)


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
    # The ranges a config must meet (a log is a file like any other); not the rules between
    # parameters: what flew is replayed as it flew.
    problems: list[str] = []
    values = config_mod.check_apf_values({k: v for k, v in raw.items() if k != "preset"}, "params",
                                         "start record", problems)
    if raw.get("preset", "paper") not in PRESETS:
        problems.append(f"start record: params.preset = {config_mod.show(raw.get('preset'))}: "
                        f"expected one of {sorted(PRESETS)}")
    if problems:
        raise ReplayError("; ".join(problems))
    return ApfParams(**{**values, "preset": raw.get("preset", "paper")})


def _config_base(params: ApfParams) -> dict[str, Any]:
    """The ``apf:`` config section that gives ``params``: its preset, then what differs."""
    preset_values = dataclasses.asdict(make_params(params.preset))
    section: dict[str, Any] = {"preset": params.preset}
    overrides: dict[str, Any] = {}
    for key, value in dataclasses.asdict(params).items():
        if key == "preset" or preset_values.get(key) == value:
            continue
        if key in config_mod.NAMED_PARAMS:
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
            cf_cmd = [c.vn_m_s, c.ve_m_s, c.vd_m_s]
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
            ser.own.append((own.north_m, own.east_m, own.down_m, own.vn_m_s, own.ve_m_s))
            ser.recorded.append(tuple(rec_cmd))
            c = out.command
            ser.replayed.append((c.vn_m_s, c.ve_m_s, c.vd_m_s))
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
