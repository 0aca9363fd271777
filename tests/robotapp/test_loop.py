"""The fixed-rate loop on a virtual clock: deadlines, overrun skipping, statistics, stop."""
from __future__ import annotations

import os
import signal

from hal.clocks import VirtualClock
from robotapp.loop import FixedRateLoop, StopFlag

PERIOD_NS = 10_000_000   # 100 Hz


def test_ticks_start_on_absolute_deadlines():
    clock = VirtualClock()
    t0 = clock.now_ns()
    starts = []
    loop = FixedRateLoop(clock, 100.0, starts.append)
    report = loop.run(50)
    assert starts == [t0 + k * PERIOD_NS for k in range(50)]
    assert report.ticks == 50 and report.overruns == 0


def test_overrun_skips_missed_ticks_instead_of_bursting():
    clock = VirtualClock()
    t0 = clock.now_ns()
    starts = []

    def tick(now_ns):
        starts.append(now_ns)
        if len(starts) == 5:
            clock.advance_ns(int(3.5 * PERIOD_NS))   # this tick takes 3.5 periods

    report = FixedRateLoop(clock, 100.0, tick).run(10)
    # tick 5 started at 4 periods and ended at 7.5; deadlines 5, 6, 7 are skipped, next at 8
    assert starts[:6] == [t0 + k * PERIOD_NS for k in (0, 1, 2, 3, 4, 8)]
    assert all(b - a >= PERIOD_NS for a, b in zip(starts, starts[1:]))   # never a burst
    assert report.overruns == 1 and report.skipped_ticks == 3


def test_statistics_are_bounded_and_percentiles_correct():
    clock = VirtualClock()
    fake_wall = [0]
    durations = iter([1_000_000] * 99 + [9_000_000] * 1 + [1_000_000] * 1000)

    def wall():
        return fake_wall[0]

    def tick(_now):
        fake_wall[0] += next(durations)

    loop = FixedRateLoop(clock, 100.0, tick, stats_window=64, wall_ns=wall)
    loop.run(1000)
    assert len(loop.tick_ms.window()) == 64           # ring buffer, not a growing list
    assert loop.tick_ms.count == 1000
    report = loop.report()
    assert report.tick_ms_median == 1.0 and report.tick_ms_max == 9.0


def test_stop_flag_ends_the_loop_at_the_next_tick():
    clock = VirtualClock()
    stop = StopFlag()
    seen = []

    def tick(now_ns):
        seen.append(now_ns)
        if len(seen) == 7:
            stop.set("test")

    report = FixedRateLoop(clock, 50.0, tick, stop=stop).run(1000)
    assert report.ticks == 7 and stop.reason == "test"


def test_sigterm_sets_the_flag():
    clock = VirtualClock()
    stop = StopFlag()
    restore = stop.install_signal_handlers()
    try:
        def tick(_now):
            if loop.ticks == 3:
                os.kill(os.getpid(), signal.SIGTERM)
        loop = FixedRateLoop(clock, 50.0, tick, stop=stop)
        report = loop.run(1000)
    finally:
        restore()
    assert stop.reason == "SIGTERM" and report.ticks == 4


def test_watchdog_is_kicked_every_tick():
    kicks = []
    FixedRateLoop(VirtualClock(), 30.0, lambda _n: None, watchdog_kick=lambda: kicks.append(1)).run(12)
    assert len(kicks) == 12
