"""A results directory: ``run.json`` (what was run) and ``results.jsonl`` (one row per
encounter and preset, appended as batches complete).

Rows are written one batch at a time with a single ``write`` of whole lines, then flushed
and fsynced, so a kill leaves at most one partial line at the end; :func:`open_results`
cuts it off. ``--resume`` reads which (encounter, preset) rows exist and flies only the
others. Two runs of the same model, seed and encounters hold the same rows, whatever the
number of workers, the order they finished in or the interruptions: :func:`canonical_rows`
is that content (sorted, without the one timing field).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

from apfd.config import ConfigError

__all__ = ["RunMeta", "ResultsFile", "open_results", "read_rows", "canonical_rows", "append_run_record",
           "read_run_records", "RESULTS", "META", "RUNS", "TIMING_FIELDS"]

RESULTS = "results.jsonl"
META = "run.json"
RUNS = "runs.jsonl"  # one record per apfd-mc invocation on the directory: when, what, how long, which code
TIMING_FIELDS = ("wall_s", "cpu_s")  # differ from run to run; everything else is the result


@dataclass
class RunMeta:
    model: dict[str, Any]  # the validated model document
    model_path: str
    seed: int
    presets: list[str]
    encounters: int

    def same_experiment(self, other: "RunMeta") -> bool:
        return _norm(self.model) == _norm(other.model) and self.seed == other.seed


def _norm(doc: Any) -> str:
    return json.dumps(doc, sort_keys=True, default=str)


@dataclass
class ResultsFile:
    """The open results file and which (encounter, preset) rows it holds: one byte per encounter
    and preset (a million encounters cost megabytes, not a set per encounter)."""

    path: Path
    done: dict[str, bytearray] = field(default_factory=dict)  # preset -> flag per encounter index
    ref_times: dict[int, list] = field(default_factory=dict)  # off rows' ref_times_s, where still needed
    rows_written: int = 0
    _fh: Any = None

    def _mark(self, i: int, preset: str) -> None:
        flags = self.done.setdefault(preset, bytearray())
        if i >= len(flags):
            flags.extend(bytes(i + 1 - len(flags)))
        flags[i] = 1

    def has(self, i: int, preset: str) -> bool:
        flags = self.done.get(preset)
        return flags is not None and i < len(flags) and flags[i] == 1

    def todo(self, i: int, presets: Sequence[str]) -> tuple[str, ...]:
        """The presets of ``presets`` that encounter ``i`` has no row for yet."""
        return tuple(p for p in presets if not self.has(i, p))

    def append(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            return
        self.rows_written += len(rows)
        text = "".join(json.dumps(r, separators=(",", ":"), allow_nan=False) + "\n" for r in rows)
        self._fh.write(text)
        self._fh.flush()
        os.fsync(self._fh.fileno())
        for r in rows:
            self._mark(r["i"], r["preset"])

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _meta_dict(meta: RunMeta) -> dict[str, Any]:
    return {"model": meta.model, "model_path": meta.model_path, "seed": meta.seed, "presets": meta.presets,
            "encounters": meta.encounters}


def read_meta(out_dir: Path) -> RunMeta | None:
    p = out_dir / META
    if not p.exists():
        return None
    try:
        d = json.loads(p.read_text())
        return RunMeta(d["model"], d["model_path"], int(d["seed"]), list(d["presets"]), int(d["encounters"]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError([f"{p}: not a results directory's run.json ({exc})"]) from None


def open_results(out_dir: Path, meta: RunMeta, resume: bool) -> ResultsFile:
    """Open (or, with ``resume``, reopen) the results of ``meta`` in ``out_dir``.

    Without ``resume`` an existing results file is an error (nothing is overwritten). With
    it, the directory must hold the same model and seed; a partial last line is cut off.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    results = out_dir / RESULTS
    old = read_meta(out_dir)
    if results.exists() and results.stat().st_size > 0 and not resume:
        raise ConfigError([f"{out_dir}: already holds results ({RESULTS}); use --resume to continue them, "
                           "or another --out"])
    if resume and old is not None and not old.same_experiment(meta):
        raise ConfigError([f"{out_dir}: --resume: these results are of another model or seed "
                           f"({old.model_path}, seed {old.seed}); use another --out"])
    rf = ResultsFile(results)
    if resume and results.exists():
        _cut_partial_line(results)
        for r in read_rows(results):
            rf._mark(r["i"], r["preset"])
        # The off reference, only for encounters that a preset asked for now still lacks.
        for r in read_rows(results):
            if "ref_times_s" in r and r["i"] < meta.encounters and rf.todo(r["i"], meta.presets):
                rf.ref_times[r["i"]] = r["ref_times_s"]
    presets = list(dict.fromkeys([*(old.presets if resume and old else []), *meta.presets]))
    encounters = max(meta.encounters, old.encounters if resume and old else 0)
    tmp = out_dir / (META + ".tmp")
    tmp.write_text(json.dumps(_meta_dict(RunMeta(meta.model, meta.model_path, meta.seed, presets, encounters)),
                              indent=2, default=str) + "\n")
    os.replace(tmp, out_dir / META)
    rf._fh = open(results, "a", encoding="utf-8")
    return rf


def append_run_record(out_dir: Path, record: dict[str, Any]) -> None:
    with open(out_dir / RUNS, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(record, default=str) + "\n")


def read_run_records(out_dir: Path) -> list[dict[str, Any]]:
    p = out_dir / RUNS
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()] if p.exists() else []


def _cut_partial_line(path: Path) -> None:
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end != len(data):
        with open(path, "r+b") as fh:
            fh.truncate(end)


def read_rows(path: Path) -> Iterator[dict[str, Any]]:
    """The rows of a results file, one at a time (memory stays bounded)."""
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if line.endswith("\n"):
                yield json.loads(line)


def canonical_rows(path: Path) -> list[str]:
    """The file's results as sorted JSON lines without timing fields (for equality checks)."""
    out = []
    for r in read_rows(path):
        for k in TIMING_FIELDS:
            r.pop(k, None)
        out.append(json.dumps(r, sort_keys=True))
    return sorted(out)
