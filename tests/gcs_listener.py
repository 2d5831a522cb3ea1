"""A ground station on the fake autopilot's GCS link (pymavlink): heartbeats, keeps STATUSTEXT
and ADSB_VEHICLE as they arrive. Used by the tests that check what a pilot's GCS receives."""

from __future__ import annotations

import os
import threading
import time


class Gcs:
    """A ground station on the fake's GCS link: heartbeats once a second, keeps everything."""

    def __init__(self, port: int) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self.mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250, source_component=190,
                                              dialect="ardupilotmega")
        self.msgs: list[tuple[float, object]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() - last_hb >= 1.0:
                last_hb = time.monotonic()
                self.mav.mav.heartbeat_send(6, 8, 0, 0, 0)
            m = self.mav.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() in ("STATUSTEXT", "ADSB_VEHICLE"):
                self.msgs.append((time.monotonic(), m))

    def texts(self) -> list[tuple[int, str]]:
        return [(m.severity, m.text) for _, m in self.msgs if m.get_type() == "STATUSTEXT"]

    def apfd_texts(self) -> list[tuple[int, str]]:
        return [t for t in self.texts() if t[1].startswith("apfd:")]

    def wait_text(self, prefix: str, timeout_s: float) -> tuple[int, str]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hit = [t for t in self.apfd_texts() if t[1].startswith(prefix)]
            if hit:
                return hit[0]
            time.sleep(0.1)
        raise AssertionError(f"no STATUSTEXT {prefix!r} at the GCS within {timeout_s} s; got {self.apfd_texts()}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.mav.close()
