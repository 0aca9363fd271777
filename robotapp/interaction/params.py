"""Tunables of the interaction layer (the [interaction] table of a board file)."""
from __future__ import annotations

from dataclasses import dataclass

from hal.schema import setting
from robotapp.interaction.commands import MIN_CONFIDENCE


@dataclass(frozen=True)
class InteractionConfig:
    repeat_interval_s: float = setting(4.0, ge=0, doc="the same message is not said again sooner")
    min_confidence: float = setting(MIN_CONFIDENCE, ge=0, le=1,
                                    doc="recogniser confidence below this is rejected (scripts/voice-eval)")
    stop_min_confidence: float = setting(0.2, ge=0, le=1,
                                         doc="threshold for stop and wait: a false stop is safe, a missed one is not")
    sorry_interval_s: float = setting(5.0, ge=0, doc="'sorry, say that again' not more often than this")
    announce_lead_s: float = setting(1.5, ge=0.5, le=10,
                                     doc="turns and stops are announced this long before they happen")
    queue_len: int = setting(8, ge=1, le=64, doc="messages waiting for the speaker (the least urgent go first)")
    volume_step: float = setting(0.15, gt=0, le=0.5, doc="louder/quieter change the volume by this")
    min_volume: float = setting(0.2, ge=0, le=1, doc="quieter never goes below this: the user must hear alarms")
    pace_step: float = setting(0.1, gt=0, le=0.5, doc="faster/slower change the pace factor by this")
    proximity_far_m: float = setting(2.5, gt=0, doc="obstacle pulses start at this distance")
    proximity_near_m: float = setting(0.5, gt=0, doc="pulses are fastest at this distance")
    proximity_min_hz: float = setting(1.0, gt=0, doc="pulse rate at proximity_far_m")
    proximity_max_hz: float = setting(8.0, gt=0, doc="pulse rate at proximity_near_m and closer")
    proximity_level: float = setting(0.5, gt=0, le=1, doc="intensity of a proximity pulse")
    proximity_pulse_ms: float = setting(50.0, gt=0, doc="length of a proximity pulse")

    def __post_init__(self):
        if self.proximity_near_m >= self.proximity_far_m:
            raise ValueError("proximity_near_m must be below proximity_far_m")
        if self.proximity_min_hz > self.proximity_max_hz:
            raise ValueError("proximity_min_hz must not exceed proximity_max_hz")
        if self.proximity_pulse_ms * 1e-3 * self.proximity_max_hz >= 1.0:
            raise ValueError("proximity_pulse_ms is too long for proximity_max_hz: the pulses would merge")
