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
        # Watchers of the robot (the recorder, sd_notify, the sim's scorecard), called with it
        # after every tick: as the loop's observers, outside the tick's measured duration (they
        # are not the robot's work) but inside its period (they still make overruns).
        self.after_tick: list[Callable[[GuideRobot], None]] = []
        self.loop.observers.append(self._after_tick)
        # Called with the stop reason when the loop has ended, before the safe stop (sd_notify
        # STOPPING), and after the devices are closed (the recorder finishes its file).
        self.on_stopping: list[Callable[[str], None]] = []
        self.on_exit: list[Callable[[str], None]] = []
        self.overran = False
        self._seen_overruns = 0

    def overran_since_last_tick(self) -> bool:
        """Did the loop overrun since the previous tick? (The replay answers from the recording.)"""
        seen, self._seen_overruns = self._seen_overruns, self.loop.overruns
        return self.loop.overruns > seen

    def _tick(self, now_ns: int) -> None:
        self.overran = self.overran_since_last_tick()
        self.robot.supervisor.note_overrun(self.overran)
        self.robot.tick(now_ns)

    def _after_tick(self) -> None:
        for fn in self.after_tick:
            fn(self.robot)

    def run(self, ticks: int | None = None, *, close_hal: bool = True) -> LoopReport:
        self.robot.start()
        reason = "tick failed"
        try:
            report = self.loop.run(ticks)
            reason = self.stop.reason or f"{self.loop.ticks} ticks"
            log.info("loop ended (%s)", reason)
            return report
        except BaseException:
            log.exception("tick failed; stopping the robot")
            raise
        finally:
            self._call(self.on_stopping, reason)
            self.robot.safe_stop()
            self.robot.close()
            if close_hal:
                for exc in self.hal.close():
                    log.error("closing a device failed: %s", exc)
            self._call(self.on_exit, reason)

    @staticmethod
    def _call(hooks, reason: str) -> None:
        # A failing hook (a full disk under the recorder) must not skip the safe stop or the others.
        for fn in hooks:
            try:
                fn(reason)
            except Exception:
                log.exception("exit hook %r failed", fn)
