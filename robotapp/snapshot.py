"""What one tick sensed: the newest sample of every device, and the errors of those that failed."""
from __future__ import annotations

from dataclasses import dataclass, field

from hal.errors import DeviceError
from hal.interfaces import (BatterySample, CaneSample, EncoderSample, Frame, GpsFix, GyroSample,
                            Utterance)


@dataclass
class Snapshot:
    now_ns: int
    frame: Frame | None = None
    new_frame: bool = False                 # frame.seq differs from the previous tick's
    ground_frame: Frame | None = None
    new_ground_frame: bool = False
    encoders: EncoderSample | None = None
    gyro: GyroSample | None = None
    cane: CaneSample | None = None
    gps: GpsFix | None = None
    battery: BatterySample | None = None
    utterances: list[Utterance] = field(default_factory=list)
    errors: dict[str, DeviceError] = field(default_factory=dict)   # role -> the error of this tick
