"""Replay backend: a recorded walk (robotapp.record, MCAP) played back as devices.

`robotapp replay FILE.mcap` builds these through the board registry with the recording in
the build options; a board file may also name them directly (driver = "replay",
file = "walk.mcap"), each with its kind's usual settings besides `file`.
"""
from __future__ import annotations

from dataclasses import make_dataclass

from hal.schema import setting
from hal.settings import SETTINGS_BY_KIND


def _with_file(kind: str) -> type:
    base = SETTINGS_BY_KIND[kind]
    cls = make_dataclass(f"Replay{base.__name__}", [("file", str, setting("", doc="the recording (.mcap)"))],
                         bases=(base,), frozen=True)
    cls.__module__ = __name__
    return cls


ReplayClockSettings = _with_file("clock")
ReplayCameraSettings = _with_file("camera")
ReplayDriveSettings = _with_file("drive")
ReplayGyroSettings = _with_file("gyro")
ReplayHapticSettings = _with_file("haptic")
ReplayCaneSettings = _with_file("cane")
ReplaySpeechOutSettings = _with_file("speech_out")
ReplaySpeechInSettings = _with_file("speech_in")
ReplayGpsSettings = _with_file("gps")
ReplayBatterySettings = _with_file("battery")

_D = "hal.replay.devices:"
_S = "hal.replay:"
DRIVERS = {
    ("clock", "replay"): (_D + "ReplayClock", _S + "ReplayClockSettings"),
    ("camera", "replay"): (_D + "ReplayCamera", _S + "ReplayCameraSettings"),
    ("drive", "replay"): (_D + "ReplayDrive", _S + "ReplayDriveSettings"),
    ("gyro", "replay"): (_D + "ReplayGyro", _S + "ReplayGyroSettings"),
    ("haptic", "replay"): (_D + "ReplayHaptic", _S + "ReplayHapticSettings"),
    ("cane", "replay"): (_D + "ReplayCane", _S + "ReplayCaneSettings"),
    ("speech_out", "replay"): (_D + "ReplaySpeechOut", _S + "ReplaySpeechOutSettings"),
    ("speech_in", "replay"): (_D + "ReplaySpeechIn", _S + "ReplaySpeechInSettings"),
    ("gps", "replay"): (_D + "ReplayGps", _S + "ReplayGpsSettings"),
    ("battery", "replay"): (_D + "ReplayBattery", _S + "ReplayBatterySettings"),
}
