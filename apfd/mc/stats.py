"""Confidence bounds and the run summary (the ``--json`` document), from the results file.

* :func:`clopper_pearson`: the exact binomial interval, from the beta distribution's
  quantiles (regularised incomplete beta by its continued fraction, inverted by bisection:
  no scipy). ``p_los_upper95`` is the *one-sided* 95 % upper bound (for 0 of n it is
  1 - 0.05^(1/n), about 3/n: the "rule of three"); the report also gives the two-sided 95 %
  interval.
* :func:`paired_risk_ratio`: P(LoS | preset) / P(LoS | off) on the same encounters, with the
  log-scale Wald interval for paired proportions, var(ln RR) = (b + c) / ((a + b)(a + c))
  (a: both lost separation, b: only the preset, c: only off); when b or c is 0, 0.5 is added
  to each of them for the interval (not for the value).
* :func:`summarise`: streams the results twice (which encounters have every preset's row;
  then the counts over those), so memory grows by a few bytes per encounter, not per row.
"""

from __future__ import annotations

import math
from array import array
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from apfd.mc.store import read_rows

__all__ = ["betainc", "beta_quantile", "clopper_pearson", "upper_bound", "paired_risk_ratio", "summarise",
           "SLOW_INTRUDER_RATIO"]

Z95 = 1.959963984540054
SLOW_INTRUDER_RATIO = 1.5  # issue 15's target: intruders no faster than 1.5x the own v_max


def _betacf(a: float, b: float, x: float) -> float:
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 100_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    ln_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    front = math.exp(ln_front)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def beta_quantile(q: float, a: float, b: float) -> float:
    """x with I_x(a, b) = q (bisection: I is increasing in x)."""
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if betainc(a, b, mid) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * max(hi, 1e-300):
            break
    return 0.5 * (lo + hi)


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The two-sided exact interval for k successes in n trials."""
    if n <= 0:
        return 0.0, 1.0
    alpha = 1.0 - confidence
    lower = 0.0 if k == 0 else beta_quantile(alpha / 2.0, k, n - k + 1)
    upper = 1.0 if k == n else beta_quantile(1.0 - alpha / 2.0, k + 1, n - k)
    return lower, upper


def upper_bound(k: int, n: int, confidence: float = 0.95) -> float:
    """The one-sided exact (Clopper-Pearson) upper bound."""
    if n <= 0:
        return 1.0
    if k == n:
        return 1.0
    if k == 0:
        return 1.0 - (1.0 - confidence) ** (1.0 / n)  # closed form, exact
    return beta_quantile(confidence, k + 1, n - k)


def paired_risk_ratio(both: int, preset_only: int, off_only: int) -> dict[str, float | None]:
    """Risk ratio of the preset against off on paired encounters, with its 95 % interval."""
    n_preset, n_off = both + preset_only, both + off_only
    out: dict[str, float | None] = {"value": None, "lower95": None, "upper95": None,
                                    "both": both, "preset_only": preset_only, "off_only": off_only}
    if n_off == 0:
        return out  # off never lost separation: no ratio
    b, c = float(preset_only), float(off_only)
    if b == 0 or c == 0:
        b, c = b + 0.5, c + 0.5
    rr_adj = (both + b) / (both + c)
    se = math.sqrt((b + c) / ((both + b) * (both + c)))
    out["value"] = n_preset / n_off
    out["lower95"] = 0.0 if n_preset == 0 else rr_adj * math.exp(-Z95 * se)
    out["upper95"] = rr_adj * math.exp(Z95 * se)
    return out


def _rate(k: int, n: int) -> dict[str, Any]:
    lo, hi = clopper_pearson(k, n)
    return {"encounters": n, "los": k, "p_los": (k / n) if n else None, "p_los_lower95": lo if n else None,
            "p_los_upper95_two_sided": hi if n else None, "p_los_upper95": upper_bound(k, n) if n else None}


def _pct(values: array, q: float) -> float | None:
    return float(np.percentile(np.frombuffer(values, dtype=np.float64), q)) if len(values) else None


def complete_encounters(path: Path, presets: Sequence[str]) -> bytearray:
    """A flag per encounter index: 1 where every preset in ``presets`` has its row."""
    bit = {p: 1 << k for k, p in enumerate(presets)}
    full = (1 << len(presets)) - 1
    mask = bytearray()
    for r in read_rows(path):
        i, b = r["i"], bit.get(r["preset"], 0)
        if i >= len(mask):
            mask.extend(bytes(i + 1 - len(mask)))
        mask[i] |= b
    return bytearray(1 if m == full else 0 for m in mask)


def summarise(path: Path, presets: Sequence[str], *, reference: str = "off") -> dict[str, Any]:
    """The ``--json`` summary over the encounters that have a row for every preset."""
    complete = complete_encounters(path, presets)
    n_total = sum(complete)
    acc = {p: {"n": 0, "los": 0, "dl": 0, "timeouts": 0, "coop": [0, 0, 0], "noncoop": [0, 0, 0], "slow": [0, 0, 0],
               "min_sep": math.inf, "excess": array("d"), "los_flags": bytearray(len(complete))} for p in presets}
    for r in read_rows(path):
        i, p = r["i"], r["preset"]
        if p not in acc or i >= len(complete) or not complete[i]:
            continue
        a = acc[p]
        los = bool(r["los"])
        a["n"] += 1
        a["los"] += los
        a["dl"] += bool(r["deadlock"])
        a["timeouts"] += bool(r["timed_out"])
        a["los_flags"][i] = los
        groups = [a["coop"] if r["cooperative"] else a["noncoop"]]
        ratio = r.get("noncooperative_speed_ratio")
        if not r["cooperative"] and ratio is not None and ratio <= SLOW_INTRUDER_RATIO:
            groups.append(a["slow"])
        for g in groups:
            g[0] += 1
            g[1] += los
            g[2] += bool(r["deadlock"])
        if r["min_sep_m"] is not None:
            a["min_sep"] = min(a["min_sep"], r["min_sep_m"])
        a["excess"].extend(x for x in r["excess_s"] if x is not None)
    out: dict[str, Any] = {"encounters": n_total, "presets": {}, "risk_ratio": {}}
    for p in presets:
        a = acc[p]
        n = a["n"]
        d = _rate(a["los"], n)
        dl_lo, dl_hi = clopper_pearson(a["dl"], n)
        ex = a["excess"]
        d.update({
            "deadlocks": a["dl"], "deadlock_rate": (a["dl"] / n) if n else None,
            "deadlock_rate_lower95": dl_lo if n else None, "deadlock_rate_upper95": dl_hi if n else None,
            "timed_out": a["timeouts"],
            "min_separation_m": a["min_sep"] if math.isfinite(a["min_sep"]) else None,
            "cooperative": {**_rate(a["coop"][1], a["coop"][0]), "deadlocks": a["coop"][2]},
            "noncooperative": {**_rate(a["noncoop"][1], a["noncoop"][0]), "deadlocks": a["noncoop"][2]},
            "noncooperative_slow": {**_rate(a["slow"][1], a["slow"][0]), "deadlocks": a["slow"][2],
                                    "intruder_speed_ratio_at_most": SLOW_INTRUDER_RATIO},
            "excess_time_s": {"vehicles": len(ex), "median": _pct(ex, 50), "p90": _pct(ex, 90),
                              "p99": _pct(ex, 99), "max": max(ex) if len(ex) else None},
        })
        out["presets"][p] = d
    if reference in acc:
        ref_flags = acc[reference]["los_flags"]
        for p in presets:
            if p == reference:
                continue
            flags = acc[p]["los_flags"]
            both = sum(1 for x, y in zip(flags, ref_flags) if x and y)
            p_only = sum(1 for x, y in zip(flags, ref_flags) if x and not y)
            off_only = sum(1 for x, y in zip(flags, ref_flags) if y and not x)
            out["risk_ratio"][p] = paired_risk_ratio(both, p_only, off_only)
    return out
