"""The fake autopilot's second link, to a ground station, routed as ArduPilot routes it.

Measured on ArduCopter 4.6 SITL (notes/ardupilot-routing.md): an untargeted message from the
companion (STATUSTEXT, ADSB_VEHICLE, NAMED_VALUE_FLOAT, its HEARTBEAT) is forwarded unchanged,
with the companion's own system and component id, to the other links once they have spoken
(the first STATUSTEXT, before the GCS had sent anything, was not forwarded); the companion does
not get its own ADSB_VEHICLE back. The GCS link also carries the autopilot's own telemetry.

``--gcs-port P``: the fake listens on 127.0.0.1:P; a ground station (or a test) sends its
HEARTBEAT there and from then on receives the autopilot's telemetry and the companion's routed
messages. ``--echo-adsb`` is the worst case, not seen on SITL (tools/sitl-gcs-routing: the
companion got no traffic back, ``SR0_ADSB`` 2 included) but possible behind a MAVLink router or
with another companion on the bus: ADSB_VEHICLE from the companion goes into the fake's traffic
table and comes back to the companion at the rate it asked for, so a test can check that apfd
never takes its own forwarded traffic for an intruder.
"""

from __future__ import annotations

import socket
from typing import Any

MAX_DATAGRAMS_PER_WAKE = 64


def untargeted(msg: Any) -> bool:
    """No target system (broadcast): ArduPilot routes it to every other link."""
    return getattr(msg, "target_system", 0) == 0


def on_companion_message(ap: Any, msg: Any) -> None:
    """Called by the autopilot for every message from the companion link."""
    if untargeted(msg) and msg.get_type() != "BAD_DATA":
        ap.routed.append(msg.get_msgbuf())
    if ap.config.echo_adsb and msg.get_type() == "ADSB_VEHICLE":
        from apfd.sim.fakeap.control import AdsbTrack

        n, e, d = ap.origin.to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.altitude * 1e-3)
        callsign = msg.callsign if isinstance(msg.callsign, str) else msg.callsign.decode("ascii", "replace")
        ap.adsb[int(msg.ICAO_address)] = AdsbTrack(int(msg.ICAO_address), n, e, d, 0.0, 0.0, 0.0,
                                                    callsign.rstrip("\0")[:8], int(msg.emitter_type), int(msg.squawk))


class GcsLink:
    """A UDP socket on 127.0.0.1 that a ground station talks to; learns its address."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.gcs: tuple[str, int] | None = None
        self.counters = {"gcs_rx": 0, "routed": 0, "routed_before_gcs": 0, "gcs_send_errors": 0}

    def drain(self) -> None:
        """Read what the ground station sent: its address is where the link goes."""
        for _ in range(MAX_DATAGRAMS_PER_WAKE):
            try:
                _, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            self.counters["gcs_rx"] += 1
            self.gcs = addr

    def send(self, packets: list[bytes], routed: bool = False) -> None:
        if self.gcs is None:
            if routed:
                self.counters["routed_before_gcs"] += len(packets)  # not forwarded, as on ArduPilot
            return
        for pkt in packets:
            try:
                self.sock.sendto(pkt, self.gcs)
                if routed:
                    self.counters["routed"] += 1
            except OSError:
                self.counters["gcs_send_errors"] += 1

    def close(self) -> None:
        self.sock.close()
