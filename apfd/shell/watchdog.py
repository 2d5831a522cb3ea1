"""The loop watchdog: a thread that ends MAVSDK's setpoint stream when the event loop stalls.

MAVSDK re-sends the last velocity setpoint from its own thread forever, even while the
asyncio loop is stuck; a hung loop would keep the vehicle flying its last velocity until
the process dies. This thread does not depend on the loop. When to fire is decided by
:class:`apfd.core.liveness.StallDetector`.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from apfd.core.liveness import StallDetector
from apfd.shell.vehicle import Vehicle


class LoopWatchdog(threading.Thread):
    """Ends the setpoint stream if the event loop has not ticked for ``timeout_s``.

    Checks every ``poll_s`` (:meth:`check`); armed only while we stream setpoints.
    ``clock`` is the monotonic clock (a fake one in unit tests).
    """

    def __init__(self, vehicle: Vehicle, timeout_s: float, poll_s: float = 0.05,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(name="apfd-watchdog", daemon=True)
        self.vehicle = vehicle
        self.detector = StallDetector(timeout_s, poll_s)
        self.clock = clock
        self.alive_s = clock()
        self.armed = False  # only while we stream setpoints
        self.fired = 0  # fires not yet handled by the loop
        self.fired_total = 0
        self.last_silence_s = 0.0  # how long the loop had been silent when it last fired
        self._stop_event = threading.Event()

    def feed(self, commanding: bool) -> None:
        self.alive_s = self.clock()
        self.armed = commanding

    def check(self) -> bool:
        """One check: end the stream if the loop has been silent too long. True if it fired."""
        silence_s = self.clock() - self.alive_s
        if not self.detector.fires(silence_s, self.armed):
            return False
        self.armed = False
        try:
            self.vehicle.stop_stream_now()
        except Exception:  # nothing may kill the watchdog itself
            pass
        self.last_silence_s = silence_s
        self.fired += 1
        self.fired_total += 1
        return True

    def run(self) -> None:
        # Sleep until the loop would be overdue, not poll_s at a time: the loop feeds us every
        # tick, so a healthy daemon wakes this thread about once a timeout, not 20 times a
        # second. Never longer than poll_s past the limit, as check() promises.
        while not self._stop_event.wait(self._next_check_s()):
            self.check()

    def _next_check_s(self) -> float:
        return min(self.detector.limit_s, max(self.detector.poll_s, self.alive_s + self.detector.limit_s
                                              - self.clock() + 1e-3))

    def stop(self) -> None:
        self._stop_event.set()
