"""The loop's observers (the sim's scorecard) run after every tick, outside its measured
duration, but their time still counts against the period (fake wall clock: no timing)."""
from __future__ import annotations

from hal.clocks import VirtualClock
from robotapp.loop import FixedRateLoop

PERIOD_NS = 10_000_000   # 100 Hz


def test_observer_time_is_not_tick_time_but_still_overruns():
    clock = VirtualClock()
    wall = [0]
    order = []

    def tick(_now):
        order.append("tick")
        wall[0] += 2_000_000                   # the robot's tick: 2 ms

    def observe():
        order.append("observe")
        wall[0] += 30_000_000                  # a slow watcher: 30 ms of wall time...
        if len(order) == 6:
            clock.advance_ns(int(1.5 * PERIOD_NS))   # ...and, once, of the loop's clock

    loop = FixedRateLoop(clock, 100.0, tick, wall_ns=lambda: wall[0])
    loop.observers.append(observe)
    report = loop.run(5)
    assert order == ["tick", "observe"] * 5
    assert report.tick_ms_median == 2.0 and report.tick_ms_max == 2.0
    assert report.overruns == 1 and report.skipped_ticks == 1     # started at 2 periods, ended at 3.5


def test_tick_cpu_time_is_measured_beside_wall_time():
    """On a shared machine a tick may wait for a core: the wall time says how long it took,
    the loop thread's CPU clock how much work it was."""
    clock = VirtualClock()
    wall, cpu = [0], [0]

    def tick(_now):
        wall[0] += 8_000_000                   # 8 ms of wall time, of which 3 ms were work
        cpu[0] += 3_000_000

    loop = FixedRateLoop(clock, 100.0, tick, wall_ns=lambda: wall[0], cpu_ns=lambda: cpu[0])
    report = loop.run(4)
    assert report.tick_ms_median == 8.0 and report.tick_ms_cpu_median == 3.0 and report.tick_ms_cpu_p99 == 3.0
    assert "cpu p50 3.00 ms" in report.summary()
