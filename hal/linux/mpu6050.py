"""Gyro: InvenSense MPU-6050 over I2C (smbus2)."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal

from hal.errors import DeviceBadData
from hal.interfaces import GyroSample
from hal.linux._common import I2CDevice, s16
from hal.schema import setting
from hal.settings import GyroSettings

log = logging.getLogger("hal.linux.mpu6050")

WHO_AM_I, PWR_MGMT_1, SMPLRT_DIV, CONFIG, GYRO_CONFIG, ACCEL_CONFIG, ACCEL_XOUT_H = 0x75, 0x6B, 0x19, 0x1A, 0x1B, 0x1C, 0x3B
GYRO_RANGES_DPS = {250: (0, 131.0), 500: (1, 65.5), 1000: (2, 32.8), 2000: (3, 16.4)}
DLPF_HZ = {256: 0, 188: 1, 98: 2, 42: 3, 20: 4, 10: 5, 5: 6}
G_MPS2 = 9.80665


@dataclass(frozen=True)
class Mpu6050Settings(GyroSettings):
    bus: int = setting(1, ge=0, doc="I2C bus number (/dev/i2c-N)")
    address: int = setting(0x68, ge=0x68, le=0x69, doc="0x68 with AD0 low, 0x69 with AD0 high")
    range_dps: Literal[250, 500, 1000, 2000] = setting(500, doc="gyro full scale; 500 covers a spinning robot")
    dlpf_hz: Literal[256, 188, 98, 42, 20, 10, 5] = setting(42, doc="digital low-pass bandwidth (CONFIG)")
    sample_rate_hz: float = setting(200.0, gt=3.9, le=1000, doc="internal sample rate (SMPLRT_DIV)")
    # robot axis = sign * chip axis, e.g. ("+x", "-y", "-z") for a chip mounted upside down
    axes: tuple[str, str, str] = setting(("+x", "+y", "+z"), doc="chip axis for robot x, y, z")
    calibration_samples: int = setting(100, ge=10, le=5000, doc="samples averaged for the bias at start")
    calibration_interval_s: float = setting(0.005, gt=0, le=0.1)
    standstill_max_dps: float = setting(0.5, gt=0, doc="spread allowed during calibration (the robot must stand still)")

    def __post_init__(self):
        for a in self.axes:
            if len(a) != 2 or a[0] not in "+-" or a[1] not in "xyz":
                raise ValueError(f"axes: expected entries like '+x' or '-z', got {a!r}")
        if sorted(a[1] for a in self.axes) != ["x", "y", "z"]:
            raise ValueError(f"axes: each chip axis once, got {self.axes!r}")


class Mpu6050Gyro:
    role = "gyro"

    def __init__(self, settings: Mpu6050Settings, ctx):
        self.settings = settings
        self.clock = ctx.clock
        self._dev = I2CDevice(self.role, settings.bus, settings.address)
        self._seq = 0
        self._map = [("xyz".index(a[1]), -1.0 if a[0] == "-" else 1.0) for a in settings.axes]
        self.bias_dps = (0.0, 0.0, 0.0)
        try:
            self.identity = self._setup()
            self.bias_dps = self._calibrate()
        except BaseException:
            self._dev.close()
            raise

    def _setup(self) -> int:
        s, dev = self.settings, self._dev
        who = dev.read_u8(WHO_AM_I)
        if who != 0x68:
            # 0x70/0x71/0x73 are MPU-6500/9250/9255: different register semantics
            raise DeviceBadData(self.role, f"WHO_AM_I 0x{who:02x} at 0x{s.address:02x}, expected 0x68 (MPU-6050)")
        dev.write_u8(PWR_MGMT_1, 0x01)          # wake (clear SLEEP), clock from the X gyro PLL
        if dev.read_u8(PWR_MGMT_1) & 0x40:
            raise DeviceBadData(self.role, "the chip stays asleep after PWR_MGMT_1 = 0x01")
        fs_sel, self._lsb_per_dps = GYRO_RANGES_DPS[s.range_dps]
        dlpf = DLPF_HZ[s.dlpf_hz]
        base_hz = 8000.0 if dlpf == 0 else 1000.0
        dev.write_u8(CONFIG, dlpf)
        dev.write_u8(SMPLRT_DIV, max(0, min(255, round(base_hz / s.sample_rate_hz) - 1)))
        dev.write_u8(GYRO_CONFIG, fs_sel << 3)
        dev.write_u8(ACCEL_CONFIG, 0)           # +-2 g: the robot only tilts
        if dev.read_u8(GYRO_CONFIG) != fs_sel << 3:
            raise DeviceBadData(self.role, "GYRO_CONFIG did not keep the written range")
        return who

    def _raw(self) -> tuple[list[float], list[float]]:
        b = self._dev.read_block(ACCEL_XOUT_H, 14)      # one burst: accel, temp, gyro of one sample
        words = [s16((b[i] << 8) | b[i + 1]) for i in range(0, 14, 2)]
        accel_g = [w / 16384.0 for w in words[0:3]]
        gyro_dps = [w / self._lsb_per_dps for w in words[4:7]]
        return accel_g, gyro_dps

    def _calibrate(self) -> tuple[float, float, float]:
        """Zero-rate bias, averaged while the robot stands still (it must, at start)."""
        s = self.settings
        sums, lo, hi = [0.0] * 3, [math.inf] * 3, [-math.inf] * 3
        t = self.clock.now_ns()
        for _ in range(s.calibration_samples):
            _, g = self._raw()
            for i in range(3):
                sums[i] += g[i]
                lo[i], hi[i] = min(lo[i], g[i]), max(hi[i], g[i])
            t += int(s.calibration_interval_s * 1e9)
            self.clock.sleep_until_ns(t)
        spread = max(hi[i] - lo[i] for i in range(3))
        if spread > s.standstill_max_dps:
            raise DeviceBadData(self.role, f"moved during bias calibration (spread {spread:.2f} deg/s > "
                                           f"{s.standstill_max_dps} deg/s); keep the robot still at start")
        bias = tuple(x / s.calibration_samples for x in sums)
        log.info("gyro bias %.3f %.3f %.3f deg/s", *bias)
        return bias

    def read(self) -> GyroSample | None:
        accel_g, gyro_dps = self._raw()
        t_ns = self.clock.now_ns()
        chip_rps = [math.radians(gyro_dps[i] - self.bias_dps[i]) for i in range(3)]
        rates = tuple(sign * chip_rps[i] for i, sign in self._map)
        accel = tuple(sign * accel_g[i] * G_MPS2 for i, sign in self._map)
        self._seq += 1
        return GyroSample(t_ns, self._seq, rates[2], rates, accel)

    def probe(self) -> dict:
        return {"chip": "MPU-6050", "who_am_i": f"0x{self.identity:02x}", "bus": self.settings.bus,
                "address": f"0x{self.settings.address:02x}", "bias_dps": [round(b, 3) for b in self.bias_dps]}

    def close(self) -> None:
        try:
            self._dev.write_u8(PWR_MGMT_1, 0x40)    # sleep: the chip draws 5 uA instead of 3.9 mA
        finally:
            self._dev.close()
