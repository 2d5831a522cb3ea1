"""The beacon wire format: one fixed-size, versioned, authenticated UDP datagram.

Pure: bytes in, values out. No clock, socket, file or environment is read here; the
transport (an asyncio UDP edge) and the key-file loader live in the shell.

Public API
----------
``Status``
    :class:`enum.IntFlag` of the sender's state: ``ARMED``, ``IN_AIR``, ``AVOIDING``,
    ``HOLDING``, ``GPS_OK``, ``LANDED``, ``PILOT`` (not avoiding: yielded to the pilot,
    passive or shadow mode, or avoidance off; receivers treat it as non-cooperative). Bit 7 is
    reserved and must be zero in version 1.
``Beacon``
    Frozen value: ``sender_id`` (u16), ``epoch`` (u16 boot counter: a sender increments it
    on every start so receivers' replay protection survives a restart), ``seq`` (u32,
    strictly increasing within an epoch), ``timestamp_us`` (u64, the sender's clock, whatever
    it is: receivers must not assume it agrees with theirs), ``lat_deg``, ``lon_deg``
    (WGS84), ``alt_m`` (AMSL), ``vel_ned_m_s`` (north, east, down), ``flags`` (``Status``),
    ``gps_error_m`` (the sender's horizontal position uncertainty, so a receiver can add it to
    its margin; carried in decimetres, ``GPS_ERROR_UNKNOWN_M`` = 25.5 m means "25.5 m or
    worse, or unknown", which is also the conservative default).
``Key(key_id, secret)``
    One HMAC key: id 1..255 (0 is reserved for "unauthenticated"), secret of at least
    ``MIN_SECRET_BYTES`` (16) bytes. Build it once: it precomputes the HMAC state.
``Keyring(current, previous=None)``
    For rotation: ``encode`` signs with ``current``; ``decode`` accepts either, chosen by
    the key id in the packet.
``encode(beacon, key) -> bytes``
    ``key`` is a ``Key``, a ``Keyring``, raw ``bytes`` (shorthand for ``Key(1, secret)``) or
    ``None`` (authentication off). Always returns ``PACKET_SIZE`` (48) bytes. Raises
    :class:`BeaconError` for any value that does not fit the format (NaN, out of range,
    wrong type); nothing is silently clamped except ``gps_error_m``, which saturates at
    25.5 m (a larger uncertainty is still reported as the worst case).
``decode(data, key) -> Beacon``
    ``key`` as for ``encode``. Raises :class:`BeaconError` and nothing else, for any input
    whatsoever. Checks, in order: type and length, magic, version, key id against the
    configured key(s), tag, then every value's range. Values are only read after the tag
    has been verified.
``BeaconError(ValueError)``
    ``.reason`` is one of ``REASONS`` (a stable short name for counters and logs).

Authentication
--------------
The tag is HMAC-SHA256 over bytes 0..39 (everything before the tag), truncated to its
first 8 bytes. With authentication off the key id is 0 and the tag is 8 zero bytes, so
every packet has the same length. A decoder with a key rejects a key-id-0 packet
(``unauthenticated``); a decoder without a key rejects a packet with a non-zero key id
(``unexpected_auth``): a fleet is either authenticated or not, never silently mixed.
Replay protection is not here: the neighbour table rejects old ``(epoch, seq)`` pairs.

The byte layout and test vectors are in ``docs/beacon-format.md`` (the tests read the
vectors from that file, so the document cannot drift from the code).
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
import struct
from dataclasses import dataclass, field
from typing import Final

__all__ = [
    "BeaconError",
    "Beacon",
    "Status",
    "Key",
    "Keyring",
    "encode",
    "decode",
    "MAGIC",
    "VERSION",
    "PACKET_SIZE",
    "TAG_SIZE",
    "MIN_SECRET_BYTES",
    "GPS_ERROR_UNKNOWN_M",
    "REASONS",
]

MAGIC: Final = b"AP"
VERSION: Final = 1
TAG_SIZE: Final = 8
MIN_SECRET_BYTES: Final = 16
GPS_ERROR_UNKNOWN_M: Final = 25.5

# Big-endian (network order), no padding. The body is everything the tag covers.
_BODY: Final = struct.Struct(">2sBBHHIQiiihhhBB")
_PACKET: Final = struct.Struct(_BODY.format + f"{TAG_SIZE}s")
BODY_SIZE: Final = _BODY.size
PACKET_SIZE: Final = _PACKET.size
assert BODY_SIZE == 40 and PACKET_SIZE == 48

_ZERO_TAG: Final = bytes(TAG_SIZE)

# Fixed-point scales (value_in_units * scale = integer on the wire).
_DEG_SCALE: Final = 10_000_000  # 1e-7 deg
_MM_SCALE: Final = 1000  # mm
_CM_SCALE: Final = 100  # cm/s
_DM_SCALE: Final = 10  # decimetres

# Value ranges, as wire integers (checked on encode and on decode).
_LAT_MAX: Final = 90 * _DEG_SCALE
_LON_MAX: Final = 180 * _DEG_SCALE
ALT_MIN_M: Final = -1_000.0  # below the Dead Sea shore (-430 m) with margin
ALT_MAX_M: Final = 100_000.0  # far above any multirotor; fits int32 mm easily
_ALT_MIN: Final = int(ALT_MIN_M * _MM_SCALE)
_ALT_MAX: Final = int(ALT_MAX_M * _MM_SCALE)
_VEL_MAX: Final = 32767  # cm/s, symmetric so -32768 is never produced or accepted
VEL_MAX_M_S: Final = _VEL_MAX / _CM_SCALE
_GPS_ERR_MAX: Final = 255

REASONS: Final = frozenset(
    {
        "type",  # not a bytes-like object
        "length",  # not exactly PACKET_SIZE bytes
        "magic",
        "version",
        "unauthenticated",  # key id 0 while a key is configured
        "unexpected_auth",  # key id != 0 while no key is configured
        "unknown_key",  # key id matches no configured key
        "bad_tag",  # HMAC mismatch (or non-zero tag on an unauthenticated packet)
        "range",  # a value outside its documented range, NaN, wrong type
    }
)


class BeaconError(ValueError):
    """A beacon could not be encoded or decoded. ``reason`` is one of ``REASONS``."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


class Status(enum.IntFlag):
    """Sender status bits (byte 38). Bit 7 is reserved (must be zero)."""

    ARMED = 0x01
    IN_AIR = 0x02
    AVOIDING = 0x04
    HOLDING = 0x08
    GPS_OK = 0x10
    LANDED = 0x20
    PILOT = 0x40  # not avoiding: yielded to the pilot, passive/shadow, or avoidance off


_STATUS_MASK: Final = 0x7F
# Building an IntFlag costs about a microsecond; a lookup table keeps decode cheap.
_STATUS_TABLE: Final = tuple(Status(i) for i in range(_STATUS_MASK + 1))


@dataclass(frozen=True, slots=True)
class Beacon:
    """One beacon as a value. Units ride in the names; see the module docstring."""

    sender_id: int
    epoch: int
    seq: int
    timestamp_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_m_s: tuple[float, float, float]
    flags: Status = Status(0)
    gps_error_m: float = GPS_ERROR_UNKNOWN_M


@dataclass(frozen=True, slots=True)
class Key:
    """An HMAC-SHA256 key with its id (1..255). The secret is kept out of ``repr``."""

    key_id: int
    secret: bytes = field(repr=False)
    # Precomputed keyed HMAC state: copying it is cheaper than rekeying per packet.
    _mac: hmac.HMAC = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if type(self.key_id) is not int or not 1 <= self.key_id <= 255:
            raise ValueError(f"key id must be an integer 1..255 (0 means unauthenticated), got {self.key_id!r}")
        if not isinstance(self.secret, (bytes, bytearray)):
            raise ValueError(f"key secret must be bytes, got {type(self.secret).__name__}")
        if len(self.secret) < MIN_SECRET_BYTES:
            raise ValueError(f"key secret must be at least {MIN_SECRET_BYTES} bytes, got {len(self.secret)}")
        object.__setattr__(self, "secret", bytes(self.secret))
        object.__setattr__(self, "_mac", hmac.new(self.secret, digestmod=hashlib.sha256))

    def tag(self, body: bytes) -> bytes:
        """The truncated tag of ``body`` (the first ``BODY_SIZE`` bytes of a packet)."""
        mac = self._mac.copy()
        mac.update(body)
        return mac.digest()[:TAG_SIZE]


@dataclass(frozen=True, slots=True)
class Keyring:
    """Current key (signs and verifies) plus an optional previous key (verifies only)."""

    current: Key
    previous: Key | None = None
    _by_id: dict[int, Key] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.current, Key):
            raise ValueError("keyring current key must be a Key")
        by_id = {self.current.key_id: self.current}
        if self.previous is not None:
            if not isinstance(self.previous, Key):
                raise ValueError("keyring previous key must be a Key or None")
            if self.previous.key_id == self.current.key_id:
                raise ValueError(f"current and previous keys share key id {self.current.key_id}")
            by_id[self.previous.key_id] = self.previous
        object.__setattr__(self, "_by_id", by_id)

    def get(self, key_id: int) -> Key | None:
        """The key with this id, or None."""
        return self._by_id.get(key_id)


KeyArg = Key | Keyring | bytes | None


def _signing_key(key: KeyArg) -> Key | None:
    if key is None or isinstance(key, Key):
        return key
    if isinstance(key, Keyring):
        return key.current
    if isinstance(key, (bytes, bytearray)):
        return Key(1, bytes(key))
    raise TypeError(f"key must be Key, Keyring, bytes or None, not {type(key).__name__}")


def _fixed(value: object, scale: int, lo: int, hi: int, name: str) -> int:
    """``value * scale`` rounded to an integer in ``[lo, hi]``, or BeaconError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BeaconError(f"{name}={value!r} is not a number", "range")
    if not math.isfinite(value):
        raise BeaconError(f"{name}={value!r} is not finite", "range")
    wire = round(value * scale)
    if not lo <= wire <= hi:
        raise BeaconError(f"{name}={value!r} outside [{lo / scale}, {hi / scale}]", "range")
    return wire


def _uint(value: object, bits: int, name: str) -> int:
    if type(value) is not int or not 0 <= value < (1 << bits):
        raise BeaconError(f"{name}={value!r} is not an integer 0..{(1 << bits) - 1}", "range")
    return value


def encode(beacon: Beacon, key: KeyArg) -> bytes:
    """Encode ``beacon`` into ``PACKET_SIZE`` bytes, signed with ``key`` (None: no auth)."""
    signer = _signing_key(key)
    vel = beacon.vel_ned_m_s
    if not isinstance(vel, tuple) or len(vel) != 3:
        raise BeaconError(f"vel_ned_m_s={vel!r} is not a 3-tuple", "range")
    flags = beacon.flags
    if isinstance(flags, bool) or not isinstance(flags, int) or not 0 <= flags <= _STATUS_MASK:
        raise BeaconError(f"flags={flags!r} is not a Status (bits 0..6)", "range")
    gps = beacon.gps_error_m
    if isinstance(gps, bool) or not isinstance(gps, (int, float)) or math.isnan(gps) or gps < 0:
        raise BeaconError(f"gps_error_m={gps!r} is not a non-negative number", "range")
    # Saturate: an uncertainty beyond the field is reported as the worst case, never lost.
    gps_wire = _GPS_ERR_MAX if gps * _DM_SCALE >= _GPS_ERR_MAX else round(gps * _DM_SCALE)
    body = _BODY.pack(
        MAGIC,
        VERSION,
        0 if signer is None else signer.key_id,
        _uint(beacon.sender_id, 16, "sender_id"),
        _uint(beacon.epoch, 16, "epoch"),
        _uint(beacon.seq, 32, "seq"),
        _uint(beacon.timestamp_us, 64, "timestamp_us"),
        _fixed(beacon.lat_deg, _DEG_SCALE, -_LAT_MAX, _LAT_MAX, "lat_deg"),
        _fixed(beacon.lon_deg, _DEG_SCALE, -_LON_MAX, _LON_MAX, "lon_deg"),
        _fixed(beacon.alt_m, _MM_SCALE, _ALT_MIN, _ALT_MAX, "alt_m"),
        _fixed(vel[0], _CM_SCALE, -_VEL_MAX, _VEL_MAX, "vn_m_s"),
        _fixed(vel[1], _CM_SCALE, -_VEL_MAX, _VEL_MAX, "ve_m_s"),
        _fixed(vel[2], _CM_SCALE, -_VEL_MAX, _VEL_MAX, "vd_m_s"),
        int(flags),
        gps_wire,
    )
    return body + (_ZERO_TAG if signer is None else signer.tag(body))


def decode(data: bytes, key: KeyArg) -> Beacon:
    """Decode and verify one packet. Raises BeaconError (only) if anything is wrong."""
    if type(data) is not bytes:
        if not isinstance(data, (bytearray, memoryview)):
            raise BeaconError(f"beacon must be bytes, not {type(data).__name__}", "type")
        data = bytes(data)
    if len(data) != PACKET_SIZE:
        raise BeaconError(f"beacon is {len(data)} bytes, expected {PACKET_SIZE}", "length")
    (magic, version, key_id, sender_id, epoch, seq, timestamp_us,
     lat, lon, alt, vn, ve, vd, flags, gps, tag) = _PACKET.unpack(data)  # fmt: skip
    if magic != MAGIC:
        raise BeaconError(f"bad magic {magic.hex()}", "magic")
    if version != VERSION:
        raise BeaconError(f"unsupported version {version} (this decoder speaks {VERSION})", "version")

    if key is None:
        if key_id != 0:
            raise BeaconError(f"authenticated beacon (key id {key_id}) but no key configured", "unexpected_auth")
        if tag != _ZERO_TAG:
            raise BeaconError("unauthenticated beacon with a non-zero tag", "bad_tag")
    else:
        if key_id == 0:
            raise BeaconError("unauthenticated beacon rejected: a key is configured", "unauthenticated")
        if isinstance(key, Keyring):
            verifier = key.get(key_id)
        elif isinstance(key, Key):
            verifier = key if key.key_id == key_id else None
        else:
            try:
                verifier = _signing_key(key)
            except (TypeError, ValueError) as exc:
                raise BeaconError(f"bad key argument: {exc}", "unknown_key") from None
            if verifier is not None and verifier.key_id != key_id:
                verifier = None
        if verifier is None:
            raise BeaconError(f"unknown key id {key_id}", "unknown_key")
        if not hmac.compare_digest(verifier.tag(data[:BODY_SIZE]), tag):
            raise BeaconError(f"bad tag for key id {key_id}", "bad_tag")

    # Ranges (integers, so NaN cannot occur on the wire; out-of-range values can).
    if not -_LAT_MAX <= lat <= _LAT_MAX:
        raise BeaconError(f"latitude {lat / _DEG_SCALE} outside ±90", "range")
    if not -_LON_MAX <= lon <= _LON_MAX:
        raise BeaconError(f"longitude {lon / _DEG_SCALE} outside ±180", "range")
    if not _ALT_MIN <= alt <= _ALT_MAX:
        raise BeaconError(f"altitude {alt / _MM_SCALE} m outside [{ALT_MIN_M}, {ALT_MAX_M}]", "range")
    if vn < -_VEL_MAX or ve < -_VEL_MAX or vd < -_VEL_MAX:  # int16 max is already _VEL_MAX
        raise BeaconError("velocity component -327.68 m/s is out of range", "range")
    if flags > _STATUS_MASK:
        raise BeaconError(f"reserved status bit set (flags 0x{flags:02x})", "range")

    # Division (not multiplication by 1e-7) gives the double nearest the decimal value.
    return Beacon(
        sender_id,
        epoch,
        seq,
        timestamp_us,
        lat / _DEG_SCALE,
        lon / _DEG_SCALE,
        alt / _MM_SCALE,
        (vn / _CM_SCALE, ve / _CM_SCALE, vd / _CM_SCALE),
        _STATUS_TABLE[flags],
        gps / _DM_SCALE,
    )
