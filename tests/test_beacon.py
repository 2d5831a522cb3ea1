"""Beacon codec: the documented vectors, round trips, authentication, hostile input."""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import re
import struct
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apfd.core import beacon as bc
from apfd.core.beacon import (
    GPS_ERROR_UNKNOWN_M,
    PACKET_SIZE,
    Beacon,
    BeaconError,
    Key,
    Keyring,
    Status,
    decode,
    encode,
)

DOC = Path(__file__).resolve().parent.parent / "docs" / "beacon-format.md"
SECRET_A = b"A" * 16 + b"secret-for-tests"
SECRET_B = b"B" * 32
KEY_A = Key(1, SECRET_A)
KEY_B = Key(2, SECRET_B)

SAMPLE = Beacon(
    sender_id=42,
    epoch=5,
    seq=123_456,
    timestamp_us=9_876_543_210,
    lat_deg=39.4816,
    lon_deg=-0.3462,
    alt_m=110.0,
    vel_ned_m_s=(3.0, -4.0, 0.25),
    flags=Status.ARMED | Status.IN_AIR | Status.GPS_OK,
    gps_error_m=2.5,
)


# --- the document -----------------------------------------------------------------------


def _doc_vectors() -> list[dict]:
    blocks = re.findall(r"```json\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S)
    return [v for v in map(json.loads, blocks) if "hex" in v]


def _beacon_from_doc(fields: dict) -> Beacon:
    flags = Status(0)
    for name in fields["flags"]:
        flags |= Status[name]
    return Beacon(
        sender_id=fields["sender_id"],
        epoch=fields["epoch"],
        seq=fields["seq"],
        timestamp_us=fields["timestamp_us"],
        lat_deg=fields["lat_deg"],
        lon_deg=fields["lon_deg"],
        alt_m=fields["alt_m"],
        vel_ned_m_s=tuple(fields["vel_ned_m_s"]),
        flags=flags,
        gps_error_m=fields["gps_error_m"],
    )


def test_doc_has_authenticated_and_unauthenticated_vectors() -> None:
    vectors = _doc_vectors()
    assert len(vectors) >= 2
    assert any("key_ascii" in v for v in vectors)
    assert any(v.get("key", "absent") is None for v in vectors)


@pytest.mark.parametrize("vector", _doc_vectors(), ids=lambda v: v["name"])
def test_doc_vector_encodes_and_decodes(vector: dict) -> None:
    data = bytes.fromhex(vector["hex"])
    expected = _beacon_from_doc(vector["beacon"])
    key = Key(vector["key_id"], vector["key_ascii"].encode("ascii")) if "key_ascii" in vector else None
    assert len(data) == PACKET_SIZE
    assert encode(expected, key) == data
    assert decode(data, key) == expected
    if key is not None:
        # The tag is plain HMAC-SHA256 of the first 40 bytes, computed here without apfd.
        ref = hmac.new(vector["key_ascii"].encode("ascii"), data[:40], hashlib.sha256).digest()[:8]
        assert data[40:] == ref
        assert data[3] == vector["key_id"]
        with pytest.raises(BeaconError) as err:
            decode(data, None)
        assert err.value.reason == "unexpected_auth"
    else:
        assert data[3] == 0 and data[40:] == bytes(8)
        with pytest.raises(BeaconError) as err:
            decode(data, KEY_A)
        assert err.value.reason == "unauthenticated"


def test_doc_byte_table_matches_struct_layout() -> None:
    rows = re.findall(r"^\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*(\w+)\s*\|\s*(\w+)\s*\|", DOC.read_text(), re.M)
    assert rows, "byte table not found"
    # Struct items in order, with the byte size of each.
    items = re.findall(r"(\d*)([a-zA-Z])", bc._PACKET.format.lstrip(">"))
    sizes = [int(n) if c == "s" else struct.calcsize(">" + c) for n, c in items]
    assert [int(size) for _, size, _, _ in rows] == sizes
    offset = 0
    for off, size, _, _ in rows:
        assert int(off) == offset
        offset += int(size)
    assert offset == PACKET_SIZE == 48


# --- round trip ---------------------------------------------------------------------------

finite = dict(allow_nan=False, allow_infinity=False)
beacons = st.builds(
    Beacon,
    sender_id=st.integers(0, 0xFFFF),
    epoch=st.integers(0, 0xFFFF),
    seq=st.integers(0, 0xFFFF_FFFF),
    timestamp_us=st.integers(0, 2**64 - 1),
    lat_deg=st.floats(-90, 90, **finite),
    lon_deg=st.floats(-180, 180, **finite),
    alt_m=st.floats(-1000, 100_000, **finite),
    vel_ned_m_s=st.tuples(*[st.floats(-327.67, 327.67, **finite)] * 3),
    flags=st.integers(0, 0x7F).map(Status),
    gps_error_m=st.floats(0, 25.5, **finite),
)
keys = st.sampled_from([None, KEY_A, Keyring(KEY_A, KEY_B)])


@given(beacons, keys)
def test_round_trip_within_quantisation(b: Beacon, key: Key | Keyring | None) -> None:
    data = encode(b, key)
    assert len(data) == PACKET_SIZE
    out = decode(data, key)
    ints = ("sender_id", "epoch", "seq", "timestamp_us", "flags")
    assert [getattr(out, n) for n in ints] == [getattr(b, n) for n in ints]
    assert isinstance(out.flags, Status)
    assert abs(out.lat_deg - b.lat_deg) <= 0.5e-7 + 1e-12
    assert abs(out.lon_deg - b.lon_deg) <= 0.5e-7 + 1e-12
    assert abs(out.alt_m - b.alt_m) <= 0.5e-3 + 1e-9
    for got, want in zip(out.vel_ned_m_s, b.vel_ned_m_s, strict=True):
        assert abs(got - want) <= 0.005 + 1e-12
    assert abs(out.gps_error_m - b.gps_error_m) <= 0.05 + 1e-12
    # Quantised values are fixed points of the codec.
    assert encode(out, key) == data


def test_exact_decimal_values_survive() -> None:
    assert decode(encode(SAMPLE, KEY_A), KEY_A) == SAMPLE


def test_bytes_key_is_key_id_1() -> None:
    data = encode(SAMPLE, SECRET_A)
    assert data == encode(SAMPLE, KEY_A)
    assert decode(data, SECRET_A) == SAMPLE


def test_decode_accepts_bytearray_and_memoryview() -> None:
    data = encode(SAMPLE, KEY_A)
    assert decode(bytearray(data), KEY_A) == SAMPLE
    assert decode(memoryview(data), KEY_A) == SAMPLE


# --- authentication and rotation ---------------------------------------------------------


@settings(max_examples=25)
@given(beacons)
def test_every_single_bit_flip_is_rejected(b: Beacon) -> None:
    data = encode(b, KEY_A)
    for bit in range(PACKET_SIZE * 8):
        mutated = bytearray(data)
        mutated[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(BeaconError):
            decode(bytes(mutated), KEY_A)


def test_keyring_accepts_current_and_previous_by_key_id() -> None:
    ring = Keyring(current=KEY_B, previous=KEY_A)
    assert decode(encode(SAMPLE, KEY_A), ring) == SAMPLE  # a sender not yet rotated
    assert decode(encode(SAMPLE, KEY_B), ring) == SAMPLE
    assert encode(SAMPLE, ring)[3] == 2  # signs with the current key
    with pytest.raises(BeaconError) as err:
        decode(encode(SAMPLE, Key(3, SECRET_A)), ring)
    assert err.value.reason == "unknown_key"


def test_single_key_rejects_other_key_id_and_wrong_secret() -> None:
    with pytest.raises(BeaconError) as err:
        decode(encode(SAMPLE, KEY_B), KEY_A)
    assert err.value.reason == "unknown_key"
    with pytest.raises(BeaconError) as err:
        decode(encode(SAMPLE, Key(1, SECRET_B)), KEY_A)
    assert err.value.reason == "bad_tag"


def test_unauthenticated_packet_with_nonzero_tag_is_rejected() -> None:
    data = bytearray(encode(SAMPLE, None))
    data[-1] = 1
    with pytest.raises(BeaconError) as err:
        decode(bytes(data), None)
    assert err.value.reason == "bad_tag"


def _signed(body: bytes, key: Key = KEY_A) -> bytes:
    """A correctly tagged packet around an arbitrary body (to reach the range checks)."""
    return body + hmac.new(key.secret, body, hashlib.sha256).digest()[:8]


def _body(**wire: int) -> bytes:
    values = dict(magic=b"AP", version=1, key_id=1, sender=1, epoch=0, seq=1, ts=0, lat=0,
                  lon=0, alt=0, vn=0, ve=0, vd=0, flags=0, gps=0)  # fmt: skip
    values.update(wire)
    return bc._BODY.pack(*values.values())


@pytest.mark.parametrize(
    "wire",
    [
        {"lat": 900_000_001},
        {"lat": -900_000_001},
        {"lon": 1_800_000_001},
        {"lon": -1_800_000_001},
        {"alt": -1_000_001},
        {"alt": 100_000_001},
        {"vn": -32768},
        {"ve": -32768},
        {"vd": -32768},
        {"flags": 0x80},
    ],
    ids=str,
)
def test_authenticated_out_of_range_values_are_rejected(wire: dict[str, int]) -> None:
    with pytest.raises(BeaconError) as err:
        decode(_signed(_body(**wire)), KEY_A)
    assert err.value.reason == "range"


def test_range_limits_themselves_are_accepted() -> None:
    body = _body(lat=-900_000_000, lon=1_800_000_000, alt=100_000_000, vn=32767, vd=-32767, flags=0x7F, gps=255)
    out = decode(_signed(body), KEY_A)
    assert (out.lat_deg, out.lon_deg, out.alt_m) == (-90.0, 180.0, 100_000.0)
    assert out.vel_ned_m_s == (327.67, 0.0, -327.67)
    assert out.flags == Status(0x7F) and out.gps_error_m == GPS_ERROR_UNKNOWN_M


def test_wrong_magic_and_version() -> None:
    with pytest.raises(BeaconError) as err:
        decode(_signed(_body(magic=b"XP")), KEY_A)
    assert err.value.reason == "magic"
    with pytest.raises(BeaconError) as err:
        decode(_signed(_body(version=2)), KEY_A)
    assert err.value.reason == "version"


# --- hostile input -----------------------------------------------------------------------


@given(st.binary(max_size=128), keys)
def test_random_bytes_raise_only_beacon_error(data: bytes, key: Key | Keyring | None) -> None:
    try:
        decode(data, key)
    except BeaconError as exc:
        assert exc.reason in bc.REASONS


@given(st.binary(min_size=44, max_size=44), st.integers(0, 2), keys)
def test_random_bodies_behind_a_valid_header_raise_only_beacon_error(
    rest: bytes, key_id: int, key: Key | Keyring | None
) -> None:
    # Past magic/version/key id, so the tag and range paths see random content too.
    data = b"AP\x01" + bytes([key_id]) + rest
    try:
        out = decode(data, key)
    except BeaconError as exc:
        assert exc.reason in bc.REASONS
    else:
        assert key is None and key_id == 0 and data[40:] == bytes(8)
        assert -90 <= out.lat_deg <= 90 and -180 <= out.lon_deg <= 180


@pytest.mark.parametrize("cut", [0, 1, 3, 40, 47])
def test_truncated_packet_is_rejected(cut: int) -> None:
    with pytest.raises(BeaconError) as err:
        decode(encode(SAMPLE, KEY_A)[:cut], KEY_A)
    assert err.value.reason == "length"


@pytest.mark.parametrize("extra", [b"\x00", b"\x00" * 8, b"garbage!" * 20])
def test_extended_packet_is_rejected(extra: bytes) -> None:
    for key in (None, KEY_A):
        with pytest.raises(BeaconError) as err:
            decode(encode(SAMPLE, key) + extra, key)
        assert err.value.reason == "length"


@pytest.mark.parametrize("junk", [None, "AP" * 24, 48, 4.8, [0] * 48, object()])
def test_non_bytes_input_is_a_beacon_error(junk: object) -> None:
    with pytest.raises(BeaconError) as err:
        decode(junk, KEY_A)  # type: ignore[arg-type]
    assert err.value.reason == "type"


@pytest.mark.parametrize("bad_key", [b"short", 12, "a string key of plenty length"])
def test_bad_key_argument_to_decode_is_a_beacon_error(bad_key: object) -> None:
    with pytest.raises(BeaconError):
        decode(encode(SAMPLE, KEY_A), bad_key)  # type: ignore[arg-type]


# --- encode rejects what does not fit ----------------------------------------------------


@pytest.mark.parametrize("name", ["lat_deg", "lon_deg", "alt_m"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_encode_rejects_non_finite_position(name: str, value: float) -> None:
    with pytest.raises(BeaconError) as err:
        encode(replace(SAMPLE, **{name: value}), KEY_A)
    assert err.value.reason == "range" and name in str(err.value)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("value", [math.nan, math.inf, 327.68, -327.68, 1e9])
def test_encode_rejects_bad_velocity(axis: int, value: float) -> None:
    vel = list(SAMPLE.vel_ned_m_s)
    vel[axis] = value
    with pytest.raises(BeaconError):
        encode(replace(SAMPLE, vel_ned_m_s=tuple(vel)), KEY_A)


@pytest.mark.parametrize(
    "changes",
    [
        {"lat_deg": 90.0001},
        {"lat_deg": -90.0001},
        {"lon_deg": 180.0001},
        {"alt_m": -1000.01},
        {"alt_m": 100_000.01},
        {"sender_id": -1},
        {"sender_id": 65536},
        {"epoch": 65536},
        {"seq": 2**32},
        {"seq": 1.0},
        {"timestamp_us": -1},
        {"timestamp_us": 2**64},
        {"flags": 0x80},
        {"gps_error_m": math.nan},
        {"gps_error_m": -0.1},
        {"vel_ned_m_s": (1.0, 2.0)},
        {"lat_deg": "39.0"},
    ],
    ids=str,
)
def test_encode_rejects_out_of_range_fields(changes: dict) -> None:
    with pytest.raises(BeaconError) as err:
        encode(replace(SAMPLE, **changes), None)
    assert err.value.reason == "range"


def test_gps_error_saturates_at_the_unknown_value() -> None:
    for big in (25.5, 30.0, 1e6, math.inf):
        assert decode(encode(replace(SAMPLE, gps_error_m=big), None), None).gps_error_m == 25.5
    assert Beacon(1, 0, 0, 0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)).gps_error_m == GPS_ERROR_UNKNOWN_M


# --- keys --------------------------------------------------------------------------------


@pytest.mark.parametrize("key_id, secret", [(0, SECRET_A), (256, SECRET_A), (1, b"x" * 15), (1, "text" * 8)])
def test_key_validation(key_id: int, secret: bytes) -> None:
    with pytest.raises(ValueError):
        Key(key_id, secret)


def test_keyring_rejects_duplicate_ids_and_secret_stays_out_of_repr() -> None:
    with pytest.raises(ValueError):
        Keyring(KEY_A, Key(1, SECRET_B))
    assert SECRET_A.decode() not in repr(KEY_A)
    assert SECRET_A.decode() not in repr(Keyring(KEY_A, KEY_B))
