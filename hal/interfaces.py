"""The HAL contracts: one Protocol per device, frozen dataclasses for samples.

Every sample carries `t_ns` (monotonic capture time, from the HAL clock's time base) and
`seq` (a per-device sequence number that rises by one per new sample), so a consumer can tell
a fresh sample from a repeated one and measure its age. Reads never block: they return the
newest sample, or None when the device has produced none yet, and raise a DeviceError
subclass (hal.errors) when the device has failed.

Conventions: SI units in names; robot frame x forward, y left, z up (REP 103); image frame x
right, y down, origin top-left.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


# ---------------------------------------------------------------- samples

@dataclass(frozen=True, slots=True)
class CameraInfo:
    width: int
    height: int
    fps: float
    fx: float
    fy: float
    cx: float
    cy: float
    # OpenCV order (k1, k2, p1, p2, k3); all zero for an ideal pinhole.
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    stereo: bool = False
    baseline_m: float = 0.0

    def camera_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    t_ns: int
    seq: int
    gray: np.ndarray                       # uint8, HxW (the left image of a stereo pair)
    color: np.ndarray | None = None        # uint8, HxWx3 BGR, when the camera gives colour
    right_gray: np.ndarray | None = None   # uint8, HxW, the right image of a stereo pair


@dataclass(frozen=True, slots=True)
class EncoderSample:
    t_ns: int
    seq: int
    left_rad: float         # cumulative wheel angle, unwrapped, forward positive
    right_rad: float
    left_rps: float         # wheel angular velocity, rad/s, forward positive
    right_rps: float


@dataclass(frozen=True, slots=True)
class GyroSample:
    t_ns: int
    seq: int
    yaw_rate_rps: float                                  # about robot z, CCW positive
    rates_rps: tuple[float, float, float] | None = None  # about x, y, z of the robot frame
    accel_mps2: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class CaneSample:
    t_ns: int
    seq: int
    upper: bool     # upper limit switch closed: the handle is pulled back, the user lags
    lower: bool     # lower limit switch closed: the handle is pushed in, the user pushes
    grip: bool      # a hand is on the handle


@dataclass(frozen=True, slots=True)
class Utterance:
    t_ns: int       # end of the utterance
    seq: int
    text: str       # recognised words, lower case; "" when nothing matched the grammar
    confidence: float  # 0..1


@dataclass(frozen=True, slots=True)
class GpsFix:
    t_ns: int
    seq: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    hdop: float
    fix_quality: int   # NMEA GGA quality: 1 GPS, 2 DGPS, 4 RTK fixed, ...
    satellites: int


@dataclass(frozen=True, slots=True)
class BatterySample:
    t_ns: int
    seq: int
    voltage_v: float
    fraction: float               # 0..1 state of charge
    current_a: float | None = None


@dataclass(frozen=True, slots=True)
class HapticPattern:
    """A named vibration pattern: (intensity 0..1, duration in ns) steps, played once."""
    name: str
    steps: tuple[tuple[float, int], ...]

    @property
    def duration_ns(self) -> int:
        return sum(d for _, d in self.steps)


# Speech priorities: a higher number wins the speaker.
PRIORITY_INFO = 0
PRIORITY_NAVIGATION = 1
PRIORITY_SAFETY = 2


# ---------------------------------------------------------------- devices

@runtime_checkable
class Clock(Protocol):
    def now_ns(self) -> int: ...
    def sleep_until_ns(self, t_ns: int) -> None: ...


@runtime_checkable
class Device(Protocol):
    def close(self) -> None: ...


@runtime_checkable
class Camera(Device, Protocol):
    @property
    def info(self) -> CameraInfo: ...
    def latest(self) -> Frame | None:
        """The newest frame (never a queue of old ones), or None before the first."""


@runtime_checkable
class Drive(Device, Protocol):
    def set_wheel_velocities(self, left_rps: float, right_rps: float) -> None: ...
    def set_velocity(self, v_mps: float, omega_rps: float) -> None: ...
    def stop(self) -> None:
        """Command zero wheel velocity now. Must not raise on a healthy bus."""
    def read_encoders(self) -> EncoderSample | None: ...


@runtime_checkable
class Gyro(Device, Protocol):
    def read(self) -> GyroSample | None: ...


@runtime_checkable
class Haptic(Device, Protocol):
    def set_intensity(self, level: float) -> None:
        """Vibrate at level 0..1 from now on (0 is off)."""
    def play(self, pattern: HapticPattern) -> None:
        """Play a pattern once, replacing what plays now."""
    def off(self) -> None: ...


@runtime_checkable
class Cane(Device, Protocol):
    def read(self) -> CaneSample | None: ...


@runtime_checkable
class SpeechOut(Device, Protocol):
    def say(self, text: str, priority: int = PRIORITY_INFO) -> None:
        """Start speaking text; a higher priority interrupts a lower one."""
    def is_speaking(self) -> bool: ...
    def cancel(self) -> None: ...
    def set_volume(self, level: float) -> None:
        """Speak at level 0..1 from the next message on (the user said louder or quieter)."""


@runtime_checkable
class SpeechIn(Device, Protocol):
    def poll(self) -> list[Utterance]:
        """Utterances recognised since the last poll, oldest first (bounded)."""


@runtime_checkable
class Gps(Device, Protocol):
    def read(self) -> GpsFix | None:
        """The newest fix, or None while there is no fix."""


@runtime_checkable
class Battery(Device, Protocol):
    def read(self) -> BatterySample | None: ...


# ---------------------------------------------------------------- the whole

# Start order; devices are closed in the reverse of it.
DEVICE_ROLES = ("camera", "ground_camera", "drive", "gyro", "haptic", "cane",
                "speech_out", "speech_in", "gps", "battery")
OPTIONAL_ROLES = frozenset({"ground_camera", "gps", "battery"})


@dataclass
class Hal:
    """Holds every device of a board. Close it once; it closes devices in reverse order."""
    clock: Clock
    camera: Camera
    drive: Drive
    gyro: Gyro
    haptic: Haptic
    cane: Cane
    speech_out: SpeechOut
    speech_in: SpeechIn
    gps: Gps | None = None
    battery: Battery | None = None
    ground_camera: Camera | None = None
    # Backend-owned extras that robotapp never reads (the sim world, for the scorecard).
    extras: dict = field(default_factory=dict)
    _closed: bool = False

    def devices(self) -> list[tuple[str, Device]]:
        """(role, device) in start order, optional roles left out when absent."""
        out = []
        for role in DEVICE_ROLES:
            dev = getattr(self, role)
            if dev is not None:
                out.append((role, dev))
        return out

    def close(self) -> list[Exception]:
        """Close every device in reverse start order; return what failed (each is also
        re-raised as a group by the caller when it matters)."""
        if self._closed:
            return []
        self._closed = True
        errors: list[Exception] = []
        for _role, dev in reversed(self.devices()):
            try:
                dev.close()
            except Exception as exc:  # a failing close must not keep the others open
                errors.append(exc)
        close_clock = getattr(self.clock, "close", None)
        if close_clock is not None:
            close_clock()
        return errors
