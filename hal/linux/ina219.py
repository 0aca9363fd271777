"""Battery: TI INA219 high-side current monitor over I2C."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.errors import DeviceBadData
from hal.interfaces import BatterySample
from hal.linux._common import I2CDevice, s16
from hal.schema import setting
from hal.settings import BatterySettings

CONFIG, SHUNT, BUS, POWER, CURRENT, CALIBRATION = range(6)


@dataclass(frozen=True)
class Ina219Settings(BatterySettings):
    bus: int = setting(1, ge=0)
    address: int = setting(0x40, ge=0x40, le=0x4F)
    shunt_ohm: float = setting(0.1, gt=0, le=10, doc="the shunt resistor (0.1 ohm on the common boards)")
    max_current_a: float = setting(3.2, gt=0, le=50, doc="largest current to measure; sets the current LSB")
    bus_range_v: int = setting(32, doc="16 or 32 V bus range (BRNG)")
    # open-circuit voltage -> state of charge, a 3S Li-ion pack by default (ascending voltages)
    curve_v: tuple[float, ...] = setting((9.0, 10.2, 10.8, 11.1, 11.4, 11.7, 12.0, 12.6))
    curve_fraction: tuple[float, ...] = setting((0.0, 0.05, 0.2, 0.4, 0.55, 0.7, 0.85, 1.0))
    internal_resistance_ohm: float = setting(0.08, ge=0, doc="pack resistance, to correct the sag under load")
    sample_interval_s: float = setting(0.5, gt=0, doc="a read is a new sample after this long")

    def __post_init__(self):
        if self.bus_range_v not in (16, 32):
            raise ValueError(f"bus_range_v: expected 16 or 32, got {self.bus_range_v}")
        if len(self.curve_v) != len(self.curve_fraction) or len(self.curve_v) < 2:
            raise ValueError("curve_v and curve_fraction: two or more points each, of the same count")
        if any(b <= a for a, b in zip(self.curve_v, self.curve_v[1:])):
            raise ValueError("curve_v: voltages must rise")
        if any(not 0 <= f <= 1 for f in self.curve_fraction):
            raise ValueError("curve_fraction: values in 0..1")


class Ina219Battery:
    role = "battery"

    def __init__(self, settings: Ina219Settings, ctx):
        self.settings = settings
        self.clock = ctx.clock
        self._dev = I2CDevice(self.role, settings.bus, settings.address)
        self._seq = 0
        self._last: BatterySample | None = None
        s = settings
        self.current_lsb_a = s.max_current_a / 32768.0
        self.calibration = int(0.04096 / (self.current_lsb_a * s.shunt_ohm))
        if not 1 <= self.calibration <= 0xFFFE:
            raise DeviceBadData(self.role, f"calibration {self.calibration} out of range; check shunt_ohm and max_current_a")
        self.current_lsb_a = 0.04096 / (self.calibration * s.shunt_ohm)   # the LSB the truncated CAL gives
        shunt_max_v = s.max_current_a * s.shunt_ohm
        pg = next((i for i, v in enumerate((0.04, 0.08, 0.16, 0.32)) if shunt_max_v <= v), 3)
        # BRNG, PGA, 12-bit x 16-sample averaging on both ADCs, shunt and bus continuous
        self.config = ((1 if s.bus_range_v == 32 else 0) << 13) | (pg << 11) | (0xC << 7) | (0xC << 3) | 0x7
        try:
            self._dev.write_be16(CONFIG, 0x8000)                  # reset to a known state
            self._dev.write_be16(CONFIG, self.config)
            self._dev.write_be16(CALIBRATION, self.calibration)
            if self._dev.read_be16(CALIBRATION) != self.calibration & 0xFFFE:
                raise DeviceBadData(self.role, "the calibration register did not keep its value (not an INA219?)")
        except BaseException:
            self._dev.close()
            raise

    def _measure(self) -> tuple[float, float, float]:
        bus = self._dev.read_be16(BUS)
        if bus & 0x1:
            raise DeviceBadData(self.role, "INA219 math overflow: current beyond max_current_a or the PGA range")
        bus_v = (bus >> 3) * 0.004
        shunt_v = s16(self._dev.read_be16(SHUNT)) * 10e-6
        current_a = s16(self._dev.read_be16(CURRENT)) * self.current_lsb_a
        return bus_v, shunt_v, current_a

    def fraction(self, voltage_v: float, current_a: float) -> float:
        s = self.settings
        ocv = voltage_v + max(0.0, current_a) * s.internal_resistance_ohm
        return float(np.interp(ocv, s.curve_v, s.curve_fraction))

    def read(self) -> BatterySample | None:
        now = self.clock.now_ns()
        if self._last is not None and now - self._last.t_ns < self.settings.sample_interval_s * 1e9:
            return self._last
        bus_v, shunt_v, current_a = self._measure()
        voltage_v = bus_v + shunt_v            # high side: the battery is above the shunt
        self._seq += 1
        self._last = BatterySample(now, self._seq, voltage_v, self.fraction(voltage_v, current_a), current_a)
        return self._last

    def probe(self) -> dict:
        bus_v, shunt_v, current_a = self._measure()
        return {"chip": "INA219", "address": f"0x{self.settings.address:02x}", "config": f"0x{self._dev.read_be16(CONFIG):04x}",
                "calibration": self.calibration, "voltage_v": round(bus_v + shunt_v, 3), "current_a": round(current_a, 3)}

    def close(self) -> None:
        self._dev.close()
