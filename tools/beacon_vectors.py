#!/usr/bin/env python3
"""Print the beacon test vectors for docs/beacon-format.md as JSON blocks.

The document is the source the tests read (tests/test_beacon.py parses every ```json block
with a "hex" key and checks encode and decode against it). This script only regenerates
the blocks after a deliberate format change: paste its output into the document.

    .venv/bin/python tools/beacon_vectors.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

# Runnable from a checkout without installing the package.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from apfd.core.beacon import Beacon, Key, Status, encode  # noqa: E402

TEST_KEY_ID = 1
# Published on purpose: a test key, never to be flown.
TEST_KEY_ASCII = "apfd-test-key-not-a-secret-00001"

VECTORS: list[tuple[str, Beacon, bool]] = [
    (
        "authenticated",
        Beacon(
            sender_id=7,
            epoch=3,
            seq=1000,
            timestamp_us=1_718_000_000_123_456,
            lat_deg=39.4816,
            lon_deg=-0.3462,
            alt_m=45.25,
            vel_ned_m_s=(10.0, -0.5, 0.0),
            flags=Status.ARMED | Status.IN_AIR | Status.GPS_OK,
            gps_error_m=1.5,
        ),
        True,
    ),
    (
        "unauthenticated",
        Beacon(
            sender_id=65535,
            epoch=0,
            seq=1,
            timestamp_us=0,
            lat_deg=-33.8688197,
            lon_deg=151.2092955,
            alt_m=-12.5,
            vel_ned_m_s=(-3.21, 4.56, -0.78),
            flags=Status.ARMED | Status.IN_AIR | Status.AVOIDING | Status.GPS_OK,
            gps_error_m=25.5,
        ),
        False,
    ),
]


def vector_json(name: str, beacon: Beacon, authenticated: bool) -> dict[str, object]:
    """The JSON object for one vector, in the shape the tests parse."""
    key = Key(TEST_KEY_ID, TEST_KEY_ASCII.encode("ascii")) if authenticated else None
    out: dict[str, object] = {"name": name}
    if key is not None:
        out["key_id"] = TEST_KEY_ID
        out["key_ascii"] = TEST_KEY_ASCII
    else:
        out["key"] = None
    out["beacon"] = {
        "sender_id": beacon.sender_id,
        "epoch": beacon.epoch,
        "seq": beacon.seq,
        "timestamp_us": beacon.timestamp_us,
        "lat_deg": beacon.lat_deg,
        "lon_deg": beacon.lon_deg,
        "alt_m": beacon.alt_m,
        "vel_ned_m_s": list(beacon.vel_ned_m_s),
        "flags": [f.name for f in Status if f in beacon.flags],
        "gps_error_m": beacon.gps_error_m,
    }
    out["hex"] = encode(beacon, key).hex()
    return out


def _pretty(obj: dict[str, object], indent: str = "") -> str:
    """JSON with one field a line and short lists inline (readable in the document)."""
    lines = []
    for name, value in obj.items():
        text = _pretty(value, indent + "  ") if isinstance(value, dict) else json.dumps(value)
        lines.append(f"{indent}  {json.dumps(name)}: {text}")
    return "{\n" + ",\n".join(lines) + f"\n{indent}}}"


def main() -> None:
    for name, beacon, authenticated in VECTORS:
        print("```json")
        print(_pretty(vector_json(name, beacon, authenticated)))
        print("```\n")


if __name__ == "__main__":
    main()
