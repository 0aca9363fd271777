"""hal: everything that touches hardware. Imports nothing from robotapp."""
from hal.errors import ConfigError, DeviceBadData, DeviceDisconnected, DeviceError, DeviceTimeout

__all__ = ["ConfigError", "DeviceBadData", "DeviceDisconnected", "DeviceError", "DeviceTimeout"]
