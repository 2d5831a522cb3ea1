"""A made-up swarm on loopback, for the web page's browser test and the screenshot in
docs/operator.md: four vehicles, two of them flying side by side 10 m apart (inside the default
15 m separation: the alarm shows), two on tracks of their own (22 m apart at
the closest, 21 s in). Real beacons (the core's codec), sent to
127.255.255.255 only."""

from __future__ import annotations

import socket
import threading
import time

from apfd.core import beacon as bc
from apfd.core.beacon import Status
from apfd.core.geo import GeoOrigin

ORIGIN = GeoOrigin(39.4816, -0.3462, 30.0)
RATE_HZ = 5.0
# id -> (north_m, east_m at t=0, vel north, vel east, flags beyond ARMED|IN_AIR|GPS_OK)
TRACKS = {1: (-30.0, 0.0, 2.0, 0.0, Status.AVOIDING), 2: (-30.0, 10.0, 2.0, 0.0, Status.AVOIDING),
          3: (-20.0, 60.0, 2.0, -1.0, Status(0)), 4: (30.0, 20.0, 0.5, 1.5, Status.PILOT)}


def beacons(t_s: float, seq: int, wall_s: float) -> list[bc.Beacon]:
    out = []
    for vid, (n0, e0, vn, ve, extra) in TRACKS.items():
        lat, lon, alt = ORIGIN.to_geodetic(n0 + vn * t_s, e0 + ve * t_s, -10.0)
        out.append(bc.Beacon(vid, 1, seq, int(wall_s * 1e6), lat, lon, alt, (vn, ve, 0.0),
                             Status.ARMED | Status.IN_AIR | Status.GPS_OK | extra, 1.2))
    return out


class Feeder:
    """Sends the swarm's beacons from a thread until ``stop()`` or ``duration_s``."""

    def __init__(self, port: int, key: bc.KeyArg = None, duration_s: float = 60.0) -> None:
        self.port, self.key, self.duration_s = port, key, duration_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="apfd-synthetic-swarm", daemon=True)
        self.sent = 0

    def _run(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            t0 = time.monotonic()
            seq = 0
            while not self._stop.is_set() and (t := time.monotonic() - t0) < self.duration_s:
                seq += 1
                for b in beacons(t, seq, time.time()):
                    s.sendto(bc.encode(b, self.key), ("127.255.255.255", self.port))
                    self.sent += 1
                self._stop.wait(1.0 / RATE_HZ)

    def start(self) -> "Feeder":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
