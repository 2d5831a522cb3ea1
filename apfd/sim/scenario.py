"""Scenario files: one YAML document -> one frozen, validated :class:`Scenario`.

The shape (issue 4; every key but ``vehicles`` or ``circle`` optional)::

    name: head_on
    description: free text for reports
    origin: {lat: 39.4816, lon: -0.3462, alt_m: 0}
    altitude_m: 10
    apf: {preset: paper, time_to_react: 15}      # any ApfParams field, for every vehicle
    faults: {gps_error_m: 0, beacon_loss: 0.0, beacon_delay_s: 0.0,
             beacon_duplicate: 0.0, beacon_reorder: 0.0, clock_offset_s: 0.0}
    separation_m: 15                              # below this is a loss of separation
    max_time_s: null                              # simulated-time limit (default: derived)
    vehicles:
      - {id: 0, start: {north: 0, east: 0}, waypoints: [{north: 500, east: 0}]}
      - {id: 1, start: {north: 500, east: 1}, waypoints: [{north: 0, east: 1}],
         v_max: 10, avoid: true, hover: false,
         altitude_m: 20, start_altitude_m: 30, start_delay_s: 4}
    # or, instead of `vehicles`, N vehicles on a circle flying to the opposite point:
    circle: {n: 8, radius_m: 200, min_spacing_m: 40, center: {north: 0, east: 0}}

``avoid: false``: the vehicle flies its route ignoring everyone (it still beacons).
``hover: true``: the vehicle holds its start position for the whole run and never runs the
controller (an apfd in passive mode over a hovering autopilot: it beacons, nothing more);
it has no waypoints and no times.
``altitude_m`` (per vehicle): its mission altitude, instead of the scenario's ``altitude_m``.
``start_altitude_m``: where it is airborne at the start (default: its mission altitude), so
it climbs or descends to the mission altitude while it flies. ``start_delay_s``: it hovers at
its start (beaconing) this long after the common start before it sets off; its times count
from its own start.

Errors are :class:`apfd.config.ConfigError`: every problem names the file, the key path,
the value and what was expected. ``--set key=value`` overrides (value read as YAML) go
through the same checks; ``vehicles.1.v_max=5`` addresses the vehicle with id 1, other lists
by position (``vehicles.0.waypoints.0.north=300``).
"""

from __future__ import annotations

import copy

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from apfd.core.apf import ApfParams
from apfd.config import ConfigError, read_yaml
from apfd.core.presets import PRESETS, make_params

__all__ = ["Point", "Faults", "VehicleSpec", "Circle", "Scenario", "load", "from_dict",
           "apply_overrides", "ConfigError"]

DEFAULT_PRESET = "paper"  # scenario files reproduce the paper unless they say otherwise


@dataclass(frozen=True, slots=True)
class Point:
    """A horizontal position, metres north and east of the scenario origin."""

    north: float
    east: float


@dataclass(frozen=True, slots=True)
class Faults:
    """What goes wrong, for every vehicle alike."""

    gps_error_m: float = 0.0  # GPS error radius (wandering offset, see apfd.sim.model)
    beacon_loss: float = 0.0  # probability that one beacon misses one receiver
    beacon_delay_s: float = 0.0  # every beacon arrives this much later
    beacon_duplicate: float = 0.0  # probability that a beacon arrives twice
    beacon_reorder: float = 0.0  # probability that a beacon is held back 0.2-0.5 s
    clock_offset_s: float = 0.0  # senders' timestamp clocks differ by +-this (alternating)


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    id: int
    start: Point
    waypoints: tuple[Point, ...]
    v_max: float | None = None  # per-vehicle override of apf.v_max
    avoid: bool = True
    hover: bool = False
    altitude_m: float | None = None  # mission altitude (None: the scenario's altitude_m)
    start_altitude_m: float | None = None  # airborne here at the start (None: the mission altitude)
    start_delay_s: float = 0.0  # hovers at its start this long before setting off


@dataclass(frozen=True, slots=True)
class Circle:
    """``n`` vehicles evenly on a circle, each flying to the diametrically opposite point.

    The radius grows to keep at least ``min_spacing_m`` between neighbours on the circle,
    so one file scales from 2 to 256 vehicles (``--set circle.n=256``).
    """

    n: int
    radius_m: float = 200.0
    min_spacing_m: float = 40.0
    center: Point = Point(0.0, 0.0)

    def effective_radius_m(self) -> float:
        if self.n < 2:
            return self.radius_m
        # chord between neighbours = 2 r sin(pi/n) >= min_spacing
        return max(self.radius_m, self.min_spacing_m / (2.0 * math.sin(math.pi / self.n)))

    def vehicles(self) -> tuple[VehicleSpec, ...]:
        r = self.effective_radius_m()
        out = []
        for i in range(self.n):
            a = 2.0 * math.pi * i / self.n
            c, s = math.cos(a), math.sin(a)
            out.append(VehicleSpec(
                id=i,
                start=Point(self.center.north + r * c, self.center.east + r * s),
                waypoints=(Point(self.center.north - r * c, self.center.east - r * s),),
            ))
        return tuple(out)


@dataclass(frozen=True)
class Scenario:
    name: str
    vehicles: tuple[VehicleSpec, ...]
    origin: tuple[float, float, float] = (39.4816, -0.3462, 0.0)  # lat, lon, AMSL alt (m)
    altitude_m: float = 10.0
    apf: dict[str, Any] = field(default_factory=dict)  # validated ApfParams overrides (+ preset)
    faults: Faults = Faults()
    separation_m: float = 15.0
    max_time_s: float | None = None
    description: str = ""
    circle: Circle | None = None  # how `vehicles` was generated, if it was
    source: str = field(default="<dict>", compare=False)

    @property
    def preset(self) -> str:
        return str(self.apf.get("preset", DEFAULT_PRESET))

    def overrides(self) -> dict[str, Any]:
        """The apf overrides without the preset name."""
        return {k: v for k, v in self.apf.items() if k != "preset"}

    def params_for(self, vehicle: VehicleSpec) -> ApfParams:
        """This vehicle's controller parameters: preset, scenario overrides, its own v_max."""
        over = self.overrides()
        if vehicle.v_max is not None:
            over["v_max"] = vehicle.v_max
        return make_params(self.preset, over)

    def altitude_for(self, vehicle: VehicleSpec) -> float:
        """This vehicle's mission altitude (m above the origin)."""
        return self.altitude_m if vehicle.altitude_m is None else vehicle.altitude_m

    def start_altitude_for(self, vehicle: VehicleSpec) -> float:
        """Where this vehicle is airborne at the common start (m above the origin)."""
        return self.altitude_for(vehicle) if vehicle.start_altitude_m is None else vehicle.start_altitude_m

    def vehicle(self, vehicle_id: int) -> VehicleSpec:
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        raise KeyError(vehicle_id)

    def reference(self) -> "Scenario":
        """The same scenario with avoidance off for every vehicle (the reference run)."""
        return dataclasses.replace(
            self, name=f"{self.name} (reference)",
            vehicles=tuple(dataclasses.replace(v, avoid=False) for v in self.vehicles))


# --------------------------------------------------------------------------------------
# Validation

_TOP_KEYS = ("name", "description", "origin", "altitude_m", "apf", "faults", "vehicles", "circle",
             "separation_m", "max_time_s")
_VEHICLE_KEYS = ("id", "start", "waypoints", "v_max", "avoid", "hover", "altitude_m", "start_altitude_m",
                 "start_delay_s")
_FAULT_CHECKS: dict[str, tuple[Any, str]] = {
    "gps_error_m": (lambda v: 0.0 <= v <= 25.0, "a number 0..25 (m)"),
    "beacon_loss": (lambda v: 0.0 <= v < 1.0, "a probability 0 <= p < 1"),
    "beacon_delay_s": (lambda v: 0.0 <= v <= 2.0, "a number 0..2 (s)"),
    "beacon_duplicate": (lambda v: 0.0 <= v <= 1.0, "a probability 0..1"),
    "beacon_reorder": (lambda v: 0.0 <= v <= 1.0, "a probability 0..1"),
    "clock_offset_s": (lambda v: abs(v) <= 3600.0, "a number -3600..3600 (s)"),
}


class _Problems:
    def __init__(self, where: str) -> None:
        self.where = where
        self.items: list[str] = []

    def bad(self, path: str, value: Any, expect: str) -> None:
        self.items.append(f"{self.where}: {path} = {value!r}: expected {expect}")

    def note(self, path: str, text: str) -> None:
        self.items.append(f"{self.where}: {path}: {text}")


def _number(p: _Problems, raw: dict, key: str, path: str, default: Any, check=None,
            expect: str = "a finite number", allow_none: bool = False) -> Any:
    if key not in raw:
        return default
    v = raw[key]
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        p.bad(path, v, expect)
        return default
    if check is not None and not check(v):
        p.bad(path, v, expect)
        return default
    return float(v)


def _mapping(p: _Problems, raw: Any, path: str, known: tuple[str, ...]) -> dict:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        p.bad(path, raw, "a mapping")
        return {}
    for key in raw:
        if key not in known:
            p.note(f"{path}.{key}" if path else str(key), f"unknown key (known here: {', '.join(known)})")
    return raw


def _point(p: _Problems, raw: Any, path: str) -> Point | None:
    if not isinstance(raw, dict):
        p.bad(path, raw, "a mapping {north: N, east: E} (metres from the origin)")
        return None
    m = _mapping(p, raw, path, ("north", "east"))
    if "north" not in m or "east" not in m:
        p.bad(path, raw, "both north and east (metres from the origin)")
        return None
    before = len(p.items)
    n = _number(p, m, "north", f"{path}.north", 0.0, lambda v: abs(v) <= 1e6, "a number of metres, |x| <= 1e6")
    e = _number(p, m, "east", f"{path}.east", 0.0, lambda v: abs(v) <= 1e6, "a number of metres, |x| <= 1e6")
    return None if len(p.items) > before else Point(n, e)


def _apf(p: _Problems, raw: Any) -> dict[str, Any]:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        p.bad("apf", raw, "a mapping of controller parameters (any ApfParams field, plus preset)")
        return {}
    hints = typing.get_type_hints(ApfParams)
    out: dict[str, Any] = {}
    for key, v in raw.items():
        path = f"apf.{key}"
        if key == "preset":
            if v not in PRESETS:
                p.bad(path, v, f"one of {sorted(PRESETS)}")
            else:
                out[key] = v
            continue
        if key not in hints:
            p.note(path, f"unknown controller parameter (known: preset, {', '.join(sorted(h for h in hints if h != 'preset'))})")
            continue
        tp = hints[key]
        if tp is bool:
            if not isinstance(v, bool):
                p.bad(path, v, "true or false")
                continue
        elif tp is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                p.bad(path, v, "a finite number")
                continue
            v = float(v)
            if v < 0:
                p.bad(path, v, "a number >= 0")
                continue
        out[key] = v
    if len(p.items) == 0:
        try:
            params = make_params(out.get("preset", DEFAULT_PRESET), {k: v for k, v in out.items() if k != "preset"})
        except (ValueError, TypeError) as exc:
            p.note("apf", str(exc))
            return out
        for key in ("v_max", "d0", "alpha"):
            if getattr(params, key) <= 0:
                p.bad(f"apf.{key}", getattr(params, key), "a number > 0")
        if params.ds >= params.d0:
            p.bad("apf.ds", params.ds, f"less than apf.d0 ({params.d0})")
    return out


def _faults(p: _Problems, raw: Any) -> Faults:
    m = _mapping(p, raw, "faults", tuple(_FAULT_CHECKS))
    values = {}
    for key, (check, expect) in _FAULT_CHECKS.items():
        values[key] = _number(p, m, key, f"faults.{key}", getattr(Faults(), key), check, expect)
    return Faults(**values)


def _vehicle(p: _Problems, raw: Any, path: str) -> VehicleSpec | None:
    if not isinstance(raw, dict):
        p.bad(path, raw, "a mapping {id, start, waypoints, ...}")
        return None
    m = _mapping(p, raw, path, _VEHICLE_KEYS)
    before = len(p.items)
    vid = m.get("id")
    if isinstance(vid, bool) or not isinstance(vid, int) or not 0 <= vid <= 65535:
        p.bad(f"{path}.id", vid, "an integer 0..65535 (the beacon sender id)")
    start = _point(p, m.get("start"), f"{path}.start")
    hover = m.get("hover", False)
    if not isinstance(hover, bool):
        p.bad(f"{path}.hover", hover, "true or false")
        hover = False
    avoid = m.get("avoid", True)
    if not isinstance(avoid, bool):
        p.bad(f"{path}.avoid", avoid, "true or false")
    raw_wps = m.get("waypoints", [] if hover else None)
    wps: list[Point] = []
    if not isinstance(raw_wps, list) or (not raw_wps and not hover):
        p.bad(f"{path}.waypoints", raw_wps, "a non-empty list of {north, east} (or hover: true)")
    else:
        if hover and raw_wps:
            p.bad(f"{path}.waypoints", raw_wps, "no waypoints for a hovering vehicle (hover: true)")
        for i, w in enumerate(raw_wps):
            pt = _point(p, w, f"{path}.waypoints[{i}]")
            if pt is not None:
                wps.append(pt)
    v_max = _number(p, m, "v_max", f"{path}.v_max", None, lambda v: 0 < v <= 50, "a number 0 < v <= 50 (m/s)",
                    allow_none=True)
    alt = _number(p, m, "altitude_m", f"{path}.altitude_m", None, lambda v: 0 < v <= 500,
                  "a number 0 < h <= 500 (m)", allow_none=True)
    start_alt = _number(p, m, "start_altitude_m", f"{path}.start_altitude_m", None, lambda v: 0 < v <= 500,
                        "a number 0 < h <= 500 (m)", allow_none=True)
    delay = _number(p, m, "start_delay_s", f"{path}.start_delay_s", 0.0, lambda v: 0 <= v <= 3600,
                    "a number 0..3600 (s)")
    if len(p.items) > before:
        return None
    return VehicleSpec(vid, start, tuple(wps), v_max, avoid, hover, alt, start_alt, delay)


def _circle(p: _Problems, raw: Any) -> Circle | None:
    m = _mapping(p, raw, "circle", ("n", "radius_m", "min_spacing_m", "center"))
    before = len(p.items)
    n = m.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 4096:
        p.bad("circle.n", n, "an integer 1..4096 (number of vehicles)")
    radius = _number(p, m, "radius_m", "circle.radius_m", 200.0, lambda v: v > 0, "a number > 0 (m)")
    spacing = _number(p, m, "min_spacing_m", "circle.min_spacing_m", 40.0, lambda v: v >= 0, "a number >= 0 (m)")
    center = _point(p, m["center"], "circle.center") if "center" in m else Point(0.0, 0.0)
    if len(p.items) > before or center is None:
        return None
    return Circle(n, radius, spacing, center)


def from_dict(raw: Any, where: str = "<scenario>", overrides: tuple[str, ...] = ()) -> Scenario:
    """Validate a parsed YAML document (plus ``--set`` overrides) into a Scenario."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError([f"{where}: expected a YAML mapping at the top level, got {type(raw).__name__}"])
    p = _Problems(where)
    raw = apply_overrides(raw, overrides, p)
    top = _mapping(p, raw, "", _TOP_KEYS)
    name = top.get("name", Path(where).stem if where != "<scenario>" else "scenario")
    if not isinstance(name, str) or not name.strip():
        p.bad("name", name, "a non-empty string")
        name = "scenario"
    description = top.get("description", "")
    if not isinstance(description, str):
        p.bad("description", description, "a string")
        description = ""
    om = _mapping(p, top.get("origin"), "origin", ("lat", "lon", "alt_m"))
    lat = _number(p, om, "lat", "origin.lat", 39.4816, lambda v: -90 <= v <= 90, "a latitude in degrees -90..90")
    lon = _number(p, om, "lon", "origin.lon", -0.3462, lambda v: -180 <= v <= 180, "a longitude in degrees -180..180")
    alt = _number(p, om, "alt_m", "origin.alt_m", 0.0, lambda v: -500 <= v <= 9000, "a number -500..9000 (m AMSL)")
    altitude = _number(p, top, "altitude_m", "altitude_m", 10.0, lambda v: 0 < v <= 500, "a number 0 < h <= 500 (m)")
    separation = _number(p, top, "separation_m", "separation_m", 15.0, lambda v: v > 0, "a number > 0 (m)")
    max_time = _number(p, top, "max_time_s", "max_time_s", None, lambda v: v > 0, "a number > 0 (s) or null",
                       allow_none=True)
    apf = _apf(p, top.get("apf"))
    faults = _faults(p, top.get("faults"))

    circle = None
    vehicles: list[VehicleSpec] = []
    if "circle" in top and "vehicles" in top:
        p.note("circle", "give either vehicles or circle, not both")
    elif "circle" in top:
        circle = _circle(p, top["circle"])
        if circle is not None:
            vehicles = list(circle.vehicles())
    else:
        raw_v = top.get("vehicles")
        if not isinstance(raw_v, list) or not raw_v:
            p.bad("vehicles", raw_v, "a non-empty list of vehicles (or a circle: section)")
        else:
            for i, rv in enumerate(raw_v):
                v = _vehicle(p, rv, f"vehicles[{i}]")
                if v is not None:
                    vehicles.append(v)
    seen: set[int] = set()
    for v in vehicles:
        if v.id in seen:
            p.bad("vehicles", v.id, "unique vehicle ids (this id appears twice)")
        seen.add(v.id)
    if vehicles and all(v.hover for v in vehicles):
        p.note("vehicles", "at least one vehicle must fly a route (all are hover: true)")
    if p.items:
        raise ConfigError(p.items)
    return Scenario(name=name, vehicles=tuple(vehicles), origin=(lat, lon, alt), altitude_m=altitude,
                    apf=apf, faults=faults, separation_m=separation, max_time_s=max_time,
                    description=description, circle=circle, source=where)


def load(path: str | Path, overrides: tuple[str, ...] = ()) -> Scenario:
    """Read and validate a scenario file; raises ConfigError naming every problem."""
    return from_dict(read_yaml(path), str(path), overrides)


# --------------------------------------------------------------------------------------
# --set key.path=value

def apply_overrides(raw: dict, overrides: tuple[str, ...] | list[str], problems: Any = None) -> dict:
    """A deep copy of ``raw`` with each ``key.path=value`` applied (value parsed as YAML).

    Path parts that are integers index lists (``vehicles.1.v_max=5``). Problems are
    collected in ``problems`` (a :class:`_Problems`) or raised as ConfigError.
    """
    own = problems is None
    p = problems if problems is not None else _Problems("--set")
    out = copy.deepcopy(raw)
    for assignment in overrides:
        key_path, sep, text = assignment.partition("=")
        if not sep or not key_path.strip():
            p.items.append(f"--set {assignment!r}: expected key.path=value")
            continue
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError as exc:
            p.items.append(f"--set {assignment!r}: value is not valid YAML ({exc})")
            continue
        parts = key_path.strip().split(".")
        node: Any = out
        ok = True
        for depth, part in enumerate(parts[:-1]):
            here = ".".join(parts[:depth + 1])
            if isinstance(node, list):
                idx = _index(part, node)
                if idx is None:
                    p.items.append(f"--set {assignment!r}: {here}: no such item "
                                   f"(a vehicle id, or a list position 0..{len(node) - 1})")
                    ok = False
                    break
                node = node[idx]
            elif isinstance(node, dict):
                child = node.get(part)
                if child is None:
                    child = node[part] = {}
                node = child
            else:
                ok = False
                break
            if not isinstance(node, (dict, list)):
                p.items.append(f"--set {assignment!r}: {here} is not a section")
                ok = False
                break
        if not ok:
            continue
        last = parts[-1]
        if isinstance(node, list):
            idx = _index(last, node)
            if idx is None:
                p.items.append(f"--set {assignment!r}: {key_path}: no such list item")
                continue
            node[idx] = value
        else:
            node[last] = value
    if own and p.items:
        raise ConfigError(p.items)
    return out


def _index(part: str, node: list) -> int | None:
    """A list item by number: the vehicle with that ``id`` in a list of vehicles (items are
    mappings with ids), else the position in the list."""
    try:
        idx = int(part)
    except ValueError:
        return None
    if node and all(isinstance(item, dict) and "id" in item for item in node):
        for pos, item in enumerate(node):
            if item["id"] == idx:
                return pos
        return None
    return idx if 0 <= idx < len(node) else None
