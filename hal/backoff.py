"""Restart and reopen delays for a device or a worker that failed."""
from __future__ import annotations


class Backoff:
    """Reopen delays: first, 2x each failure, capped; reset on success."""

    def __init__(self, first_s: float = 0.2, max_s: float = 5.0):
        self.first_s = first_s
        self.max_s = max_s
        self.next_s = first_s

    def failed(self) -> float:
        delay = self.next_s
        self.next_s = min(self.max_s, self.next_s * 2)
        return delay

    def reset(self) -> None:
        self.next_s = self.first_s
