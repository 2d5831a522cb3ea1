"""The encounter model: a YAML file -> one frozen, validated :class:`EncounterModel`.

Every factor is a distribution (:class:`Dist`), written in one of three ways::

    factor: 5                        # always 5
    factor: [0, 50]                  # uniform between 0 and 50
    factor: {p: 0.3, range: [0, 5]}  # with probability 0.3 uniform in [0, 5], else 0

``configs/mc/default.yaml`` documents every key. All validation lives in :func:`from_dict`
(one table, :data:`_FACTORS`, says each factor's bounds), and every problem is a
:class:`apfd.config.ConfigError` line naming the file, the key, the value and what was expected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from apfd.config import ConfigError, read_yaml

__all__ = ["Dist", "EncounterModel", "from_dict", "load", "FACTOR_KEYS"]


@dataclass(frozen=True, slots=True)
class Dist:
    """With probability ``p`` uniform in [lo, hi], else ``otherwise`` (a constant: lo == hi, p == 1)."""

    lo: float
    hi: float
    p: float = 1.0
    otherwise: float = 0.0

    def sample(self, u_pick: float, u_value: float) -> float:
        """The value for two uniforms in [0, 1): one picks the branch, one the value."""
        if u_pick >= self.p:
            return self.otherwise
        return self.lo + (self.hi - self.lo) * u_value

    @property
    def max(self) -> float:
        return max(self.hi, self.otherwise) if self.p < 1.0 else self.hi


# section -> factor -> (lowest allowed, highest allowed, unit / meaning)
_FACTORS: dict[str, dict[str, tuple[float, float, str]]] = {
    "geometry": {
        "crossing_angle_deg": (0.0, 180.0, "deg (0 = same course, 180 = head-on)"),
        "miss_distance_m": (0.0, 500.0, "m"),
        "time_to_cpa_s": (5.0, 600.0, "s"),
        "cpa_jitter_s": (-60.0, 60.0, "s"),
    },
    "speeds": {
        "v_max_m_s": (0.5, 10.0, "m/s (the vehicle model flies at most 10 m/s)"),
    },
    "altitude": {
        "mission_m": (5.0, 120.0, "m"),
        "offset_m": (-60.0, 60.0, "m"),
        "climb_m": (-60.0, 60.0, "m"),
    },
    "kinds": {
        "noncooperative": (0.0, 1.0, "a probability"),
        "hover": (0.0, 1.0, "a probability"),
        "start_delay_s": (0.0, 120.0, "s"),
    },
    "destinations": {
        "neighbouring": (0.0, 1.0, "a probability"),
        "gap_m": (0.0, 200.0, "m"),
    },
    "faults": {
        "gps_error_m": (0.0, 25.0, "m"),
        "beacon_loss": (0.0, 0.95, "a probability"),
        "beacon_delay_s": (0.0, 2.0, "s"),
        "beacon_duplicate": (0.0, 1.0, "a probability"),
        "beacon_reorder": (0.0, 1.0, "a probability"),
        "clock_offset_s": (0.0, 60.0, "s"),
    },
}
# plain numbers (not distributions): key -> (default, lowest, highest, meaning)
_SCALARS: dict[str, tuple[float, float, float, str]] = {
    "separation_m": (15.0, 0.1, 500.0, "m"),
    "min_start_separation_m": (60.0, 0.0, 2000.0, "m"),
    "leg_after_cpa_m": (80.0, 1.0, 2000.0, "m"),
    "min_destination_separation_m": (50.0, 0.0, 2000.0, "m"),
    "max_time_to_cpa_s": (90.0, 5.0, 600.0, "s"),
}
FACTOR_KEYS = tuple(f"{s}.{k}" for s, fs in _FACTORS.items() for k in fs)
_TOP = ("name", "description", "vehicle_count", *_FACTORS, *_SCALARS)


@dataclass(frozen=True)
class EncounterModel:
    """A validated encounter model. ``factors['geometry.miss_distance_m']`` is a :class:`Dist`;
    ``raw`` is the validated document (what a results directory records and compares)."""

    name: str
    description: str
    vehicle_count: tuple[tuple[int, float], ...]  # (count, probability), probabilities sum to 1
    factors: dict[str, Dist]
    separation_m: float
    min_start_separation_m: float
    leg_after_cpa_m: float
    min_destination_separation_m: float
    max_time_to_cpa_s: float
    raw: dict[str, Any]

    def __getitem__(self, key: str) -> Dist:
        return self.factors[key]

    def __hash__(self) -> int:
        return hash(self.name)


def _is_num(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _dist(bad: list[str], where: str, path: str, v: Any, lo: float, hi: float, unit: str) -> Dist | None:
    expect = (f"a number, a range [low, high] or {{p: P, range: [low, high]}}, within {lo:g}..{hi:g} {unit}")
    if _is_num(v):
        if not lo <= v <= hi:
            bad.append(f"{where}: {path} = {v!r}: expected {expect}")
            return None
        return Dist(float(v), float(v))
    if isinstance(v, list):
        if len(v) != 2 or not all(_is_num(x) for x in v) or not lo <= v[0] <= v[1] <= hi:
            bad.append(f"{where}: {path} = {v!r}: expected [low, high] with {lo:g} <= low <= high <= {hi:g} ({unit})")
            return None
        return Dist(float(v[0]), float(v[1]))
    if isinstance(v, dict):
        unknown = set(v) - {"p", "range", "value", "otherwise"}
        if unknown:
            bad.append(f"{where}: {path}.{sorted(unknown)[0]}: unknown key (known here: p, range, value, otherwise)")
            return None
        p = v.get("p", 1.0)
        if not _is_num(p) or not 0.0 <= p <= 1.0:
            bad.append(f"{where}: {path}.p = {p!r}: expected a probability 0..1")
            return None
        if ("range" in v) == ("value" in v):
            bad.append(f"{where}: {path} = {v!r}: expected exactly one of range: [low, high] or value: X")
            return None
        inner = _dist(bad, where, f"{path}.range" if "range" in v else f"{path}.value",
                      v.get("range", v.get("value")), lo, hi, unit)
        other = v.get("otherwise", 0.0 if lo <= 0.0 <= hi else lo)
        if not _is_num(other) or not lo <= other <= hi:
            bad.append(f"{where}: {path}.otherwise = {other!r}: expected a number {lo:g}..{hi:g} ({unit})")
            return None
        return None if inner is None else Dist(inner.lo, inner.hi, float(p), float(other))
    bad.append(f"{where}: {path} = {v!r}: expected {expect}")
    return None


def from_dict(raw: Any, where: str = "<model>") -> EncounterModel:
    """Validate a parsed model document; raises ConfigError naming every problem."""
    if not isinstance(raw, dict):
        raise ConfigError([f"{where}: expected a YAML mapping at the top level, got {type(raw).__name__}"])
    bad: list[str] = []
    for key in raw:
        if key not in _TOP:
            bad.append(f"{where}: {key}: unknown key (known: {', '.join(_TOP)})")
    name = raw.get("name", Path(where).stem)
    if not isinstance(name, str) or not name.strip():
        bad.append(f"{where}: name = {name!r}: expected a non-empty string")
    description = raw.get("description", "")
    if not isinstance(description, str):
        bad.append(f"{where}: description = {description!r}: expected a string")

    counts: list[tuple[int, float]] = []
    vc = raw.get("vehicle_count", {2: 1.0})
    if not isinstance(vc, dict) or not vc:
        bad.append(f"{where}: vehicle_count = {vc!r}: expected a mapping {{number of vehicles: weight}}")
    else:
        for n, w in vc.items():
            if isinstance(n, str) and n.strip().isdigit():
                n = int(n)  # a results directory's run.json holds the model as JSON: keys are strings
            if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 16:
                bad.append(f"{where}: vehicle_count.{n} : expected a number of vehicles 2..16 as the key")
            elif not _is_num(w) or w < 0:
                bad.append(f"{where}: vehicle_count.{n} = {w!r}: expected a weight >= 0")
            else:
                counts.append((n, float(w)))
        total = sum(w for _, w in counts)
        if counts and total <= 0:
            bad.append(f"{where}: vehicle_count = {vc!r}: expected at least one weight > 0")
        counts = [(n, w / total) for n, w in sorted(counts)] if total > 0 else counts

    factors: dict[str, Dist] = {}
    for section, table in _FACTORS.items():
        sec = raw.get(section, {})
        if not isinstance(sec, dict):
            bad.append(f"{where}: {section} = {sec!r}: expected a mapping (keys: {', '.join(table)})")
            continue
        for key in sec:
            if key not in table:
                bad.append(f"{where}: {section}.{key}: unknown key (known here: {', '.join(table)})")
        for key, (lo, hi, unit) in table.items():
            if key not in sec:
                bad.append(f"{where}: {section}.{key}: missing (expected a distribution within {lo:g}..{hi:g} {unit})")
                continue
            d = _dist(bad, where, f"{section}.{key}", sec[key], lo, hi, unit)
            if d is not None:
                factors[f"{section}.{key}"] = d

    scalars: dict[str, float] = {}
    for key, (default, lo, hi, unit) in _SCALARS.items():
        v = raw.get(key, default)
        if not _is_num(v) or not lo <= v <= hi:
            bad.append(f"{where}: {key} = {v!r}: expected a number {lo:g}..{hi:g} ({unit})")
        else:
            scalars[key] = float(v)
    if bad:
        raise ConfigError(bad)
    return EncounterModel(name=name, description=description, vehicle_count=tuple(counts), factors=factors,
                          raw=raw, **scalars)


def load(path: str | Path) -> EncounterModel:
    """Read and validate a model file; raises ConfigError naming every problem."""
    return from_dict(read_yaml(path), str(path))
