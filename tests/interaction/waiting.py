"""Waiting for a background thread or process in a test."""
from __future__ import annotations

import time


def wait_until(pred, timeout_s: float = 60.0) -> bool:
    """Poll pred until it is true; False after timeout_s (a bound for a slow shared
    machine, not a timing assertion)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False
