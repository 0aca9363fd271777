"""Per-stage timings for `robotapp bench tick` and the percept; off in the loop unless asked.
The loop's clock is the HAL's; this measures the computer's own time, as benchmarks must."""
from __future__ import annotations

import time


class Stopwatch:
    def __init__(self, out: dict):
        self.out = out
        self._t = time.perf_counter_ns()

    def lap(self, name: str) -> None:
        now = time.perf_counter_ns()
        self.out[name] = self.out.get(name, 0.0) + (now - self._t) / 1e6
        self._t = now
