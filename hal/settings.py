"""Settings every backend of a device kind shares. A backend's own settings subclass these.

They describe the hardware (geometry, rates, limits of the parts) and are read both by the
backend and, through the board config, by robotapp (camera model, wheel geometry).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from hal.schema import setting


@dataclass(frozen=True)
class ClockSettings:
    pass


@dataclass(frozen=True)
class CameraSettings:
    width: int = setting(320, ge=16, le=4096, doc="frame width, px")
    height: int = setting(240, ge=16, le=4096, doc="frame height, px")
    fps: float = setting(30.0, gt=0, le=240, doc="frame rate, Hz")
    hfov_deg: float = setting(62.0, gt=5, lt=175, doc="horizontal field of view; gives fx when fx is not set")
    fx: float | None = setting(None, gt=0, doc="focal length, px (default from hfov_deg)")
    fy: float | None = setting(None, gt=0, doc="focal length, px (default fx)")
    cx: float | None = setting(None, doc="principal point x, px (default centre)")
    cy: float | None = setting(None, doc="principal point y, px (default centre)")
    distortion: tuple[float, ...] = setting((0.0, 0.0, 0.0, 0.0, 0.0), doc="OpenCV k1 k2 p1 p2 k3")
    mount_x_m: float = setting(0.10, doc="camera position ahead of the wheel axle")
    mount_y_m: float = setting(0.0, doc="camera position left of the robot centre")
    mount_height_m: float = setting(0.45, gt=0, lt=3, doc="camera height above the floor")
    pitch_down_deg: float = setting(10.0, ge=-45, le=90, doc="camera tilt below the horizon")
    stereo: bool = setting(False, doc="side-by-side stereo frames (left | right)")
    baseline_m: float = setting(0.06, gt=0, lt=1, doc="stereo baseline")

    def __post_init__(self):
        if len(self.distortion) not in (4, 5, 8):
            raise ValueError(f"distortion: expected 4, 5 or 8 coefficients, got {len(self.distortion)}")

    @property
    def fx_px(self) -> float:
        return self.fx if self.fx is not None else (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def fy_px(self) -> float:
        return self.fy if self.fy is not None else self.fx_px

    @property
    def cx_px(self) -> float:
        return self.cx if self.cx is not None else (self.width - 1) / 2

    @property
    def cy_px(self) -> float:
        return self.cy if self.cy is not None else (self.height - 1) / 2


@dataclass(frozen=True)
class DriveSettings:
    wheel_radius_m: float = setting(0.05, gt=0, lt=1)
    track_width_m: float = setting(0.30, gt=0, lt=3, doc="distance between the wheel contact points")
    max_wheel_rps: float = setting(40.0, gt=0, doc="wheel angular speed limit of the motors, rad/s")
    footprint_length_m: float = setting(0.45, gt=0, doc="robot body length (collision footprint)")
    footprint_width_m: float = setting(0.40, gt=0, doc="robot body width")

    def wheel_velocities(self, v_mps: float, omega_rps: float) -> tuple[float, float]:
        """Differential drive: body (v, omega) -> (left, right) wheel rad/s."""
        half = self.track_width_m / 2
        return ((v_mps - omega_rps * half) / self.wheel_radius_m,
                (v_mps + omega_rps * half) / self.wheel_radius_m)


@dataclass(frozen=True)
class GyroSettings:
    pass


@dataclass(frozen=True)
class HapticSettings:
    pass


@dataclass(frozen=True)
class CaneSettings:
    pass


@dataclass(frozen=True)
class SpeechOutSettings:
    voice: str = setting("en-us", doc="espeak-ng voice")
    rate_wpm: int = setting(160, ge=80, le=450)
    volume: float = setting(0.8, ge=0, le=1)


@dataclass(frozen=True)
class SpeechInSettings:
    sample_rate_hz: int = setting(16000, ge=8000, le=48000)


@dataclass(frozen=True)
class GpsSettings:
    pass


@dataclass(frozen=True)
class BatterySettings:
    pass


SETTINGS_BY_KIND = {
    "clock": ClockSettings, "camera": CameraSettings, "ground_camera": CameraSettings,
    "drive": DriveSettings, "gyro": GyroSettings, "haptic": HapticSettings, "cane": CaneSettings,
    "speech_out": SpeechOutSettings, "speech_in": SpeechInSettings, "gps": GpsSettings,
    "battery": BatterySettings,
}


def camera_info(s: CameraSettings) -> "CameraInfo":
    from hal.interfaces import CameraInfo
    return CameraInfo(width=s.width, height=s.height, fps=s.fps, fx=s.fx_px, fy=s.fy_px,
                      cx=s.cx_px, cy=s.cy_px, distortion=tuple(s.distortion),
                      stereo=s.stereo, baseline_m=s.baseline_m)
