"""The user sets the pace through the cane (seed 000 section 1): the upper switch closed
(the user lags) slows the robot, the lower (the user pushes) speeds it up, at a bounded rate
and within the speed limits; no grip, no motion."""
from __future__ import annotations

from hal.interfaces import CaneSample


class Pace:
    def __init__(self, gc):
        self.gc = gc
        self.pace_mps = gc.start_speed_mps

    def adjust(self, steps: int) -> float:
        """A spoken 'faster' (+1) or 'slower' (-1)."""
        self.pace_mps = self._clip(self.pace_mps + steps * self.gc.pace_step_mps)
        return self.pace_mps

    def _clip(self, v: float) -> float:
        return max(self.gc.min_speed_mps, min(self.gc.max_speed_mps, v))

    def update(self, cane: CaneSample | None, dt_s: float, moving_at_pace: bool) -> float:
        """The speed the user wants now; 0 without a hand on the handle. The pace only rises
        while the robot actually moves at it (pushing against an obstacle slowdown is not a
        wish to go faster)."""
        if cane is None or not cane.grip:
            return 0.0
        if cane.upper and not cane.lower:
            self.pace_mps = self._clip(self.pace_mps - self.gc.pace_rate_mps2 * dt_s)
        elif cane.lower and not cane.upper and moving_at_pace:
            self.pace_mps = self._clip(self.pace_mps + self.gc.pace_rate_mps2 * dt_s)
        return self.pace_mps
