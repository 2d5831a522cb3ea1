"""Is the control loop alive and on time? Two pure decisions (time is an argument).

- :class:`WatchdogGate`: does the loop deserve a systemd watchdog ping (``WATCHDOG=1``)?
  A stalled or chronically late loop stops pinging and systemd restarts the daemon.
- :class:`StallDetector`: has the loop been silent long enough that the loop watchdog
  thread (:mod:`apfd.shell.watchdog`) must end MAVSDK's setpoint stream?
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field


def _check_non_negative(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass
class WatchdogGate:
    """Decides whether the control loop deserves a watchdog ping. Pure: time passed in.

    A ping is deserved while the loop is on time: the last ``window`` ticks were each at
    most ``max_lateness_s`` late, and the newest tick is at most ``max_tick_age_s`` old at
    ``now_s``. Pings are spaced at least ``min_ping_interval_s`` apart (systemd only needs
    one per half interval; no need to wake PID 1 at the tick rate). Times are monotonic
    seconds (``time.monotonic()``); lateness is actual tick start minus scheduled start.
    A NaN lateness counts as late.
    """

    max_lateness_s: float
    max_tick_age_s: float
    window: int = 3
    min_ping_interval_s: float = 0.0
    _lateness: deque[float] = field(init=False, repr=False)
    _last_tick_s: float | None = field(default=None, init=False, repr=False)
    _last_ping_s: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"window must be >= 1, got {self.window}")
        _check_non_negative(self, "max_lateness_s", "max_tick_age_s", "min_ping_interval_s")
        self._lateness = deque(maxlen=self.window)

    @classmethod
    def for_loop(cls, rate_hz: float, watchdog_s: float | None) -> WatchdogGate:
        """Defaults for a control loop at ``rate_hz`` under ``WatchdogSec=watchdog_s``.

        Late means more than 5 tick periods (0.5 s at 10 Hz) behind schedule, judged over
        the last 3 ticks; the newest tick may be 3 periods old; pings at most 4 per
        watchdog interval (0.5 s for 2 s). Without a watchdog, 1 s spacing.
        """
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        period_s = 1.0 / rate_hz
        spacing_s = watchdog_s / 4 if watchdog_s else 1.0
        return cls(
            max_lateness_s=5 * period_s,
            max_tick_age_s=3 * period_s,
            window=3,
            min_ping_interval_s=min(spacing_s, 1.0),
        )

    def record_tick(self, now_s: float, lateness_s: float) -> None:
        """Note one control tick that started at ``now_s``, ``lateness_s`` behind."""
        self._lateness.append(lateness_s)
        self._last_tick_s = now_s

    def on_time(self, now_s: float) -> bool:
        """True while the recent ticks were on time and the newest is fresh at ``now_s``."""
        if self._last_tick_s is None or len(self._lateness) < self.window:
            return False
        if now_s - self._last_tick_s > self.max_tick_age_s:
            return False
        # `<=` is False for NaN: a NaN lateness is late.
        return all(late <= self.max_lateness_s for late in self._lateness)

    def should_ping(self, now_s: float) -> bool:
        """True when on time and the previous ping is at least the spacing ago."""
        if not self.on_time(now_s):
            return False
        return self._last_ping_s is None or now_s - self._last_ping_s >= self.min_ping_interval_s

    def record_ping(self, now_s: float) -> None:
        """Note that a ping was sent at ``now_s``."""
        self._last_ping_s = now_s

    def tick(self, now_s: float, lateness_s: float) -> bool:
        """One call per control tick: record it; True means "send WATCHDOG=1 now"."""
        self.record_tick(now_s, lateness_s)
        if self.should_ping(now_s):
            self.record_ping(now_s)
            return True
        return False


@dataclass(frozen=True, slots=True)
class StallDetector:
    """When the loop watchdog fires. Checked every ``poll_s``; fires once the loop has
    been silent for more than ``timeout_s - poll_s``, so that (checks running on time) the
    stream ends at most ``timeout_s`` after the loop's last sign of life. Armed only while
    we stream setpoints."""

    timeout_s: float
    poll_s: float = 0.05

    def __post_init__(self) -> None:
        _check_non_negative(self, "timeout_s", "poll_s")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s!r}")
        # Never poll slower than half the timeout.
        object.__setattr__(self, "poll_s", min(self.poll_s, self.timeout_s / 2))

    @property
    def limit_s(self) -> float:
        """Silence beyond which a check fires."""
        return self.timeout_s - self.poll_s

    def fires(self, silence_s: float, armed: bool) -> bool:
        """True when a check that sees ``silence_s`` of silence must end the stream."""
        return armed and silence_s > self.limit_s
