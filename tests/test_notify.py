"""The real daemon under a fake systemd: READY, STATUS, WATCHDOG and STOPPING over NOTIFY_SOCKET.

One flight (module fixture, about 20 s): the real `apfd` process against the fake autopilot
over UDP loopback, with ``NOTIFY_SOCKET`` pointing at a :class:`NotifyListener` and
``WATCHDOG_USEC`` set as systemd sets it for ``WatchdogSec=2``. The daemon connects, becomes
ready, takes off and flies; then its control loop is stalled for 3 s (the test hook
``APFD_TEST_STALL_SIGNAL=1`` makes SIGUSR1 block the event loop), and finally SIGTERM stops
it. The tests below read what arrived on the socket, stamped with the receive time on the
monotonic clock (CLOCK_MONOTONIC is system-wide on Linux, so the daemon's flight-log times
``t_s`` are on the same clock).
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest
from daemon_harness import running_daemon

from notify_listener import NotifyListener, NotifyMessage

WATCHDOG_S = 2.0  # WatchdogSec=2, as in systemd/apfd.service
STALL_S = 3.0  # what the daemon's test hook blocks for
RATE_HZ = 10.0  # apf.rate_hz (default)


@dataclass(frozen=True)
class Received:
    at_s: float  # time.monotonic() when the test read it
    message: NotifyMessage

    @property
    def fields(self) -> dict[str, str]:
        return self.message.fields


@dataclass
class Flight:
    pid: int
    exit_code: int
    received: list[Received]
    stall_sent_s: float  # when SIGUSR1 went out
    term_sent_s: float  # when SIGTERM went out
    records: list[dict]
    output: str

    def with_field(self, key: str, value: str | None = None) -> list[Received]:
        return [r for r in self.received
                if key in r.fields and (value is None or r.fields[key] == value)]

    def pings(self) -> list[float]:
        return [r.at_s for r in self.with_field("WATCHDOG", "1")]

    def first(self, key: str, value: str | None = None) -> Received:
        found = self.with_field(key, value)
        assert found, f"no {key}={value or '*'} among {[r.message.raw for r in self.received]}"
        return found[0]


class Collector(threading.Thread):
    """Reads the listener in the background, stamping every message on arrival."""

    def __init__(self, listener: NotifyListener) -> None:
        super().__init__(name="notify-collector", daemon=True)
        self.listener = listener
        self.received: list[Received] = []
        self._lock = threading.Lock()
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            message = self.listener.receive(0.05)
            if message is not None:
                with self._lock:
                    self.received.append(Received(time.monotonic(), message))

    def snapshot(self) -> list[Received]:
        with self._lock:
            return list(self.received)

    def wait_for(self, key: str, value: str, timeout_s: float, output: Callable[[], str]) -> Received:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for r in self.snapshot():
                if r.fields.get(key) == value:
                    return r
            time.sleep(0.05)
        raise AssertionError(f"no {key}={value} within {timeout_s} s; got "
                             f"{[r.message.raw for r in self.snapshot()]}\n{output()[-3000:]}")

    def stop(self) -> None:
        self._stop_event.set()
        self.join(5.0)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    tmp = tmp_path_factory.mktemp("notify")
    env = {
        "WATCHDOG_USEC": str(int(WATCHDOG_S * 1_000_000)),
        # systemd names the watched process; empty means "this one" (and hides any
        # WATCHDOG_PID the test runner itself may have inherited from a service manager).
        "WATCHDOG_PID": "",
        "APFD_TEST_STALL_SIGNAL": "1",
    }
    mission = {"mission": {"waypoints": [{"north": 150, "east": 0}]}}
    with NotifyListener(str(tmp / "notify.sock")) as listener:
        collector = Collector(listener)
        collector.start()
        try:
            with running_daemon(tmp, mission, env={**env, **listener.env()}) as d:
                collector.wait_for("READY", "1", 40, d.output)
                collector.wait_for("STATUS", "avoiding", 40, d.output)
                d.wait_for(lambda: d.setpoints() > 10, 10, "setpoints flowing")
                time.sleep(3.0)  # on-time ticks while flying: pings
                stall_sent_s = time.monotonic()
                d.signal(signal.SIGUSR1)
                time.sleep(STALL_S + 3.0)  # the stall, then the loop on time again
                term_sent_s = time.monotonic()
                d.signal(signal.SIGTERM)
                exit_code = d.wait_exit(20)
                time.sleep(0.3)  # anything still queued on the socket
                yield Flight(d.proc.pid, exit_code, collector.snapshot(), stall_sent_s,
                             term_sent_s, d.records(), d.output())
        finally:
            collector.stop()


@pytest.mark.slow
def test_every_message_comes_from_the_daemon_process(flight: Flight) -> None:
    assert flight.received
    assert {r.message.pid for r in flight.received} == {flight.pid}


@pytest.mark.slow
def test_ready_once_after_connecting_and_reaching_ready(flight: Flight) -> None:
    readies = flight.with_field("READY")
    assert [r.fields for r in readies] == [{"READY": "1", "STATUS": "ready"}]
    before = [r.fields.get("STATUS") for r in flight.received if r.at_s < readies[0].at_s]
    # Connected first (the state after connecting), then the GPS wait ended in "ready".
    assert "waiting_for_gps" in before
    assert before.index("waiting_for_gps") < before.index("ready")


@pytest.mark.slow
def test_status_follows_the_states_in_order(flight: Flight) -> None:
    statuses = [r.fields["STATUS"] for r in flight.received if "STATUS" in r.fields]
    # Every state change, in the order the daemon moved through them (READY=1 repeats "ready").
    changes = [s for i, s in enumerate(statuses) if i == 0 or s != statuses[i - 1]]
    logged = [r["state"] for r in flight.records if r.get("kind") == "state"]
    assert changes[0] == "connecting"  # sent at start, before any transition
    assert changes[1: 1 + len(logged)] == logged
    assert logged[:4] == ["waiting_for_gps", "ready", "taking_off", "avoiding"]
    assert logged[-1] == "stopped"


@pytest.mark.slow
def test_stopping_on_sigterm_is_the_last_message_and_exit_is_0(flight: Flight) -> None:
    assert flight.exit_code == 0, flight.output[-3000:]
    stopping = flight.with_field("STOPPING", "1")
    assert len(stopping) == 1
    assert stopping[0].at_s >= flight.term_sent_s
    assert flight.received[-1] is stopping[0]
    assert flight.with_field("WATCHDOG", "1")[-1].at_s < stopping[0].at_s


@pytest.mark.slow
def test_pings_keep_the_watchdog_fed_while_flying_on_time(flight: Flight) -> None:
    airborne = flight.first("STATUS", "avoiding").at_s
    pings = [t for t in flight.pings() if airborne <= t < flight.stall_sent_s]
    assert len(pings) >= 4  # 3 s and more of flying, a ping every 0.5 s
    gaps = [b - a for a, b in zip([airborne, *pings], pings)]
    # systemd kills the service after WatchdogSec without a ping; the spacing is
    # WatchdogSec/4, so a healthy loop never comes near that.
    assert max(gaps) < WATCHDOG_S
    # Not at the tick rate either: no need to wake PID 1 ten times a second.
    assert len(pings) < (flight.stall_sent_s - airborne) * RATE_HZ / 2


def _stall_start_s(flight: Flight) -> float:
    """When the control loop blocked (the hook's flight-log record, on the shared clock).

    The hook blocks inside one tick, after that tick's watchdog decision.
    """
    stalls = [r for r in flight.records if r.get("kind") == "test_stall"]
    assert len(stalls) == 1, f"expected one test_stall record, found {len(stalls)}"
    assert stalls[0]["seconds"] == STALL_S
    return float(stalls[0]["t_s"])


@pytest.mark.slow
def test_a_stalled_loop_sends_no_pings_until_it_is_on_time_again(flight: Flight) -> None:
    stall_s = _stall_start_s(flight)
    assert flight.stall_sent_s < stall_s < flight.term_sent_s - STALL_S
    pings = flight.pings()
    # Until the stall the loop was on time and pinging (the last ping a spacing or so back).
    before = [t for t in pings if t <= stall_s + 0.5]
    assert before and before[-1] > stall_s - WATCHDOG_S / 2
    after = [t for t in pings if t > stall_s + 0.5]
    assert after, "pings never resumed after the stall"
    # Nothing during the stall (it ends no earlier than stall_s + STALL_S), and not on the
    # late tick that ends it either: the gate waits until the recent ticks are on time
    # again, which is more than a tick period after the stall.
    assert after[0] >= stall_s + STALL_S + 1.5 / RATE_HZ
    # Under systemd this stall (longer than WatchdogSec) would have meant a restart.
    assert after[0] - before[-1] > WATCHDOG_S
    # ...and pinging resumes at the usual spacing until SIGTERM.
    resumed = [t for t in after if t < flight.term_sent_s]
    assert len(resumed) >= 3
    assert max(b - a for a, b in zip(resumed, resumed[1:])) < WATCHDOG_S
