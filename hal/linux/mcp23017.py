"""Cane: MCP23017 I/O expander over I2C for the upper and lower limit switches and the grip."""
from __future__ import annotations

from dataclasses import dataclass

from hal.errors import DeviceBadData
from hal.interfaces import CaneSample
from hal.linux._common import I2CDevice
from hal.schema import setting
from hal.settings import CaneSettings

IODIRA, IPOLA, IOCON, GPPUA, GPIOA = 0x00, 0x02, 0x0A, 0x0C, 0x12


@dataclass(frozen=True)
class Mcp23017CaneSettings(CaneSettings):
    bus: int = setting(1, ge=0)
    address: int = setting(0x20, ge=0x20, le=0x27, doc="0x20 + A2 A1 A0")
    # pins 0..7 are GPA0..7, 8..15 are GPB0..7
    upper_pin: int = setting(0, ge=0, le=15, doc="upper limit switch (to GND, pull-up on)")
    lower_pin: int = setting(1, ge=0, le=15, doc="lower limit switch (to GND, pull-up on)")
    grip_pin: int = setting(2, ge=0, le=15, doc="grip: a touch sensor output or a switch")
    switches_active_low: bool = setting(True, doc="a closed switch pulls its pin to ground")
    grip_active_low: bool = setting(False, doc="TTP223-style touch sensors drive high on touch")
    grip_pull_up: bool = setting(False, doc="pull-up on the grip pin (on for a switch to GND)")
    debounce_samples: int = setting(3, ge=1, le=100, doc="equal consecutive reads before a change counts")

    def __post_init__(self):
        pins = (self.upper_pin, self.lower_pin, self.grip_pin)
        if len(set(pins)) != 3:
            raise ValueError(f"upper_pin, lower_pin, grip_pin must differ, got {pins}")


class Mcp23017Cane:
    """Reads the expander at every call (the loop rate) and debounces by counting: an input
    changes only after `debounce_samples` equal raw reads in a row."""

    role = "cane"

    def __init__(self, settings: Mcp23017CaneSettings, ctx):
        self.settings = settings
        self.clock = ctx.clock
        self._dev = I2CDevice(self.role, settings.bus, settings.address)
        s = settings
        self._pins = (s.upper_pin, s.lower_pin, s.grip_pin)
        self._active_low = (s.switches_active_low, s.switches_active_low, s.grip_active_low)
        self._state: list[bool] | None = None
        self._count = [0, 0, 0]
        self._seq = 0
        try:
            self._setup()
        except BaseException:
            self._dev.close()
            raise

    def _setup(self) -> None:
        s, dev = self.settings, self._dev
        dev.write_u8(IOCON, 0x00)                     # BANK=0 map, sequential addressing
        pull = (1 << s.upper_pin) | (1 << s.lower_pin) | ((1 << s.grip_pin) if s.grip_pull_up else 0)
        mask = sum(1 << p for p in self._pins)
        iodir = dev.read_block(IODIRA, 2)
        dev.write_block(IODIRA, [iodir[0] | (mask & 0xFF), iodir[1] | (mask >> 8)])  # our pins are inputs
        pu = dev.read_block(GPPUA, 2)
        dev.write_block(GPPUA, [(pu[0] & ~mask & 0xFF) | (pull & 0xFF), (pu[1] & ~(mask >> 8) & 0xFF) | (pull >> 8)])
        ipol = dev.read_block(IPOLA, 2)
        dev.write_block(IPOLA, [ipol[0] & ~mask & 0xFF, ipol[1] & ~(mask >> 8) & 0xFF])  # no hidden inversion
        check = dev.read_block(IODIRA, 2)
        if not ((check[0] | check[1] << 8) & mask) == mask:
            raise DeviceBadData(self.role, f"IODIR readback 0x{check[1]:02x}{check[0]:02x} does not make the cane pins inputs")

    def _raw(self) -> list[bool]:
        a, b = self._dev.read_block(GPIOA, 2)
        word = a | (b << 8)
        return [bool((word >> pin) & 1) != low for pin, low in zip(self._pins, self._active_low)]

    def read(self) -> CaneSample | None:
        raw = self._raw()
        t_ns = self.clock.now_ns()
        if self._state is None:
            self._state = raw          # the first read is the state: nothing to debounce against yet
        for i in range(3):
            if raw[i] == self._state[i]:
                self._count[i] = 0
            else:
                self._count[i] += 1
                if self._count[i] >= self.settings.debounce_samples:
                    self._state[i] = raw[i]
                    self._count[i] = 0
        self._seq += 1
        return CaneSample(t_ns, self._seq, *self._state)

    def probe(self) -> dict:
        iodir = self._dev.read_block(IODIRA, 2)
        raw = self._raw()
        return {"chip": "MCP23017", "address": f"0x{self.settings.address:02x}",
                "iodir": f"0x{iodir[1]:02x}{iodir[0]:02x}", "upper": raw[0], "lower": raw[1], "grip": raw[2]}

    def close(self) -> None:
        self._dev.close()
