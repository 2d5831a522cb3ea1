"""The daemon's voice on the ground station: STATUSTEXT and ADSB_VEHICLE through the autopilot.

The decisions are the core's (:mod:`apfd.core.statustext`: what to say, how severe, how often;
:mod:`apfd.core.adsb`: the traffic fields and their rate); this edge feeds them the daemon's
events and ticks and sends what is due from its own task, so a slow or broken link never
holds up the control loop: every send is bounded (``SEND_TIMEOUT_S``), failures are counted,
and nothing here can raise into the daemon. ArduPilot forwards both kinds of message from the
companion to its ground-station links (docs/operator.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from typing import Any, Callable, Sequence

from apfd.config import GcsConfig
from apfd.core import adsb, statustext
from apfd.core.apf import Diagnostics
from apfd.core.beacon import Beacon
from apfd.core.state import NeighborState, OwnState
from apfd.shell import logsetup

log = logsetup.get("apfd.gcs")

PUMP_S = 0.1  # how soon the sender looks again while texts wait for their rate limit
IDLE_PUMP_S = 1.0  # with nothing offered, it still looks this often (a repeat's "(+N)" line)
SEND_TIMEOUT_S = 1.0
FLUSH_TIMEOUT_S = 1.5  # at stop: the last words get this long


class GcsReporter:
    def __init__(self, vehicle: Any, cfg: GcsConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.vehicle = vehicle
        self.cfg = cfg
        self.clock = clock
        self.outbox = statustext.Outbox(rate_per_s=cfg.statustext_per_s)
        self.manoeuvres = statustext.ManoeuvreTracker()
        self.schedule = adsb.AdsbSchedule(cfg.adsb_per_vehicle_hz, cfg.adsb_total_hz)
        self.failsafe_reason: str | None = None  # set by the daemon before a FAULT event
        self._traffic: dict[int, tuple[Beacon, float]] = {}  # sender id -> (beacon, age_s at now)
        self._traffic_s = 0.0
        self.counters = {"statustext_sent": 0, "statustext_errors": 0, "adsb_sent": 0, "adsb_errors": 0}
        # Set when there is something to send: the sender runs in the loop turn after the
        # tick that offered it, not on a timer of its own (one loop wake-up fewer per tick).
        self._wake = asyncio.Event()

    # --- what happened (called from the daemon; never blocks, never raises) ----------------
    def say(self, message: statustext.Message) -> None:
        if self.cfg.statustext:
            self.outbox.offer(message, self.clock())
            self._wake.set()

    def state_change(self, state: str, event: str) -> None:
        if state == "stopped":
            return  # close() says it, with the exit code
        if state == "failsafe":
            self.say(statustext.failsafe(self.failsafe_reason or event))
            self.failsafe_reason = None
        else:
            self.say(statustext.state_change(state, event))

    def id_conflict(self, sender_id: int) -> None:
        """Another sender uses ``sender_id`` (ours or a neighbour's): the pilot must know."""
        self.say(statustext.id_conflict(sender_id))

    def connected(self, mode: str) -> None:
        """Once the autopilot is there: say that we will not steer, in shadow or passive mode."""
        if mode in ("shadow", "passive"):
            self.say(statustext.mode_start(mode))

    def tick(self, now_s: float, own: OwnState, neighbors: Sequence[NeighborState], diag: Diagnostics,
             beacons: Sequence[tuple[Beacon, float]]) -> None:
        gated = {t.sender_id for t in diag.neighbors if t.gated_in}
        for m in self.manoeuvres.update(now_s, own, neighbors, gated):
            self.say(m)
        if self.cfg.adsb_out:
            self._traffic = {b.sender_id: (b, age_s) for b, age_s in beacons}
            self._traffic_s = now_s
            if self._traffic:
                self._wake.set()

    # --- the sender task ---------------------------------------------------------------------
    async def _send(self, what: str, method: str, *args: Any) -> bool:
        try:
            # asyncio.timeout, not wait_for: on Python 3.11 wait_for loses a cancellation that
            # arrives as the send completes, and this task then never ends (the daemon hangs
            # at shutdown, seen in tests/test_daemon_wiring.py).
            async with asyncio.timeout(SEND_TIMEOUT_S):
                await getattr(self.vehicle, method)(*args)
            self.counters[f"{what}_sent"] += 1
            return True
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            self.counters[f"{what}_errors"] += 1
            if self.counters[f"{what}_errors"] in (1, 10, 100, 1000):
                log.warning("gcs_send_failed", what=what, error=repr(exc), total=self.counters[f"{what}_errors"])
            return False

    async def pump(self) -> None:
        """Send what is due now (texts first: they are rarer and matter more)."""
        now_s = self.clock()
        if not getattr(getattr(self.vehicle, "telemetry", None), "connected", False):
            return  # queued texts wait (bounded); stale traffic is not worth sending later
        for m in self.outbox.due(now_s):
            await self._send("statustext", "send_status_text", int(m.severity), m.text)
        if self.cfg.adsb_out and self._traffic:
            for sid in self.schedule.due(now_s, sorted(self._traffic)):
                b, age_s = self._traffic[sid]
                fields = adsb.beacon_adsb_fields(b, age_s + max(0.0, now_s - self._traffic_s))
                await self._send("adsb", "send_mavlink", "ADSB_VEHICLE", fields)

    async def run(self) -> None:
        while True:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(IDLE_PUMP_S):
                    await self._wake.wait()
            self._wake.clear()
            try:
                await self.pump()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # the ground station's messages never take the daemon down
                log.error("gcs_pump_failed", error=repr(exc))
            if self.outbox.pending():  # rate-limited, or no link yet: look again soon
                await asyncio.sleep(PUMP_S)
                self._wake.set()

    async def close(self, exit_code: int) -> None:
        """The last words (``apfd: stopped``), sent within ``FLUSH_TIMEOUT_S`` if the link is up."""
        self.say(statustext.stopped(exit_code))
        self._traffic = {}
        deadline = self.clock() + FLUSH_TIMEOUT_S
        with contextlib.suppress(Exception):
            while self.outbox.pending() and self.clock() < deadline:
                await self.pump()
                if self.outbox.pending():
                    await asyncio.sleep(PUMP_S)
