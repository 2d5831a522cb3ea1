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

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from apfd.config import (ALTITUDE_M, APF_PARAMS, ConfigError, Range, apply_set, build, check_apf_values, check_params,
                         non_negative, opt, positive, read_yaml, show)
from apfd.core.apf import ApfParams
from apfd.core.presets import PRESETS, make_params

__all__ = ["Point", "Faults", "VehicleSpec", "Circle", "Scenario", "load", "from_dict",
           "apply_overrides", "ConfigError"]

DEFAULT_PRESET = "paper"  # scenario files reproduce the paper unless they say otherwise
COORDINATE_M = Range(-1e5, 1e5, "m from the origin, |x| <= 100 km")
PROBABILITY = Range(0.0, 1.0, "probability")


@dataclass(frozen=True, slots=True)
class Point:
    """A horizontal position, metres north and east of the scenario origin."""

    north: float = opt(check=COORDINATE_M)
    east: float = opt(check=COORDINATE_M)


@dataclass(frozen=True, slots=True)
class Faults:
    """What goes wrong, for every vehicle alike."""

    gps_error_m: float = opt(0.0, non_negative(25.0, "m"), doc="GPS error radius (wandering offset, apfd.sim.model)")
    beacon_loss: float = opt(0.0, Range(0.0, 0.999, "probability < 1"),
                             doc="probability that one beacon misses one receiver")
    beacon_delay_s: float = opt(0.0, non_negative(2.0, "s"), doc="every beacon arrives this much later")
    beacon_duplicate: float = opt(0.0, PROBABILITY, doc="probability that a beacon arrives twice")
    beacon_reorder: float = opt(0.0, PROBABILITY, doc="probability that a beacon is held back 0.2-0.5 s")
    clock_offset_s: float = opt(0.0, Range(-3600.0, 3600.0, "s"),
                                doc="senders' timestamp clocks differ by +-this (alternating)")


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    id: int = opt(check=Range(0, 65535, "the beacon sender id"))
    start: Point = opt(doc="where it takes off")
    waypoints: tuple[Point, ...] = opt((), doc="its route (none for a hovering vehicle)")
    v_max: float | None = opt(None, APF_PARAMS["v_max"],
                              doc="per-vehicle override of apf.v_max")
    avoid: bool = opt(True, doc="false: flies its route ignoring everyone (it still beacons)")
    hover: bool = opt(False, doc="holds its start for the whole run, beaconing")
    altitude_m: float | None = opt(None, ALTITUDE_M, doc="mission altitude (None: the scenario's altitude_m)")
    start_altitude_m: float | None = opt(None, ALTITUDE_M, doc="airborne here at the start (None: the mission altitude)")
    start_delay_s: float = opt(0.0, non_negative(3600.0, "s"), doc="hovers at its start this long before setting off")

    def validate(self) -> list[tuple[str, str]]:
        if self.hover and self.waypoints:
            return [("waypoints", "expected no waypoints for a hovering vehicle (hover: true)")]
        if not self.hover and not self.waypoints:
            return [("waypoints", "expected a non-empty list of {north, east} (or hover: true)")]
        return []


@dataclass(frozen=True, slots=True)
class Circle:
    """``n`` vehicles evenly on a circle, each flying to the diametrically opposite point.

    The radius grows to keep at least ``min_spacing_m`` between neighbours on the circle,
    so one file scales from 2 to 256 vehicles (``--set circle.n=256``).
    """

    n: int = opt(check=Range(1, 4096, "number of vehicles"))
    radius_m: float = opt(200.0, positive(1e4, "m"))
    min_spacing_m: float = opt(40.0, non_negative(1000.0, "m"))
    center: Point = opt(Point(0.0, 0.0))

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


@dataclass(frozen=True, slots=True)
class Origin:
    lat: float = opt(39.4816, Range(-90, 90, "degrees"), "a latitude in degrees -90..90")
    lon: float = opt(-0.3462, Range(-180, 180, "degrees"), "a longitude in degrees -180..180")
    alt_m: float = opt(0.0, Range(-500, 9000, "m AMSL"))


@dataclass(frozen=True)
class ScenarioFile:
    """A scenario file's keys: the model :func:`from_dict` validates before building a Scenario."""

    name: str | None = opt(None, lambda v: bool(v.strip()), "a non-empty string")
    description: str = opt("", doc="free text for reports")
    origin: Origin = opt(Origin(), doc="geodetic origin of the local north/east frame")
    altitude_m: float = opt(10.0, ALTITUDE_M)
    apf: dict[str, Any] = opt({}, doc="any ApfParams field, plus preset, for every vehicle")
    faults: Faults = opt(Faults())
    separation_m: float = opt(15.0, positive(1000.0, "m"), doc="below this is a loss of separation")
    max_time_s: float | None = opt(None, positive(1e6, "s, or null"), doc="simulated-time limit (default: derived)")
    vehicles: tuple[VehicleSpec, ...] | None = opt(None)
    circle: Circle | None = opt(None)

    def validate(self) -> list[tuple[str, str]]:
        if self.circle is not None and self.vehicles is not None:
            return [("circle", "give either vehicles or circle, not both")]
        if self.circle is None and not self.vehicles:
            return [("vehicles", "expected a non-empty list of vehicles (or a circle: section)")]
        return []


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
# Validation: the model (apfd.config), then the rules between vehicles

def _apf(raw: Any, where: str, problems: list[str]) -> dict[str, Any]:
    """A scenario's ``apf``: ``preset`` plus controller parameters, checked as apf.overrides are."""
    if not isinstance(raw, dict):
        problems.append(f"{where}: apf = {show(raw)}: expected a mapping of controller parameters "
                        "(any ApfParams field, plus preset)")
        return {}
    values = {k: v for k, v in raw.items() if k != "preset"}
    out = check_apf_values(values, "apf", where, problems)
    if "preset" in raw:
        if raw["preset"] not in PRESETS:
            problems.append(f"{where}: apf.preset = {show(raw['preset'])}: expected one of {sorted(PRESETS)}")
            return out
        out["preset"] = raw["preset"]
    return out


def from_dict(raw: Any, where: str = "<scenario>", overrides: tuple[str, ...] = ()) -> Scenario:
    """Validate a parsed YAML document (plus ``--set`` overrides) into a Scenario."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError([f"{where}: expected a YAML mapping at the top level, got {type(raw).__name__}"])
    problems: list[str] = []
    raw = apply_set(raw, overrides, problems)
    spec = build(ScenarioFile, raw, "", problems, where)
    apf = _apf(raw.get("apf", {}), where, problems)
    if spec is None or problems:
        raise ConfigError(problems)
    vehicles = spec.circle.vehicles() if spec.circle is not None else spec.vehicles
    preset = apf.get("preset", DEFAULT_PRESET)
    over = {k: v for k, v in apf.items() if k != "preset"}
    for v_max in sorted({v.v_max for v in vehicles if v.v_max is not None}) or [None]:
        params = make_params(preset, over if v_max is None else {**over, "v_max": v_max})
        problems += check_params(params, where)
    seen: set[int] = set()
    for v in vehicles:
        if v.id in seen:
            problems.append(f"{where}: vehicles = {v.id}: expected unique vehicle ids (this id appears twice)")
        seen.add(v.id)
    if all(v.hover for v in vehicles):
        problems.append(f"{where}: vehicles: at least one vehicle must fly a route (all are hover: true)")
    if problems:
        raise ConfigError(sorted(set(problems), key=problems.index))
    name = spec.name or (Path(where).stem if where != "<scenario>" else "scenario")
    o = spec.origin
    return Scenario(name=name, vehicles=tuple(vehicles), origin=(o.lat, o.lon, o.alt_m),
                    altitude_m=spec.altitude_m, apf=apf, faults=spec.faults, separation_m=spec.separation_m,
                    max_time_s=spec.max_time_s, description=spec.description, circle=spec.circle, source=where)


def load(path: str | Path, overrides: tuple[str, ...] = ()) -> Scenario:
    """Read and validate a scenario file; raises ConfigError naming every problem."""
    return from_dict(read_yaml(path), str(path), overrides)


def apply_overrides(raw: dict, overrides: tuple[str, ...] | list[str]) -> dict:
    """A deep copy of ``raw`` with each ``key.path=value`` applied (:func:`apfd.config.apply_set`)."""
    problems: list[str] = []
    out = apply_set(raw, overrides, problems)
    if problems:
        raise ConfigError(problems)
    return out
