"""Bounded statistics for the loop: a ring buffer of the last N values plus running totals.

Memory is fixed at construction, so a robot that runs for days does not grow.
"""
from __future__ import annotations

import numpy as np


class RingStats:
    def __init__(self, window: int = 4096):
        self._buf = np.zeros(window, dtype=np.float64)
        self._n = 0          # values ever added
        self.total = 0.0
        self.max = float("-inf")

    def add(self, value: float) -> None:
        self._buf[self._n % len(self._buf)] = value
        self._n += 1
        self.total += value
        if value > self.max:
            self.max = value

    @property
    def count(self) -> int:
        return self._n

    def window(self) -> np.ndarray:
        return self._buf[: min(self._n, len(self._buf))]

    def last(self, k: int) -> np.ndarray:
        """The last k values (at most the window), oldest first."""
        k = min(k, self._n, len(self._buf))
        idx = (np.arange(self._n - k, self._n)) % len(self._buf)
        return self._buf[idx]

    def percentile(self, q: float) -> float | None:
        """q in 0..100 over the last `window` values; None when empty."""
        w = self.window()
        return float(np.percentile(w, q)) if len(w) else None

    def mean(self) -> float | None:
        return self.total / self._n if self._n else None
