"""Timed playback of a HapticPattern's intensity steps on a worker thread, on the HAL clock."""
from __future__ import annotations

import logging
import threading
from typing import Callable

from hal.errors import DeviceError
from hal.interfaces import HapticPattern

log = logging.getLogger("hal.linux.haptic")


class PatternPlayer:
    """Calls set_level(level) at each step boundary of the pattern. The thread polls the HAL
    clock every poll_s of real time, so a virtual clock in a test moves the pattern on too.
    A failure of set_level is kept and raised by the next call into the backend."""

    def __init__(self, clock, set_level: Callable[[float], None], poll_s: float = 0.002):
        self.clock = clock
        self._set_level = set_level
        self._poll_s = poll_s
        self._lock = threading.Lock()
        self._pattern: HapticPattern | None = None
        self._start_ns = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.error: DeviceError | None = None
        self._thread = threading.Thread(target=self._run, name="haptic-pattern", daemon=True)
        self._thread.start()

    def start(self, pattern: HapticPattern) -> None:
        with self._lock:
            self._pattern = pattern
            self._start_ns = self.clock.now_ns()
        self._wake.set()

    def raise_error(self) -> None:
        """Raise (once) the error the player thread met, so the caller's next command fails loudly."""
        err, self.error = self.error, None
        if err is not None:
            raise err

    def cancel(self) -> None:
        with self._lock:
            self._pattern = None

    def playing(self) -> bool:
        with self._lock:
            return self._pattern is not None

    def _run(self) -> None:
        last = None
        while not self._stop.is_set():
            with self._lock:
                pattern, start = self._pattern, self._start_ns
            if pattern is None:
                last = None
                self._wake.wait(0.05)
                self._wake.clear()
                continue
            elapsed = self.clock.now_ns() - start
            level, t = 0.0, 0
            done = True
            for lvl, dur in pattern.steps:
                if elapsed < t + dur:
                    level, done = lvl, False
                    break
                t += dur
            try:
                if (pattern, level) != last:
                    self._set_level(level)
                    last = (pattern, level)
            except DeviceError as exc:
                self.error = exc
                done = True
            if done:
                with self._lock:
                    if self._pattern is pattern:
                        self._pattern = None
            self._stop.wait(self._poll_s)

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=1.0)
