"""The vibration patterns of the one motor in the handle, by name."""
from __future__ import annotations

from hal.interfaces import HapticPattern

_MS = 1_000_000

PATTERNS = {
    # a long buzz: the robot stops
    "stop": HapticPattern("stop", ((1.0, 800 * _MS), (0.0, 50 * _MS))),
    # a double pulse: a turn is coming
    "turn": HapticPattern("turn", ((0.8, 120 * _MS), (0.0, 120 * _MS), (0.8, 120 * _MS), (0.0, 50 * _MS))),
    # three short strong pulses, twice: a fault (unlike anything in normal guiding)
    "fault": HapticPattern("fault", tuple(step for _ in range(6) for step in ((1.0, 80 * _MS), (0.0, 80 * _MS)))),
    # one short pulse: acknowledged
    "ack": HapticPattern("ack", ((0.6, 100 * _MS), (0.0, 50 * _MS))),
    # a gentle rising triple: ready / guiding starts
    "start": HapticPattern("start", ((0.3, 100 * _MS), (0.0, 80 * _MS), (0.6, 100 * _MS), (0.0, 80 * _MS),
                                     (0.9, 100 * _MS), (0.0, 50 * _MS))),
}
