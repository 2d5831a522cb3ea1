"""Controller presets: named parameter sets, so the variant lives in config, not in ifs.

``paper``: the paper as printed (eq. 1-3, gating by the neighbour's speed); every safe
feature off. ``safe``: the paper's attraction and repulsion plus the features documented
in docs/controller.md. A config picks a preset, then may override any single parameter.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from apfd.core.apf import ApfParams

PAPER: dict[str, Any] = {}  # ApfParams' defaults are the paper's values with features off

SAFE: dict[str, Any] = {
    "tie_break": True,
    "tie_break_angle_deg": 45.0,
    "tie_break_coop_turn_m_s": 1.5,
    "coop_guard_m": 20.0,
    "coop_brake_m_s2": 1.5,
    "closing_gate": True,
    "gate_fade_m": 20.0,
    "min_radius_m": 40.0,
    "predict": True,
    "gps_margin_m": 5.0,
    "stale_caution_radius_m": 60.0,
    "accel_limit_m_s2": 3.0,
    "vertical_margin_m": 20.0,
    "adsb_margin_m": 15.0,
    "adsb_time_to_react": 25.0,
    "evade_noncoop": True,
    "yield_radius_m": 45.0,
}

PRESETS: dict[str, dict[str, Any]] = {"paper": PAPER, "safe": SAFE}


def make_params(preset: str, overrides: dict[str, Any] | None = None) -> ApfParams:
    """The preset's parameters with ``overrides`` applied (keys are ApfParams fields)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}: expected one of {sorted(PRESETS)}")
    values = {**PRESETS[preset], **(overrides or {}), "preset": preset}
    names = {f.name for f in dataclasses.fields(ApfParams)}
    unknown = set(values) - names
    if unknown:
        raise ValueError(f"unknown controller parameter(s) {sorted(unknown)}")
    return ApfParams(**values)
