"""One YAML file -> one typed, frozen config object.

Every section is a frozen dataclass; a field's type and its ``check`` say what is valid.
Unknown keys are errors (a typo must never be ignored). Every error names the file, the key
path, the value and what was expected, in the manner of Klipper's config errors:

    configs/demo/uav0.yaml: apf.v_max = -3: expected a number > 0

``--set key.path=value`` overrides go through the same validation (the value is read as YAML).
"""

from __future__ import annotations

import copy

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import yaml

from apfd.core.apf import ApfParams
from apfd.core.presets import PRESETS, make_params


class ConfigError(ValueError):
    """All problems found in one config, each naming file, key path, value and expectation."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


Check = Callable[[Any], bool]


def opt(default: Any, check: Check | None = None, expect: str = "", doc: str = "") -> Any:
    """A config field: default, an extra validity check and what to say when it fails."""
    meta = {"check": check, "expect": expect, "doc": doc}
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata=meta)
    return field(default=default, metadata=meta)


def positive(v: Any) -> bool:
    return v > 0


def non_negative(v: Any) -> bool:
    return v >= 0


def fraction(v: Any) -> bool:
    return 0.0 <= v <= 1.0


CONNECTION_SCHEMES = ("udpin://", "udpout://", "serial://", "tcpout://", "tcpin://")


@dataclass(frozen=True)
class VehicleConfig:
    id: int = opt(1, lambda v: 0 <= v <= 65535, "an integer 0..65535", "beacon sender id")
    connection: str = opt("udpin://0.0.0.0:14550", lambda v: v.startswith(CONNECTION_SCHEMES),
                          "a MAVSDK URL: udpin://HOST:PORT, udpout://HOST:PORT or serial:///dev/X:BAUD")
    connect_timeout_s: float = opt(60.0, positive, "a number > 0")
    # ArduPilot's GCS failsafe watches heartbeats from SYSID_MYGCS (default 255).
    mavlink_system_id: int = opt(255, lambda v: 1 <= v <= 255, "an integer 1..255")


@dataclass(frozen=True)
class WaypointConfig:
    """Either geodetic (lat, lon) or local (north, east) metres from home; not both."""

    lat: float | None = opt(None, lambda v: -90 <= v <= 90, "a latitude in degrees -90..90")
    lon: float | None = opt(None, lambda v: -180 <= v <= 180, "a longitude in degrees -180..180")
    north: float | None = opt(None)
    east: float | None = opt(None)

    def validate(self) -> str | None:
        geo = self.lat is not None and self.lon is not None
        local = self.north is not None and self.east is not None
        if geo == local or (geo and (self.north is not None or self.east is not None)) or \
                (local and (self.lat is not None or self.lon is not None)):
            return "expected either {lat, lon} or {north, east}"
        return None


@dataclass(frozen=True)
class MissionConfig:
    altitude_m: float = opt(10.0, positive, "a number > 0 (metres above home)")
    takeoff: bool = opt(True, doc="arm and take off when ready")
    land_at_end: bool = opt(True)
    exit_after_landing: bool = opt(True)
    arrival_radius_m: float = opt(1.0, positive, "a number > 0")
    waypoints: tuple[WaypointConfig, ...] = opt(())
    # Several vehicles start their missions together (the simulators' stack engine).
    start_time_unix_s: float | None = opt(None, positive, "a Unix time in seconds, or null")


NAMED_PARAMS = ("v_max", "d0", "ds", "alpha", "time_to_react")  # apf.KEY; the rest go in apf.overrides


@dataclass(frozen=True)
class ApfConfig:
    preset: str = opt("safe", lambda v: v in PRESETS, f"one of {sorted(PRESETS)}")
    rate_hz: float = opt(10.0, lambda v: 1 <= v <= 100, "a number 1..100")
    v_max: float | None = opt(None, positive, "a number > 0 (m/s)")
    d0: float | None = opt(None, positive, "a number > 0 (m)")
    ds: float | None = opt(None, positive, "a number > 0 (m)")
    alpha: float | None = opt(None, positive, "a number > 0 (1/m)")
    time_to_react: float | None = opt(None, non_negative, "a number >= 0 (s)")
    overrides: dict[str, Any] = opt({}, doc="any other controller parameter by name")
    avoid: bool = opt(True, doc="false: fly the route ignoring others (still beacon); reference runs")

    def params(self) -> ApfParams:
        """The controller parameters: the preset, then every value set here."""
        named = {k: getattr(self, k) for k in NAMED_PARAMS if getattr(self, k) is not None}
        return make_params(self.preset, {**named, **self.overrides})


@dataclass(frozen=True)
class BeaconConfig:
    rate_hz: float = opt(5.0, lambda v: 0.2 <= v <= 50, "a number 0.2..50")
    port: int = opt(47800, lambda v: 1 <= v <= 65535, "a UDP port 1..65535")
    # Send to another port than we listen on: only for a network-fault relay in the simulator.
    send_port: int | None = opt(None, lambda v: 1 <= v <= 65535, "a UDP port 1..65535, or null")
    # 127.255.255.255 keeps demo and tests on loopback; a field config names the LAN
    # broadcast address or a multicast group (see README, "Beacons on a LAN").
    address: str = opt("127.255.255.255", expect="an IPv4 address")
    interface: str = opt("0.0.0.0", expect="an IPv4 address to bind / send multicast from")
    key_file: str | None = opt(None)
    key_id: int = opt(1, lambda v: 0 <= v <= 255, "an integer 0..255")
    previous_key_file: str | None = opt(None, doc="accepted too, for key rotation")
    previous_key_id: int = opt(0, lambda v: 0 <= v <= 255, "an integer 0..255")
    require_key: bool = opt(True, doc="refuse to start without a key (off only in the demo)")
    neighbor_timeout_s: float = opt(3.0, positive, "a number > 0 (s)")
    max_neighbors: int = opt(256, lambda v: 1 <= v <= 4096, "an integer 1..4096")
    freshness_s: float = opt(0.0, non_negative, "a number >= 0 (s, 0 = off)")
    epoch_file: str | None = opt(None, doc="boot counter for replay protection")
    # Fault injection: shifts our beacon timestamps, as a wrong clock would (stack tests).
    clock_offset_s: float = opt(0.0, lambda v: abs(v) <= 3600, "a number of seconds within ±3600")


@dataclass(frozen=True)
class LogConfig:
    dir: str = opt("./flightlogs")
    format: str = opt("auto", lambda v: v in ("auto", "json", "console"), "one of auto, json, console")
    level: str = opt("info", lambda v: v in ("debug", "info", "warning", "error"),
                     "one of debug, info, warning, error")
    max_bytes: int = opt(50_000_000, positive, "an integer > 0 (bytes per file)")
    keep_files: int = opt(20, positive, "an integer > 0")
    fsync_interval_s: float = opt(1.0, lambda v: 0 < v <= 1.0, "a number in (0, 1] (s)")


@dataclass(frozen=True)
class SafetyConfig:
    mode: str = opt("normal", lambda v: v in ("normal", "shadow", "passive"),
                    "one of normal, shadow (compute and log, send nothing), passive (beacon only)")
    resume_after_link_loss: bool = opt(False)
    resume_after_pilot: bool = opt(False, doc="take control again when the pilot selects GUIDED")
    resume_after_gps: bool = opt(False, doc="resume the mission when the GPS fix returns")
    on_restart: str = opt("hold", lambda v: v in ("hold", "resume"), "one of hold, resume")
    watchdog_s: float = opt(1.0, lambda v: 0.1 <= v <= 5, "a number 0.1..5 (s)")
    telemetry_timeout_s: float = opt(1.0, positive, "a number > 0 (s)")
    min_gps_fix: int = opt(3, lambda v: 2 <= v <= 6, "an integer 2..6 (3 = 3D fix)")
    min_satellites: int = opt(6, lambda v: 0 <= v <= 64, "an integer 0..64")
    max_gps_error_m: float = opt(10.0, positive, "a number > 0 (m, the GPS's reported accuracy)")
    # A close vehicle that falls silent in the air is remembered this long after the
    # neighbour table forgets it, so the safe preset's caution stays on (docs/safety.md).
    silent_neighbor_memory_s: float = opt(30.0, non_negative, "a number >= 0 (s)")
    arm_timeout_s: float = opt(120.0, positive, "a number > 0 (s)")


@dataclass(frozen=True)
class GcsConfig:
    """What apfd tells the ground station through the autopilot (docs/operator.md)."""

    statustext: bool = opt(True, doc="STATUSTEXT on state changes, manoeuvres, failsafes, stop")
    statustext_per_s: float = opt(2.0, lambda v: 0.1 <= v <= 10, "a number 0.1..10 (messages per second)")
    adsb_out: bool = opt(True, doc="beacon neighbours as ADSB_VEHICLE: the swarm on the ground station's map")
    adsb_per_vehicle_hz: float = opt(1.0, lambda v: 0.1 <= v <= 5, "a number 0.1..5 (Hz per neighbour)")
    adsb_total_hz: float = opt(5.0, lambda v: 0.1 <= v <= 20, "a number 0.1..20 (messages per second)")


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
# Loading

def _convert(value: Any, tp: Any, path: str, problems: list[str], where: str) -> Any:
    """Check ``value`` against type ``tp``; returns the converted value or None on error."""
    def bad(expect: str) -> None:
        problems.append(f"{where}: {path} = {value!r}: expected {expect}")

    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in typing.get_args(tp):
            return None
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(value, inner[0], path, problems, where)
    if tp is bool:
        if isinstance(value, bool):
            return value
        return bad("true or false")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        return bad("an integer")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        return bad("a finite number")
    if tp is str:
        if isinstance(value, str):
            return value
        return bad("a string")
    if origin is dict:
        if isinstance(value, dict):
            return dict(value)
        return bad("a mapping")
    if origin is tuple:
        item_tp = typing.get_args(tp)[0]
        if not isinstance(value, list):
            return bad("a list")
        return tuple(_convert(v, item_tp, f"{path}[{i}]", problems, where) for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path, problems, where)
    raise TypeError(f"unsupported config type {tp}")


def _build(cls: Any, raw: Any, path: str, problems: list[str], where: str) -> Any:
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        problems.append(f"{where}: {path or '<top>'} = {raw!r}: expected a mapping")
        return None
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    for key in raw:
        if key not in fields:
            known = ", ".join(sorted(fields))
            problems.append(f"{where}: {path + '.' if path else ''}{key}: unknown key (known here: {known})")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in raw:
            continue
        key_path = f"{path}.{name}" if path else name
        before = len(problems)
        value = _convert(raw[name], hints[name], key_path, problems, where)
        if len(problems) > before:
            continue
        check = f.metadata.get("check")
        if check is not None and value is not None and not check(value):
            problems.append(f"{where}: {key_path} = {raw[name]!r}: expected {f.metadata.get('expect') or 'a valid value'}")
            continue
        values[name] = value
    try:
        obj = cls(**values)
    except TypeError as exc:  # pragma: no cover - schema bug, not user error
        problems.append(f"{where}: {path}: {exc}")
        return None
    validate = getattr(obj, "validate", None)
    if validate is not None:
        msg = validate()
        if msg:
            problems.append(f"{where}: {path} = {raw!r}: {msg}")
    return obj


def _apply_override(raw: dict[str, Any], assignment: str, problems: list[str]) -> None:
    key_path, sep, text = assignment.partition("=")
    if not sep or not key_path.strip():
        problems.append(f"--set {assignment!r}: expected key.path=value")
        return
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError as exc:
        problems.append(f"--set {assignment!r}: value is not valid YAML ({exc})")
        return
    node = raw
    parts = key_path.strip().split(".")
    for part in parts[:-1]:
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            problems.append(f"--set {assignment!r}: {part} is not a section")
            return
        node = child
    node[parts[-1]] = value


def _check_cross_fields(cfg: Config, where: str, problems: list[str]) -> None:
    hints = typing.get_type_hints(ApfParams)
    for name, value in cfg.apf.overrides.items():
        if name in hints and name != "preset":
            _convert(value, hints[name], f"apf.overrides.{name}", problems, where)
    if problems:
        return
    try:
        params = cfg.apf.params()
    except (ValueError, TypeError) as exc:
        problems.append(f"{where}: apf.overrides: {exc}")
        return
    if params.ds >= params.d0:
        problems.append(f"{where}: apf.ds = {params.ds}: expected less than apf.d0 ({params.d0})")
    if cfg.beacon.rate_hz * cfg.beacon.neighbor_timeout_s < 2:
        problems.append(
            f"{where}: beacon.neighbor_timeout_s = {cfg.beacon.neighbor_timeout_s}: expected at least "
            f"two beacon periods ({2 / cfg.beacon.rate_hz:g} s at {cfg.beacon.rate_hz:g} Hz)")


def from_dict(raw: Any, where: str = "<config>", overrides: tuple[str, ...] = ()) -> Config:
    """Validate a parsed YAML document (plus ``--set`` overrides) into a Config."""
    problems: list[str] = []
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError([f"{where}: expected a YAML mapping at the top level, got {type(raw).__name__}"])
    raw = copy.deepcopy(raw)
    for assignment in overrides:
        _apply_override(raw, assignment, problems)
    cfg = _build(Config, raw, "", problems, where)
    if cfg is not None and not problems:
        _check_cross_fields(cfg, where, problems)
    if problems:
        raise ConfigError(problems)
    return dataclasses.replace(cfg, source=where)


def read_yaml(path: str | Path) -> Any:
    """A YAML file's document; unreadable or malformed files raise ConfigError with the place."""
    where = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError([f"{where}: cannot read: {exc.strerror or exc}"]) from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError([f"{where}: not valid YAML{at}: {getattr(exc, 'problem', exc)}"]) from None
    return raw


def load(path: str | Path, overrides: tuple[str, ...] = ()) -> Config:
    """Read and validate a YAML config file; raises ConfigError naming every problem."""
    return from_dict(read_yaml(path), str(path), overrides)
