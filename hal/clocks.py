"""Clocks: the monotonic wall clock for real runs, a virtual clock for tests and the sim."""
from __future__ import annotations

import time
from typing import Callable

from hal.settings import ClockSettings


class MonotonicClock:
    """time.monotonic_ns; sleeps until an absolute deadline (never a relative drift)."""

    def __init__(self, settings: ClockSettings | None = None, ctx=None):
        pass

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        while True:
            remaining = t_ns - time.monotonic_ns()
            if remaining <= 0:
                return
            time.sleep(remaining / 1e9)


class VirtualClock:
    """Time moves only when someone sleeps or advances it. Listeners (the sim world) are
    called with the new time on every advance, so the world is stepped to it."""

    def __init__(self, settings: ClockSettings | None = None, ctx=None, start_ns: int = 1_000_000_000):
        self._now_ns = start_ns
        self._listeners: list[Callable[[int], None]] = []

    def now_ns(self) -> int:
        return self._now_ns

    def on_advance(self, fn: Callable[[int], None]) -> None:
        self._listeners.append(fn)

    def advance_ns(self, dt_ns: int) -> None:
        self.sleep_until_ns(self._now_ns + dt_ns)

    def sleep_until_ns(self, t_ns: int) -> None:
        if t_ns <= self._now_ns:
            return
        self._now_ns = t_ns
        for fn in self._listeners:
            fn(t_ns)
