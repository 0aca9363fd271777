"""Shared pieces of the Linux backends: I2C bus access with errno -> DeviceError mapping,
newest-wins sample slots for worker threads."""
from __future__ import annotations

import errno
import threading
from typing import Any, Callable

from hal.errors import DeviceBadData, DeviceDisconnected, DeviceError, DeviceTimeout


def os_error(role: str, exc: OSError, what: str) -> DeviceError:
    """The kernel's I2C/serial errno as the HAL error a supervisor acts on."""
    code = exc.errno
    text = f"{what}: {exc.strerror or exc} (errno {code})"
    if code in (errno.ETIMEDOUT, errno.EAGAIN):
        return DeviceTimeout(role, text)
    if code in (errno.EBADMSG, errno.EPROTO, errno.EILSEQ):
        return DeviceBadData(role, text)
    # EREMOTEIO (no ACK), ENXIO, ENODEV, EIO, ENOENT: the chip or adapter is not there
    return DeviceDisconnected(role, text)


def open_i2c_bus(bus: int) -> Any:
    """smbus2.SMBus(bus). Tests replace smbus2.SMBus with hal.mock.emulators.i2c.FakeI2CBus."""
    import smbus2
    return smbus2.SMBus(bus)


class I2CDevice:
    """One chip at one address. Every transfer is retried once (a lone NACK from motor noise
    is common on a robot); a second failure raises, nothing is swallowed."""

    def __init__(self, role: str, bus: int, address: int, retries: int = 1):
        self.role = role
        self.address = address
        self.retries = retries
        try:
            self._bus = open_i2c_bus(bus)
        except OSError as exc:
            raise os_error(role, exc, f"open /dev/i2c-{bus}") from exc
        self.bus_number = bus

    def _do(self, what: str, fn: Callable, *args):
        last: OSError | None = None
        for _ in range(self.retries + 1):
            try:
                return fn(*args)
            except OSError as exc:
                last = exc
        raise os_error(self.role, last, f"{what} at 0x{self.address:02x} on i2c-{self.bus_number}") from last

    def read_u8(self, reg: int) -> int:
        return self._do(f"read reg 0x{reg:02x}", self._bus.read_byte_data, self.address, reg)

    def write_u8(self, reg: int, value: int) -> None:
        self._do(f"write reg 0x{reg:02x}", self._bus.write_byte_data, self.address, reg, value & 0xFF)

    def read_block(self, reg: int, n: int) -> list[int]:
        data = self._do(f"read {n} bytes from 0x{reg:02x}", self._bus.read_i2c_block_data, self.address, reg, n)
        if len(data) != n:
            raise DeviceBadData(self.role, f"short read at 0x{self.address:02x}: {len(data)} of {n} bytes")
        return list(data)

    def write_block(self, reg: int, data: list[int]) -> None:
        self._do(f"write {len(data)} bytes to 0x{reg:02x}", self._bus.write_i2c_block_data, self.address, reg, data)

    def read_be16(self, reg: int) -> int:
        hi, lo = self.read_block(reg, 2)
        return (hi << 8) | lo

    def write_be16(self, reg: int, value: int) -> None:
        self.write_block(reg, [(value >> 8) & 0xFF, value & 0xFF])

    def close(self) -> None:
        try:
            self._bus.close()
        except OSError:
            pass  # closing a file descriptor of a vanished adapter: nothing left to release


def s16(value: int) -> int:
    return value - 0x10000 if value & 0x8000 else value


class Newest:
    """A newest-wins slot a worker thread writes and the loop reads without waiting: the
    sample, or the error that is current now. A new sample clears the error."""

    def __init__(self):
        self._lock = threading.Lock()
        self._sample = None
        self._error: DeviceError | None = None

    def put(self, sample) -> None:
        with self._lock:
            self._sample = sample
            self._error = None

    def fail(self, error: DeviceError) -> None:
        with self._lock:
            self._error = error

    def get(self):
        with self._lock:
            if self._error is not None:
                raise self._error
            return self._sample

    def peek(self):
        with self._lock:
            return self._sample, self._error
