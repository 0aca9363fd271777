"""The fixed-rate scheduler: absolute deadlines on the HAL clock, overruns skipped.

Deadlines are next = start + k * period on the HAL clock (never `sleep(period)`, which
drifts). A tick that ends past the next deadline is an overrun: it is counted and the
missed deadlines are skipped, so the loop never runs a burst of late ticks to catch up.
Tick durations are measured with a wall clock even when the HAL clock is virtual (the sim
runs faster than real time, but a tick still costs real CPU), and with the loop thread's CPU
clock: on a shared machine the difference is the time the tick waited for a core.
"""
from __future__ import annotations

import logging
import signal
import time
from dataclasses import dataclass
from typing import Callable

from robotapp.stats import RingStats

log = logging.getLogger("robotapp.loop")


@dataclass(frozen=True)
class LoopReport:
    rate_hz: float
    ticks: int
    overruns: int
    skipped_ticks: int
    tick_ms_median: float | None
    tick_ms_p99: float | None
    tick_ms_max: float | None
    jitter_ms_p99: float | None
    tick_ms_cpu_median: float | None = None     # the loop thread's CPU time per tick
    tick_ms_cpu_p99: float | None = None

    def as_dict(self) -> dict:
        return dict(self.__dict__)

    def summary(self) -> str:
        def ms(v):
            return "n/a" if v is None else f"{v:.2f} ms"
        return (f"loop: {self.rate_hz:g} Hz, {self.ticks} ticks, {self.overruns} overruns "
                f"({self.skipped_ticks} ticks skipped), tick p50 {ms(self.tick_ms_median)}, "
                f"p99 {ms(self.tick_ms_p99)} (cpu p50 {ms(self.tick_ms_cpu_median)}, p99 {ms(self.tick_ms_cpu_p99)}), "
                f"jitter p99 {ms(self.jitter_ms_p99)}")


class StopFlag:
    """Set by SIGTERM/SIGINT (or by code); the loop ends at the next tick boundary."""

    def __init__(self):
        self.is_set = False
        self.reason = ""

    def set(self, reason: str = "requested") -> None:
        self.is_set = True
        self.reason = reason

    def install_signal_handlers(self) -> Callable[[], None]:
        """Route SIGTERM and SIGINT to this flag; returns a function restoring the old handlers."""
        old = {}

        def handler(signum, _frame):
            self.set(signal.Signals(signum).name)

        for sig in (signal.SIGTERM, signal.SIGINT):
            old[sig] = signal.signal(sig, handler)

        def restore():
            for sig, h in old.items():
                signal.signal(sig, h)
        return restore


class FixedRateLoop:
    def __init__(self, clock, rate_hz: float, tick: Callable[[int], None], *,
                 stop: StopFlag | None = None, watchdog_kick: Callable[[], None] | None = None,
                 stats_window: int = 4096, wall_ns: Callable[[], int] = time.perf_counter_ns,
                 measure_jitter: bool = True, cpu_ns: Callable[[], int] = time.thread_time_ns):
        if rate_hz <= 0:
            raise ValueError("rate_hz must be positive")
        self.clock = clock
        self.rate_hz = rate_hz
        self.period_ns = int(round(1e9 / rate_hz))
        self.tick = tick
        self.stop = stop or StopFlag()
        self.watchdog_kick = watchdog_kick
        self.wall_ns = wall_ns
        self.cpu_ns = cpu_ns
        self.measure_jitter = measure_jitter
        self.ticks = 0
        self.overruns = 0
        self.skipped_ticks = 0
        self.tick_ms = RingStats(stats_window)
        self.jitter_ms = RingStats(stats_window)
        self.tick_cpu_ms = RingStats(stats_window)
        # Called after every tick, outside its measured duration: watchers of the robot (the
        # sim's scorecard), not part of its work. They still spend the period's wall time.
        self.observers: list[Callable[[], None]] = []

    def run(self, max_ticks: int | None = None) -> LoopReport:
        """Run until the stop flag is set or max_ticks ticks have run. Exceptions from a tick
        propagate (the caller makes the robot safe and exits non-zero)."""
        next_ns = self.clock.now_ns()
        while not self.stop.is_set and (max_ticks is None or self.ticks < max_ticks):
            self.clock.sleep_until_ns(next_ns)
            start_clock = self.clock.now_ns()
            if self.measure_jitter:
                self.jitter_ms.add((start_clock - next_ns) / 1e6)
            t0, c0 = self.wall_ns(), self.cpu_ns()
            self.tick(start_clock)
            self.tick_ms.add((self.wall_ns() - t0) / 1e6)
            self.tick_cpu_ms.add((self.cpu_ns() - c0) / 1e6)
            self.ticks += 1
            for fn in self.observers:
                fn()
            if self.watchdog_kick is not None:
                self.watchdog_kick()
            next_ns += self.period_ns
            now = self.clock.now_ns()
            if now > next_ns:
                # Late: skip every deadline already missed, resume on the grid.
                missed = (now - next_ns) // self.period_ns + 1
                self.overruns += 1
                self.skipped_ticks += missed
                next_ns += missed * self.period_ns
                log.debug("overrun: %d tick(s) skipped", missed)
        return self.report()

    def report(self) -> LoopReport:
        return LoopReport(
            rate_hz=self.rate_hz, ticks=self.ticks, overruns=self.overruns, skipped_ticks=self.skipped_ticks,
            tick_ms_median=self.tick_ms.percentile(50), tick_ms_p99=self.tick_ms.percentile(99),
            tick_ms_max=self.tick_ms.max if self.tick_ms.count else None,
            jitter_ms_p99=self.jitter_ms.percentile(99) if self.measure_jitter else None,
            tick_ms_cpu_median=self.tick_cpu_ms.percentile(50), tick_ms_cpu_p99=self.tick_cpu_ms.percentile(99))
