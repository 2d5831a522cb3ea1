"""The loop watchdog: a thread that ends MAVSDK's setpoint stream when the event loop stalls.

MAVSDK re-sends the last velocity setpoint from its own thread forever, even while the
asyncio loop is stuck; a hung loop would keep the vehicle flying its last velocity until
the process dies. This thread does not depend on the loop.
"""

from __future__ import annotations

import threading
import time

from apfd.shell.vehicle import Vehicle


class LoopWatchdog(threading.Thread):
    """Ends the setpoint stream if the event loop has not ticked for ``timeout_s``.

    Checks every ``poll_s`` and fires once the loop has been silent for ``timeout_s -
    poll_s``, so the stream is stopped at most ``timeout_s`` after the loop's last sign of
    life. Armed only while we stream setpoints.
    """

    def __init__(self, vehicle: Vehicle, timeout_s: float, poll_s: float = 0.05) -> None:
        super().__init__(name="apfd-watchdog", daemon=True)
        self.vehicle = vehicle
        self.timeout_s = timeout_s
        self.poll_s = min(poll_s, timeout_s / 2)
        self.alive_s = time.monotonic()
        self.armed = False  # only while we stream setpoints
        self.fired = 0  # fires not yet handled by the loop
        self.fired_total = 0
        self.last_silence_s = 0.0  # how long the loop had been silent when it last fired
        self._stop_event = threading.Event()

    def feed(self, commanding: bool) -> None:
        self.alive_s = time.monotonic()
        self.armed = commanding

    def run(self) -> None:
        limit_s = self.timeout_s - self.poll_s
        while not self._stop_event.wait(self.poll_s):
            silence_s = time.monotonic() - self.alive_s
            if self.armed and silence_s > limit_s:
                self.armed = False
                try:
                    self.vehicle.stop_stream_now()
                except Exception:  # nothing may kill the watchdog itself
                    pass
                self.last_silence_s = silence_s
                self.fired += 1
                self.fired_total += 1

    def stop(self) -> None:
        self._stop_event.set()
