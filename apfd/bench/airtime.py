"""The beacon on the air: one 802.11a OFDM frame at 6 Mb/s, and how many vehicles fit.

Pure arithmetic (IEEE 802.11-2020, clause 17, OFDM PHY, 20 MHz channel):

- MPDU = MAC header (24 B: frame control, duration, 3 addresses, sequence control; a
  broadcast data frame, no QoS field) + LLC/SNAP (8 B) + IPv4 (20 B) + UDP (8 B) +
  the beacon (48 B) + FCS (4 B);
- PPDU duration = PLCP preamble (16 µs) + SIGNAL (4 µs) + ceil((16 SERVICE bits +
  8·MPDU + 6 tail bits) / N_DBPS) OFDM symbols of 4 µs; N_DBPS = 24 bits at 6 Mb/s;
- a broadcast frame is never acknowledged and never retried, so the channel time per
  frame is DIFS (SIFS 16 µs + 2 slots of 9 µs) + the mean backoff of a fresh contention
  window (CWmin = 15: 7.5 slots) + the frame itself.
"""

from __future__ import annotations

import math

PAYLOAD_B = 48  # apfd.core.beacon.PACKET_SIZE
UDP_B = 8
IPV4_B = 20
MAC_HEADER_B = 24
LLC_SNAP_B = 8
FCS_B = 4
PREAMBLE_US = 16.0
SIGNAL_US = 4.0
SYMBOL_US = 4.0
SERVICE_BITS = 16
TAIL_BITS = 6
SIFS_US = 16.0
SLOT_US = 9.0
CW_MIN = 15


def n_dbps(rate_mbps: float) -> int:
    """Data bits per OFDM symbol: rate x 4 µs."""
    return int(round(rate_mbps * SYMBOL_US))


def beacon_airtime(rate_mbps: float = 6.0, beacon_hz: float = 5.0,
                   ceilings: tuple[float, ...] = (0.5, 1.0), payload_b: int = PAYLOAD_B) -> dict:
    """Frame size, airtime per frame, and vehicles per channel at each utilisation ceiling."""
    mac_overhead = MAC_HEADER_B + LLC_SNAP_B + FCS_B
    mpdu = mac_overhead + IPV4_B + UDP_B + payload_b
    bits = SERVICE_BITS + 8 * mpdu + TAIL_BITS
    dbps = n_dbps(rate_mbps)
    symbols = math.ceil(bits / dbps)
    ppdu_us = PREAMBLE_US + SIGNAL_US + symbols * SYMBOL_US
    difs_us = SIFS_US + 2 * SLOT_US
    backoff_us = CW_MIN / 2.0 * SLOT_US
    per_frame_us = ppdu_us + difs_us + backoff_us
    per_vehicle_share = beacon_hz * per_frame_us * 1e-6
    vehicles = {f"{c:.0%}": math.floor(c / per_vehicle_share) for c in ceilings}
    return {
        "rate_mbps": rate_mbps, "beacon_hz": beacon_hz, "payload_b": payload_b,
        "ip_packet_b": payload_b + UDP_B + IPV4_B, "mac_overhead_b": mac_overhead, "mpdu_b": mpdu,
        "psdu_bits": bits, "n_dbps": dbps, "ofdm_symbols": symbols, "ppdu_us": ppdu_us,
        "difs_us": difs_us, "mean_backoff_us": backoff_us, "channel_time_per_frame_us": per_frame_us,
        "payload_airtime_share": 8 * payload_b / rate_mbps / ppdu_us,
        "per_vehicle_channel_share": per_vehicle_share, "vehicles": vehicles,
    }


def explain(a: dict) -> list[str]:
    """The arithmetic, written out (for the report)."""
    return [
        f"MPDU = {MAC_HEADER_B} B MAC header + {LLC_SNAP_B} B LLC/SNAP + {IPV4_B} B IPv4 + {UDP_B} B UDP + "
        f"{a['payload_b']} B beacon + {FCS_B} B FCS = {a['mpdu_b']} B on the air "
        f"({a['ip_packet_b']} B IP packet).",
        f"PSDU bits = {SERVICE_BITS} SERVICE + 8 x {a['mpdu_b']} + {TAIL_BITS} tail = {a['psdu_bits']} bits; "
        f"at {a['rate_mbps']:g} Mb/s an OFDM symbol carries {a['n_dbps']} bits, so "
        f"ceil({a['psdu_bits']} / {a['n_dbps']}) = {a['ofdm_symbols']} symbols x {SYMBOL_US:g} us.",
        f"Frame = {PREAMBLE_US:g} us preamble + {SIGNAL_US:g} us SIGNAL + {a['ofdm_symbols'] * SYMBOL_US:g} us "
        f"= {a['ppdu_us']:g} us (the 48 B payload itself is {a['payload_airtime_share']:.0%} of it).",
        f"Broadcast: no ACK, no retry; per frame the channel is also busy DIFS = {SIFS_US:g} + 2 x {SLOT_US:g} = "
        f"{a['difs_us']:g} us and a mean backoff of CWmin/2 = {CW_MIN / 2:g} slots = {a['mean_backoff_us']:g} us: "
        f"{a['channel_time_per_frame_us']:g} us per beacon.",
        f"One vehicle at {a['beacon_hz']:g} Hz: {a['beacon_hz']:g} x {a['channel_time_per_frame_us']:g} us = "
        f"{a['beacon_hz'] * a['channel_time_per_frame_us'] / 1000:.4g} ms of channel per second "
        f"({a['per_vehicle_channel_share']:.3%}).",
        *(f"At a {k} channel-utilisation ceiling: floor({float(k.rstrip('%')) / 100:g} / "
          f"{a['per_vehicle_channel_share']:.6f}) = {v} vehicles." for k, v in a["vehicles"].items()),
    ]
