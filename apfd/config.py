"""One declarative config model: daemon configs and scenario files, their YAML and ``--set``.

Every value is a field of a frozen dataclass: its type hint, its default, its range (a
:class:`Range`, with the unit) and what it means (``doc``) sit in one place. The controller's
parameters (:class:`apfd.core.apf.ApfParams`) get theirs in :data:`APF_PARAMS`; a test
fails when a controller parameter has none. One validator (:func:`build`) and one ``--set``
applier (:func:`apply_set`) serve the daemon's config (here) and the simulators' scenarios
(:mod:`apfd.sim.scenario`) alike.

Unknown keys are errors (a typo must never be ignored). Every error names the file, the key
path, a short prefix of the value and what was expected, in the manner of Klipper's errors:

    configs/demo/uav0.yaml: apf.v_max = -3: expected a number 0.1..30 (m/s)

The YAML reader (:func:`read_yaml`) accepts UTF-8 text of at most :data:`MAX_FILE_BYTES`,
refuses duplicate keys, aliases (a 1 kB "billion laughs" file expands to gigabytes) and
nesting deeper than :data:`MAX_DEPTH`.
"""

from __future__ import annotations

import copy
import dataclasses
import ipaddress
import math
import re
import reprlib
import types
import typing
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import Any, Callable

import yaml

from apfd.core.apf import ApfParams
from apfd.core.presets import PRESETS, make_params

MAX_FILE_BYTES = 1 << 20  # a config or scenario is a few kB; 1 MiB bounds memory and time
MAX_DEPTH = 32  # YAML nesting; our deepest document needs 5
VALUE_PREFIX_CHARS = 60  # an error quotes at most this much of a value


class ConfigError(ValueError):
    """All problems found in one config, each naming file, key path, value and expectation."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = VALUE_PREFIX_CHARS
_repr.maxlevel, _repr.maxdict, _repr.maxlist = 2, 4, 4


def show(value: Any) -> str:
    """A value as an error message quotes it: its repr, at most a short prefix."""
    text = _repr.repr(value)
    return text if len(text) <= VALUE_PREFIX_CHARS else text[:VALUE_PREFIX_CHARS] + "..."


# ---------------------------------------------------------------------------------------
# Fields: type (the hint), default, range, unit and meaning

@dataclass(frozen=True)
class Range:
    """A closed or half-open interval of numbers, with the unit (for the message)."""

    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    lo_open: bool = False  # lo itself is excluded (speeds and gains: > 0)

    def __call__(self, v: float) -> bool:
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return self.hi is None or v <= self.hi

    def describe(self, kind: str = "a number") -> str:
        """``a number > 0 and <= 30 (m/s)``, ``an integer 1..255``, ``a number >= 0 (s)``."""
        lo, hi = (f"{x:g}" if isinstance(x, float) else str(x) for x in (self.lo, self.hi))
        if self.lo is not None and self.hi is not None and not self.lo_open:
            text = f"{kind} {lo}..{hi}"
        elif self.lo is not None and self.hi is not None:
            text = f"{kind} > {lo} and <= {hi}"
        elif self.lo is not None:
            text = f"{kind} {'>' if self.lo_open else '>='} {lo}"
        else:
            text = f"{kind} <= {hi}"
        return f"{text} ({self.unit})" if self.unit else text


def positive(hi: float, unit: str = "") -> Range:
    """Speeds, gains, timeouts: strictly positive, and bounded."""
    return Range(0, hi, unit, lo_open=True)


def non_negative(hi: float, unit: str = "") -> Range:
    """Margins, radii, hold times (0 = off): never negative, and bounded."""
    return Range(0, hi, unit)


Check = Callable[[Any], bool]


def opt(default: Any = MISSING, check: Range | Check | None = None, expect: str = "", doc: str = "") -> Any:
    """A model field: default (none: the key is required), its check, what to say, what it means."""
    meta = {"check": check, "expect": expect, "doc": doc}
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata=meta)
    if default is MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def _kind(tp: Any) -> str:
    return {int: "an integer", float: "a finite number", bool: "true or false", str: "a string"}.get(tp, "a value")


def expectation(meta: typing.Mapping[str, Any], tp: Any) -> str:
    """What a field expects, as an error message says it."""
    if meta.get("expect"):
        return meta["expect"]
    check = meta.get("check")
    if isinstance(check, Range):
        return check.describe("an integer" if tp is int else "a number")
    return _kind(tp)


# ---------------------------------------------------------------------------------------
# The controller's parameters: a range for every ApfParams field (bools: None)

APF_PARAMS: dict[str, Range | None] = {
    # eq. 1, 3: ArduCopter's WPNAV_SPEED spans 0.1..20 m/s. Below 0.1 nothing flies, and a
    # subnormal v_max lets the squared norms that bound the command underflow to 0.
    "v_max": Range(0.1, 30.0, "m/s"),
    "d0": positive(1000.0, "m"),  # eq. 1 full-speed distance
    "ds": positive(1000.0, "m"),  # eq. 1 slow-down distance; below d0, see check_params
    "alpha": positive(10.0, "1/m"),  # eq. 3 repulsion scaling; at most 1/ds, see check_params
    "time_to_react": non_negative(300.0, "s"),  # eq. 2 gating horizon
    "altitude_gain_1_s": positive(10.0, "1/s"),
    "climb_max_m_s": positive(10.0, "m/s"),
    "descent_max_m_s": positive(10.0, "m/s"),
    "tie_break": None,
    # Turning the repulsion by angle t lets the command close on the neighbour by at most
    # v_max (1 - cos t): 29 % of v_max at the 45 deg this allows (the safe preset's).
    "tie_break_angle_deg": non_negative(45.0, "degrees"),
    "tie_break_front_deg": non_negative(180.0, "degrees"),
    "tie_break_miss_m": non_negative(100.0, "m"),
    "tie_break_coop_turn_m_s": non_negative(20.0, "m/s"),
    "coop_guard_m": non_negative(200.0, "m"),
    "coop_brake_m_s2": non_negative(20.0, "m/s^2, 0 = off"),
    "tie_break_hold_s": non_negative(60.0, "s"),
    "closing_gate": None,
    "gate_hold_s": non_negative(60.0, "s"),
    "gate_fade_m": non_negative(200.0, "m"),
    "min_radius_m": non_negative(1000.0, "m"),
    "predict": None,
    "max_predict_s": non_negative(10.0, "s"),
    "gps_margin_m": non_negative(50.0, "m"),
    "stale_after_s": positive(60.0, "s"),
    "stale_caution_radius_m": non_negative(1000.0, "m"),
    "stale_speed_m_s": positive(30.0, "m/s"),
    "accel_limit_m_s2": non_negative(50.0, "m/s^2, 0 = off"),
    "vertical_margin_m": non_negative(1000.0, "m, 0 = off"),
    "adsb_margin_m": non_negative(200.0, "m"),
    "adsb_time_to_react": non_negative(300.0, "s, 0 = same as time_to_react"),
    "evade_noncoop": None,
    "yield_radius_m": non_negative(1000.0, "m, 0 = off"),
}
_APF_HINTS = typing.get_type_hints(ApfParams)


def apf_field(name: str, doc: str) -> Any:
    """A config field that sets one controller parameter (None: the preset's value)."""
    return opt(None, APF_PARAMS[name], doc=doc)


def check_apf_values(raw: Any, path: str, where: str, problems: list[str]) -> dict[str, Any]:
    """Controller parameters by name (``apf.overrides``, a scenario's ``apf``): known, typed, in range."""
    out: dict[str, Any] = {}
    if not isinstance(raw, dict):
        problems.append(f"{where}: {path} = {show(raw)}: expected a mapping of controller parameters")
        return out
    known = sorted(APF_PARAMS)
    for key, value in raw.items():
        key_path = f"{path}.{key}"
        if key not in APF_PARAMS:
            problems.append(f"{where}: {key_path}: unknown controller parameter (known: {', '.join(known)})")
            continue
        tp = _APF_HINTS[key]
        converted = convert(value, tp, key_path, problems, where, {"check": APF_PARAMS[key]})
        if converted is not _BAD:
            out[key] = converted
    return out


def check_params(params: ApfParams, where: str, key: Callable[[str], str] = "apf.{}".format) -> list[str]:
    """The rules between controller parameters that make a command safe (docs/safety.md).

    With them, a neighbour inside ``ds`` that the controller reacts to outweighs any attraction:
    eq. 3 gives it at least ``v_max`` (``alpha * ds <= 1``), at full strength (a fade ends before
    ``ds``), and the vertical filter never hides it (``vertical_margin_m`` 0 or >= ``ds``).
    ``key`` names where a parameter is set (``apf.ds``, ``apf.overrides.min_radius_m``).
    """
    if params.ds >= params.d0:  # the rules below measure from ds: this one first
        return [f"{where}: {key('ds')} = {show(params.ds)}: expected less than {key('d0')} ({params.d0:g})"]
    out = []
    if params.alpha * params.ds > 1.0:
        out.append(f"{where}: {key('alpha')} = {show(params.alpha)}: expected at most 1/ds = {1 / params.ds:.4g} "
                   f"(eq. 3 must give at least v_max inside ds = {params.ds:g} m)")
    if params.gate_fade_m > 0 and params.min_radius_m < params.ds + params.gate_fade_m:
        out.append(f"{where}: {key('min_radius_m')} = {show(params.min_radius_m)}: expected at least ds + "
                   f"gate_fade_m = {params.ds + params.gate_fade_m:g} (a faded repulsion is full inside ds)")
    if 0 < params.vertical_margin_m < params.ds:
        out.append(f"{where}: {key('vertical_margin_m')} = {show(params.vertical_margin_m)}: expected 0 (off) "
                   f"or at least ds = {params.ds:g}")
    return out


# ---------------------------------------------------------------------------------------
# Network values

def check_destination(text: str) -> bool:
    """Where beacons go: loopback, a private or link-local LAN, or a multicast group.

    Never the limited broadcast 255.255.255.255 (every network the Pi is on, including the
    flight controller's), never a public address (beacons stay on the swarm's own network).
    """
    try:
        ip = ipaddress.IPv4Address(text)
    except ValueError:
        return False
    if ip == ipaddress.IPv4Address("255.255.255.255") or ip.is_unspecified:
        return False
    return ip.is_multicast or ip.is_loopback or ip.is_private or ip.is_link_local


def check_interface(text: str) -> bool:
    """An address of this machine to bind to (0.0.0.0: all); --check proves it exists."""
    try:
        ip = ipaddress.IPv4Address(text)
    except ValueError:
        return False
    return not ip.is_multicast and ip != ipaddress.IPv4Address("255.255.255.255")


_NET_URL = re.compile(r"^(udpin|udpout|tcpin|tcpout)://([A-Za-z0-9.\-]{1,253}):(\d{1,5})$")
_SERIAL_URL = re.compile(r"^serial://(/[^:\x00]{1,255})(:(\d{1,7}))?$")


def check_connection(text: str) -> bool:
    m = _NET_URL.match(text)
    if m:
        return 1 <= int(m.group(3)) <= 65535
    m = _SERIAL_URL.match(text)
    return m is not None and (m.group(3) is None or 1 <= int(m.group(3)) <= 4_000_000)


# ---------------------------------------------------------------------------------------
# The daemon's config

@dataclass(frozen=True)
class VehicleConfig:
    id: int = opt(1, Range(0, 65535), doc="beacon sender id, unique in the swarm")
    connection: str = opt("udpin://0.0.0.0:14550", check_connection,
                          "a MAVSDK URL: udpin://HOST:PORT, udpout://HOST:PORT (port 1..65535) "
                          "or serial:///dev/X:BAUD", "where the flight controller is")
    connect_timeout_s: float = opt(60.0, positive(3600.0, "s"))
    # ArduPilot's GCS failsafe watches heartbeats from SYSID_MYGCS (default 255).
    mavlink_system_id: int = opt(255, Range(1, 255))


COORDINATE_M = Range(-1e5, 1e5, "m from home, |x| <= 100 km")


@dataclass(frozen=True)
class WaypointConfig:
    """Either geodetic (lat, lon) or local (north, east) metres from home; not both."""

    lat: float | None = opt(None, Range(-90, 90, "degrees"), "a latitude in degrees -90..90")
    lon: float | None = opt(None, Range(-180, 180, "degrees"), "a longitude in degrees -180..180")
    north: float | None = opt(None, COORDINATE_M)
    east: float | None = opt(None, COORDINATE_M)

    def validate(self) -> list[tuple[str, str]]:
        geo = self.lat is not None and self.lon is not None
        local = self.north is not None and self.east is not None
        if geo == local or (geo and (self.north is not None or self.east is not None)) or \
                (local and (self.lat is not None or self.lon is not None)):
            return [("", "expected either {lat, lon} or {north, east}")]
        return []


ALTITUDE_M = positive(500.0, "m above home")


@dataclass(frozen=True)
class MissionConfig:
    altitude_m: float = opt(10.0, ALTITUDE_M)
    takeoff: bool = opt(True, doc="arm and take off when ready")
    land_at_end: bool = opt(True)
    exit_after_landing: bool = opt(True)
    arrival_radius_m: float = opt(1.0, positive(100.0, "m"))
    waypoints: tuple[WaypointConfig, ...] = opt(())
    # Several vehicles start their missions together (the simulators' stack engine).
    start_time_unix_s: float | None = opt(None, positive(4.1e9, "Unix time in seconds, or null"))


NAMED_PARAMS = ("v_max", "d0", "ds", "alpha", "time_to_react")  # apf.KEY; the rest go in apf.overrides


@dataclass(frozen=True)
class ApfConfig:
    preset: str = opt("safe", lambda v: v in PRESETS, f"one of {sorted(PRESETS)}")
    rate_hz: float = opt(10.0, Range(1, 100, "Hz"), doc="control ticks per second")
    v_max: float | None = apf_field("v_max", "maximum horizontal speed (eq. 1, 3)")
    d0: float | None = apf_field("d0", "full-speed distance to the waypoint (eq. 1)")
    ds: float | None = apf_field("ds", "slow-down distance (eq. 1)")
    alpha: float | None = apf_field("alpha", "repulsion scaling (eq. 3)")
    time_to_react: float | None = apf_field("time_to_react", "gating horizon (eq. 2)")
    overrides: dict[str, Any] = opt({}, doc="any other controller parameter by name (APF_PARAMS)")
    avoid: bool = opt(True, doc="false: fly the route ignoring others (still beacon); reference runs")

    def params(self) -> ApfParams:
        """The controller parameters: the preset, then every value set here."""
        named = {k: getattr(self, k) for k in NAMED_PARAMS if getattr(self, k) is not None}
        return make_params(self.preset, {**named, **self.overrides})


@dataclass(frozen=True)
class BeaconConfig:
    rate_hz: float = opt(5.0, Range(0.2, 50, "Hz"))
    port: int = opt(47800, Range(1, 65535), "a UDP port 1..65535")
    # Send to another port than we listen on: only for a network-fault relay in the simulator.
    send_port: int | None = opt(None, Range(1, 65535), "a UDP port 1..65535, or null")
    # 127.255.255.255 keeps demo and tests on loopback; a field config names the LAN
    # broadcast address or a multicast group (see README, "Beacons on a LAN").
    address: str = opt("127.255.255.255", check_destination,
                       "an IPv4 loopback, private-LAN or multicast address (never 255.255.255.255 "
                       "or a public address)")
    interface: str = opt("0.0.0.0", check_interface,
                         "an IPv4 address of this machine to bind / send multicast from (0.0.0.0: all)")
    key_file: str | None = opt(None)
    key_id: int = opt(1, Range(0, 255))
    previous_key_file: str | None = opt(None, doc="accepted too, for key rotation")
    previous_key_id: int = opt(0, Range(0, 255))
    require_key: bool = opt(True, doc="refuse to start without a key (off only in the demo)")
    neighbor_timeout_s: float = opt(3.0, positive(60.0, "s"))
    max_neighbors: int = opt(256, Range(1, 4096))
    freshness_s: float = opt(0.0, non_negative(60.0, "s, 0 = off"))
    epoch_file: str | None = opt(None, doc="boot counter for replay protection")
    # Fault injection: shifts our beacon timestamps, as a wrong clock would (stack tests).
    clock_offset_s: float = opt(0.0, Range(-3600, 3600, "s"), "a number of seconds within ±3600")


@dataclass(frozen=True)
class LogConfig:
    dir: str = opt("./flightlogs")
    format: str = opt("auto", lambda v: v in ("auto", "json", "console"), "one of auto, json, console")
    level: str = opt("info", lambda v: v in ("debug", "info", "warning", "error"),
                     "one of debug, info, warning, error")
    max_bytes: int = opt(50_000_000, Range(1, 1 << 40, "bytes per file"))
    keep_files: int = opt(20, Range(1, 100_000))
    fsync_interval_s: float = opt(1.0, positive(1.0, "s"), "a number in (0, 1] (s)")
    flight_format: str = opt("msgpack", lambda v: v in ("jsonl", "msgpack"),
                             "one of msgpack (the default: compact, several times cheaper per tick record than "
                             "JSON), jsonl (JSON lines, for jq); apfd-replay reads both")


@dataclass(frozen=True)
class SafetyConfig:
    mode: str = opt("normal", lambda v: v in ("normal", "shadow", "passive"),
                    "one of normal, shadow (compute and log, send nothing), passive (beacon only)")
    resume_after_link_loss: bool = opt(False)
    resume_after_pilot: bool = opt(False, doc="take control again when the pilot selects GUIDED")
    resume_after_gps: bool = opt(False, doc="resume the mission when the GPS fix returns")
    on_restart: str = opt("hold", lambda v: v in ("hold", "resume"), "one of hold, resume")
    watchdog_s: float = opt(1.0, Range(0.1, 5, "s"))
    telemetry_timeout_s: float = opt(1.0, positive(60.0, "s"))
    min_gps_fix: int = opt(3, Range(2, 6, "3 = 3D fix"))
    min_satellites: int = opt(6, Range(0, 64))
    max_gps_error_m: float = opt(10.0, positive(100.0, "m, the GPS's reported accuracy"))
    # A close vehicle that falls silent in the air is remembered this long after the
    # neighbour table forgets it, so the safe preset's caution stays on (docs/safety.md).
    silent_neighbor_memory_s: float = opt(30.0, non_negative(3600.0, "s"))
    arm_timeout_s: float = opt(120.0, positive(3600.0, "s"))


@dataclass(frozen=True)
class GcsConfig:
    """What apfd tells the ground station through the autopilot (docs/operator.md)."""

    statustext: bool = opt(True, doc="STATUSTEXT on state changes, manoeuvres, failsafes, stop")
    statustext_per_s: float = opt(2.0, Range(0.1, 10, "messages per second"))
    adsb_out: bool = opt(True, doc="beacon neighbours as ADSB_VEHICLE: the swarm on the ground station's map")
    adsb_per_vehicle_hz: float = opt(1.0, Range(0.1, 5, "Hz per neighbour"))
    adsb_total_hz: float = opt(5.0, Range(0.1, 20, "messages per second"))


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    apf: ApfConfig = field(default_factory=ApfConfig)
    beacon: BeaconConfig = field(default_factory=BeaconConfig)
    log: LogConfig = field(default_factory=LogConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    gcs: GcsConfig = field(default_factory=GcsConfig)
    source: str = field(default="<defaults>", compare=False)


# ---------------------------------------------------------------------------------------
# The validator: raw YAML values -> model objects (one for configs and scenarios)

_BAD = object()  # a value that failed (its problem is recorded)
MAX_STRING_CHARS = 4096


def convert(value: Any, tp: Any, path: str, problems: list[str], where: str,
            meta: typing.Mapping[str, Any] | None = None) -> Any:
    """``value`` checked against type ``tp`` and the field's check; ``_BAD`` if it fails."""
    meta = meta or {}
    given = value

    def bad(expect: str) -> Any:
        problems.append(f"{where}: {path} = {show(given)}: expected {expect}")
        return _BAD

    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in typing.get_args(tp):
            return None
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return convert(value, inner[0], path, problems, where, meta)
    check = meta.get("check")
    # A wrong type says the type, and the range when the field has one without its own words.
    typed_expect = check.describe(_kind(tp)) if isinstance(check, Range) and not meta.get("expect") else _kind(tp)
    if tp is bool:
        if not isinstance(value, bool):
            return bad("true or false")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return bad(typed_expect)
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return bad(typed_expect)
        value = float(value)
    elif tp is str:
        if not isinstance(value, str):
            return bad("a string")
        if len(value) > MAX_STRING_CHARS or "\x00" in value:
            return bad(f"a string of at most {MAX_STRING_CHARS} characters, without NUL")
    elif origin is dict:
        if not isinstance(value, dict):
            return bad("a mapping")
        return dict(value)
    elif origin is tuple:
        if not isinstance(value, list):
            return bad("a list")
        item_tp = typing.get_args(tp)[0]
        items = [convert(v, item_tp, f"{path}[{i}]", problems, where) for i, v in enumerate(value)]
        return _BAD if any(i is _BAD for i in items) else tuple(items)
    elif dataclasses.is_dataclass(tp):
        obj = build(tp, value, path, problems, where)
        return _BAD if obj is None else obj
    else:  # pragma: no cover - a schema bug, not a user error
        raise TypeError(f"unsupported config type {tp}")
    if check is not None and not check(value):
        return bad(expectation(meta, tp))
    return value


def build(cls: Any, raw: Any, path: str, problems: list[str], where: str) -> Any:
    """A ``cls`` from a mapping: unknown and missing keys, every field converted and checked,
    then the object's own ``validate()`` (rules between its fields). None when anything failed."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        problems.append(f"{where}: {path or '<top>'} = {show(raw)}: expected a mapping")
        return None
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    before = len(problems)
    for key in raw:
        if key not in fields:
            known = ", ".join(sorted(fields))
            problems.append(f"{where}: {path + '.' if path else ''}{key}: unknown key (known here: {known})")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key_path = f"{path}.{name}" if path else name
        if name not in raw:
            if f.default is MISSING and f.default_factory is MISSING:
                problems.append(f"{where}: {key_path}: missing: expected {expectation(f.metadata, hints[name])}")
            continue
        value = convert(raw[name], hints[name], key_path, problems, where, f.metadata)
        if value is not _BAD:
            values[name] = value
    if len(problems) > before:
        return None
    obj = cls(**values)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        for key, msg in validate():
            key_path = ".".join(p for p in (path, key) if p)
            value = raw.get(key) if key else raw
            problems.append(f"{where}: {key_path or '<top>'} = {show(value)}: {msg}")
    return None if len(problems) > before else obj


# ---------------------------------------------------------------------------------------
# --set key.path=value (one applier for configs and scenarios)

def parse_value(text: str) -> Any:
    """A ``--set`` value: YAML, read like a file (no aliases, bounded)."""
    return _load_text(text) if text.strip() else ""


def apply_set(raw: dict, assignments: typing.Iterable[str], problems: list[str]) -> dict:
    """A deep copy of ``raw`` with each ``key.path=value`` applied (the value read as YAML).

    Path parts that are integers index lists: a list of mappings with ``id`` keys by id
    (``vehicles.1.v_max=5`` is the vehicle with id 1), any other list by position
    (``vehicles.0.waypoints.0.north=300``). Problems go to ``problems``.
    """
    out = copy.deepcopy(raw)
    for assignment in assignments:
        key_path, sep, text = assignment.partition("=")
        if not sep or not key_path.strip():
            problems.append(f"--set {show(assignment)}: expected key.path=value")
            continue
        try:
            value = parse_value(text)
        except ConfigError as exc:
            problems.append(f"--set {show(assignment)}: value is not valid YAML ({exc.problems[0]})")
            continue
        parts = key_path.strip().split(".")
        node: Any = out
        for depth, part in enumerate(parts[:-1]):
            here = ".".join(parts[:depth + 1])
            if isinstance(node, list):
                idx = _index(part, node)
                if idx is None:
                    problems.append(f"--set {show(assignment)}: {here}: no such item "
                                    f"(a vehicle id, or a list position 0..{len(node) - 1})")
                    break
                node = node[idx]
            else:
                child = node.get(part)
                if child is None:
                    child = node[part] = {}
                node = child
            if not isinstance(node, (dict, list)):
                problems.append(f"--set {show(assignment)}: {here} is not a section")
                break
        else:
            last = parts[-1]
            if isinstance(node, list):
                idx = _index(last, node)
                if idx is None:
                    problems.append(f"--set {show(assignment)}: {key_path}: no such list item")
                    continue
                node[idx] = value
            else:
                node[last] = value
    return out


def _index(part: str, node: list) -> int | None:
    try:
        idx = int(part)
    except ValueError:
        return None
    if node and all(isinstance(item, dict) and "id" in item for item in node):
        return next((pos for pos, item in enumerate(node) if item["id"] == idx), None)
    return idx if 0 <= idx < len(node) else None


# ---------------------------------------------------------------------------------------
# Loading the daemon's config

def _check_cross_fields(cfg: Config, where: str, problems: list[str]) -> None:
    def key(name: str) -> str:  # where the value was set (overrides win, as in params())
        return f"apf.{name}" if name in NAMED_PARAMS and name not in cfg.apf.overrides else f"apf.overrides.{name}"

    problems += check_params(cfg.apf.params(), where, key)
    if cfg.beacon.rate_hz * cfg.beacon.neighbor_timeout_s < 2:
        problems.append(
            f"{where}: beacon.neighbor_timeout_s = {cfg.beacon.neighbor_timeout_s:g}: expected at least "
            f"two beacon periods ({2 / cfg.beacon.rate_hz:g} s at {cfg.beacon.rate_hz:g} Hz)")


def from_dict(raw: Any, where: str = "<config>", overrides: tuple[str, ...] = ()) -> Config:
    """Validate a parsed YAML document (plus ``--set`` overrides) into a Config."""
    problems: list[str] = []
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError([f"{where}: expected a YAML mapping at the top level, got {type(raw).__name__}"])
    raw = apply_set(raw, overrides, problems)
    cfg = build(Config, raw, "", problems, where)
    if cfg is not None:
        overrides = check_apf_values(cfg.apf.overrides, "apf.overrides", where, problems)
        if not problems:
            cfg = dataclasses.replace(cfg, apf=dataclasses.replace(cfg.apf, overrides=overrides))
            _check_cross_fields(cfg, where, problems)
    if problems:
        raise ConfigError(problems)
    return dataclasses.replace(cfg, source=where)


# ---------------------------------------------------------------------------------------
# YAML: UTF-8, bounded, no aliases, no duplicate keys

class _StrictLoader(yaml.SafeLoader):
    """PyYAML's safe loader without aliases, duplicate keys or deep nesting."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not accepted: write the value out", event.start_mark)
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"nested deeper than {MAX_DEPTH} levels", self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, "a mapping key must be a plain value", key_node.start_mark) from None
            if first is not None:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {show(key)} (first at line {first.line + 1})", key_node.start_mark)
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep)


# YAML 1.1 reads 1e6 (no dot) as a string; people mean a number (YAML 1.2 agrees).
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$"), list("-+0123456789"))


def _load_text(text: str, where: str = "") -> Any:
    prefix = f"{where}: " if where else ""
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError([f"{prefix}not valid YAML{at}: {getattr(exc, 'problem', None) or exc}"]) from None
    except RecursionError:  # pragma: no cover - MAX_DEPTH stops it first
        raise ConfigError([f"{prefix}not valid YAML: nested too deeply"]) from None


def read_yaml(path: str | Path) -> Any:
    """A YAML file's document; unreadable, too large, non-UTF-8 or malformed files raise
    ConfigError naming the file and the place."""
    where = str(path)
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError([f"{where}: cannot read: {exc.strerror or exc}"]) from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError([f"{where}: larger than {MAX_FILE_BYTES} bytes: not a config"])
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ConfigError([f"{where}: not UTF-8 text (byte 0x{data[exc.start]:02x} at line {line}, "
                           f"offset {exc.start}): save the file as UTF-8"]) from None
    return _load_text(text, where)


def load(path: str | Path, overrides: tuple[str, ...] = ()) -> Config:
    """Read and validate a YAML config file; raises ConfigError naming every problem."""
    return from_dict(read_yaml(path), str(path), overrides)
