"""Device and configuration errors raised by every HAL backend.

The supervisor in robotapp turns any DeviceError into a safe stop, a spoken message and a
log line; nothing in hal swallows one.
"""
from __future__ import annotations


class DeviceError(Exception):
    """A device failed. `device` names the role (camera, drive, gyro, ...)."""

    def __init__(self, device: str, message: str):
        super().__init__(f"{device}: {message}")
        self.device = device
        self.message = message


class DeviceTimeout(DeviceError):
    """The device did not answer within its deadline."""


class DeviceDisconnected(DeviceError):
    """The device is gone (unplugged, port closed, heartbeat lost)."""


class DeviceBadData(DeviceError):
    """The device answered with data that fails its checks (checksum, range, size)."""


class ConfigError(ValueError):
    """A board or scenario file is wrong. The message names the file, the key and what was expected."""

    def __init__(self, file: str, key: str, expected: str):
        super().__init__(f"{file}: {key}: {expected}")
        self.file = file
        self.key = key
        self.expected = expected
