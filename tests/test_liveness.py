"""The control loop's liveness decisions (apfd.core.liveness) and the loop watchdog thread
(apfd.shell.watchdog), on a fake clock: no sleeps, no timing assertions."""

from __future__ import annotations

import math

import pytest

from apfd.core.liveness import StallDetector, WatchdogGate
from apfd.shell.watchdog import LoopWatchdog

# --- WatchdogGate: the systemd ping decision --------------------------------------------

PERIOD_S = 0.1


def _gate() -> WatchdogGate:
    return WatchdogGate(max_lateness_s=0.5, max_tick_age_s=0.3, window=3, min_ping_interval_s=0.5)


def _run(gate: WatchdogGate, lateness_s: list[float], start_s: float = 0.0) -> list[bool]:
    return [gate.tick(start_s + i * PERIOD_S, late) for i, late in enumerate(lateness_s)]


def test_gate_pings_on_time_ticks_spaced() -> None:
    gate = _gate()
    pings = _run(gate, [0.01] * 30)
    # Not before the window is full, then at most once per 0.5 s.
    assert pings[:2] == [False, False]
    assert pings[2] is True
    ping_times = [i * PERIOD_S for i, p in enumerate(pings) if p]
    assert len(ping_times) >= 5
    assert all(b - a >= 0.5 - 1e-9 for a, b in zip(ping_times, ping_times[1:]))


def test_gate_stops_on_high_lateness_and_recovers() -> None:
    gate = _gate()
    _run(gate, [0.0] * 10)
    start = 10 * PERIOD_S
    late = _run(gate, [0.0, 0.8, 0.0, 0.0], start_s=start)
    assert late == [False, False, False, False]  # one late tick spoils the next window
    assert not gate.on_time(start + 3 * PERIOD_S)
    recovered = _run(gate, [0.0] * 10, start_s=start + 4 * PERIOD_S)
    assert any(recovered)


def test_gate_chronically_late_loop_never_pings() -> None:
    gate = _gate()
    assert not any(_run(gate, [0.6] * 50))


def test_gate_stops_when_ticks_stop() -> None:
    gate = _gate()
    _run(gate, [0.0] * 10)
    last_tick_s = 9 * PERIOD_S
    assert gate.on_time(last_tick_s + 0.2)
    # A separate task asking later: the loop has stopped ticking.
    assert not gate.on_time(last_tick_s + 0.31)
    assert not gate.should_ping(last_tick_s + 5.0)


def test_gate_nan_lateness_is_late() -> None:
    gate = _gate()
    assert not any(_run(gate, [0.0, math.nan, 0.0]))


def test_gate_for_loop_defaults() -> None:
    gate = WatchdogGate.for_loop(rate_hz=10, watchdog_s=2.0)
    assert gate.max_lateness_s == pytest.approx(0.5)
    assert gate.max_tick_age_s == pytest.approx(0.3)
    assert gate.min_ping_interval_s == pytest.approx(0.5)
    # At least two pings per watchdog interval, which systemd needs.
    pings = _run(gate, [0.0] * 40)
    assert sum(pings) >= 2 * (40 * PERIOD_S / 2.0)
    assert WatchdogGate.for_loop(rate_hz=10, watchdog_s=None).min_ping_interval_s == 1.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_lateness_s": -1.0, "max_tick_age_s": 1.0},
        {"max_lateness_s": 1.0, "max_tick_age_s": math.inf},
        {"max_lateness_s": 1.0, "max_tick_age_s": 1.0, "window": 0},
    ],
)
def test_gate_rejects_bad_parameters(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        WatchdogGate(**kwargs)


def test_gate_for_loop_rejects_bad_rate() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        WatchdogGate.for_loop(rate_hz=0, watchdog_s=2.0)


# --- StallDetector: when the loop watchdog fires ------------------------------------------

def test_stall_detector_fires_only_armed_and_past_the_limit() -> None:
    d = StallDetector(timeout_s=1.0, poll_s=0.05)
    assert d.limit_s == pytest.approx(0.95)
    assert not d.fires(0.95, armed=True)
    assert d.fires(0.951, armed=True)
    assert not d.fires(10.0, armed=False)  # not streaming: nothing to stop


def test_stall_detector_polls_at_least_twice_per_timeout() -> None:
    assert StallDetector(timeout_s=0.1, poll_s=0.5).poll_s == pytest.approx(0.05)


@pytest.mark.parametrize("kwargs", [{"timeout_s": 0.0}, {"timeout_s": -1.0}, {"timeout_s": math.nan},
                                    {"timeout_s": 1.0, "poll_s": -0.1}])
def test_stall_detector_rejects_bad_parameters(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        StallDetector(**kwargs)


class _Clock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


class _Vehicle:
    def __init__(self, fail: bool = False) -> None:
        self.stops = 0
        self.fail = fail

    def stop_stream_now(self) -> None:
        self.stops += 1
        if self.fail:
            raise RuntimeError("MAVSDK gone")


def _polled(dog: LoopWatchdog, clock: _Clock, seconds: float) -> list[float]:
    """Run the thread's checks on the fake clock for ``seconds``; the times it fired."""
    fired = []
    end_s = clock.now_s + seconds
    while clock.now_s < end_s - 1e-9:
        clock.now_s += dog.detector.poll_s
        if dog.check():
            fired.append(clock.now_s)
    return fired


def test_watchdog_stops_the_stream_within_the_timeout_of_the_last_feed() -> None:
    clock, vehicle = _Clock(), _Vehicle()
    dog = LoopWatchdog(vehicle, timeout_s=1.0, poll_s=0.05, clock=clock)
    dog.feed(commanding=True)
    fed_s = clock.now_s
    fired = _polled(dog, clock, 3.0)
    assert len(fired) == 1 and vehicle.stops == 1  # once: it disarms itself
    assert 0.95 < fired[0] - fed_s <= 1.0 + 1e-9
    assert dog.last_silence_s == pytest.approx(fired[0] - fed_s)
    assert dog.fired == dog.fired_total == 1 and not dog.armed


def test_watchdog_quiet_while_fed_and_while_not_commanding() -> None:
    clock, vehicle = _Clock(), _Vehicle()
    dog = LoopWatchdog(vehicle, timeout_s=1.0, clock=clock)
    for _ in range(100):  # a loop ticking at 10 Hz
        dog.feed(commanding=True)
        assert not _polled(dog, clock, 0.1)
    dog.feed(commanding=False)  # holding, pilot, link lost: nothing of ours streams
    assert not _polled(dog, clock, 5.0)
    assert vehicle.stops == 0


def test_watchdog_rearms_when_the_loop_commands_again() -> None:
    clock, vehicle = _Clock(), _Vehicle()
    dog = LoopWatchdog(vehicle, timeout_s=1.0, clock=clock)
    dog.feed(commanding=True)
    _polled(dog, clock, 2.0)
    dog.fired = 0  # the loop handled it
    dog.feed(commanding=True)
    assert len(_polled(dog, clock, 2.0)) == 1
    assert dog.fired == 1 and dog.fired_total == 2 and vehicle.stops == 2


def test_watchdog_survives_a_failing_stop() -> None:
    clock, vehicle = _Clock(), _Vehicle(fail=True)
    dog = LoopWatchdog(vehicle, timeout_s=1.0, clock=clock)
    dog.feed(commanding=True)
    assert len(_polled(dog, clock, 2.0)) == 1
    assert dog.fired_total == 1


def test_watchdog_thread_starts_and_stops() -> None:
    dog = LoopWatchdog(_Vehicle(), timeout_s=0.2)
    dog.start()
    dog.stop()
    dog.join(timeout=5.0)
    assert not dog.is_alive()
