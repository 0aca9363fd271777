"""Runs the robot on an open Hal: the loop, the signals, and the safe state on the way out.

Shared by `robotapp run`, `robotapp sim` and `robotapp replay`, so every way of running the
robot ends the same way: drive stopped and haptic off before the devices close, in reverse
start order; an exception in a tick is logged with its traceback and re-raised.
"""
from __future__ import annotations

import logging
from typing import Callable

from hal.interfaces import Hal
from robotapp.config import BoardConfig
from robotapp.loop import FixedRateLoop, LoopReport, StopFlag
from robotapp.robot import GuideRobot

log = logging.getLogger("robotapp.app")


class App:
    def __init__(self, hal: Hal, config: BoardConfig, *, stop: StopFlag | None = None,
                 watchdog_kick: Callable[[], None] | None = None, measure_jitter: bool = True):
        self.hal = hal
        self.config = config
        self.stop = stop or StopFlag()
        self.robot = GuideRobot(hal, config)
        self.loop = FixedRateLoop(hal.clock, config.loop.rate_hz, self._tick, stop=self.stop,
                                  watchdog_kick=watchdog_kick, stats_window=config.loop.stats_window,
                                  measure_jitter=measure_jitter)
        self.after_tick: list[Callable[[GuideRobot], None]] = []

    def _tick(self, now_ns: int) -> None:
        self.robot.supervisor.note_overrun(self.loop.overruns > getattr(self, "_seen_overruns", 0))
        self._seen_overruns = self.loop.overruns
        self.robot.tick(now_ns)
        for fn in self.after_tick:
            fn(self.robot)

    def run(self, ticks: int | None = None, *, close_hal: bool = True) -> LoopReport:
        self.robot.start()
        try:
            report = self.loop.run(ticks)
            log.info("loop ended (%s)", self.stop.reason or f"{self.loop.ticks} ticks")
            return report
        except BaseException:
            log.exception("tick failed; stopping the robot")
            raise
        finally:
            self.robot.safe_stop()
            if close_hal:
                for exc in self.hal.close():
                    log.error("closing a device failed: %s", exc)
