"""A fake I2C bus (the smbus2.SMBus API) with register-level chip models.

    bus = I2CBus(clock)
    imu = bus.attach(Mpu6050(clock))
    monkeypatch.setattr(smbus2, "SMBus", bus.smbus)     # the backends open SMBus(1) as usual
    bus.fail(0x68, count=1)                              # the next transfer NACKs (OSError 121)

A transfer to an address with no chip raises OSError(EREMOTEIO), as the kernel's i2c-dev
does when nobody acknowledges. Chips are pointer-register devices: a block read or write
starts at a register and auto-increments, each chip with its own increment rule.
"""
from __future__ import annotations

import errno
import math
import threading

import numpy as np


class I2CBus:
    def __init__(self, clock=None):
        self.clock = clock
        self.chips: dict[int, "RegisterChip"] = {}
        self._faults: dict[int | None, list] = {}
        self.transfers = 0
        self._lock = threading.Lock()

    def attach(self, chip: "RegisterChip") -> "RegisterChip":
        self.chips[chip.address] = chip
        return chip

    def detach(self, address: int) -> None:
        self.chips.pop(address, None)

    def fail(self, address: int | None = None, count: int | None = None, code: int = errno.EREMOTEIO) -> None:
        """The next `count` transfers to address (None: any address) raise OSError(code);
        count None: every transfer until clear_faults()."""
        self._faults[address] = [count, code]

    def clear_faults(self) -> None:
        self._faults.clear()

    def smbus(self, bus: int | str = 1, force: bool = False) -> "FakeSMBus":
        return FakeSMBus(self, bus)

    def _transfer(self, address: int, fn):
        with self._lock:
            self.transfers += 1
            for key in (address, None):
                fault = self._faults.get(key)
                if fault is not None:
                    count, code = fault
                    if count is not None:
                        fault[0] -= 1
                        if fault[0] <= 0:
                            del self._faults[key]
                    raise OSError(code, errno.errorcode.get(code, "I2C error"))
            chip = self.chips.get(address)
            if chip is None:
                raise OSError(errno.EREMOTEIO, "Remote I/O error")
            return fn(chip)


class FakeSMBus:
    """What smbus2.SMBus(bus) returns: the same method names and argument order."""

    def __init__(self, wires: I2CBus, bus):
        self.wires = wires
        self.bus = bus
        self.fd = 3
        self.closed = False

    def _check(self):
        if self.closed:
            raise OSError(errno.EBADF, "Bad file descriptor")

    def read_byte_data(self, i2c_addr: int, register: int, force=None) -> int:
        self._check()
        return self.wires._transfer(i2c_addr, lambda c: c.read(register, 1)[0])

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force=None) -> None:
        self._check()
        if not 0 <= value <= 255:
            raise ValueError("byte out of range")
        self.wires._transfer(i2c_addr, lambda c: c.write(register, [value]))

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force=None) -> list[int]:
        self._check()
        if length > 32:
            raise ValueError("Desired block length over 32 bytes")  # smbus2's I2C_SMBUS_BLOCK_MAX
        return self.wires._transfer(i2c_addr, lambda c: c.read(register, length))

    def write_i2c_block_data(self, i2c_addr: int, register: int, data, force=None) -> None:
        self._check()
        data = list(data)
        if len(data) > 32:
            raise ValueError("Data length cannot exceed 32 bytes")
        self.wires._transfer(i2c_addr, lambda c: c.write(register, data))

    def read_word_data(self, i2c_addr: int, register: int, force=None) -> int:
        lo, hi = self.read_i2c_block_data(i2c_addr, register, 2)   # SMBus words are little-endian
        return lo | (hi << 8)

    def write_word_data(self, i2c_addr: int, register: int, value: int, force=None) -> None:
        self.write_i2c_block_data(i2c_addr, register, [value & 0xFF, (value >> 8) & 0xFF])

    def close(self) -> None:
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RegisterChip:
    """A pointer-register chip: 8-bit register file, auto-increment on block transfers."""

    address = 0x00
    size = 256

    def __init__(self, address: int | None = None):
        if address is not None:
            self.address = address
        self.regs = bytearray(self.size)
        self.writes: list[tuple[int, int]] = []   # (register, value) in order, for tests
        self.reset()

    def reset(self) -> None:
        self.regs[:] = bytes(self.size)

    def next_reg(self, reg: int) -> int:
        return (reg + 1) % self.size

    def read(self, reg: int, n: int) -> list[int]:
        out = []
        for _ in range(n):
            out.append(self.read_reg(reg))
            reg = self.next_reg(reg)
        return out

    def write(self, reg: int, data: list[int]) -> None:
        for value in data:
            self.writes.append((reg, value))
            self.write_reg(reg, value)
            reg = self.next_reg(reg)

    def read_reg(self, reg: int) -> int:
        return self.regs[reg]

    def write_reg(self, reg: int, value: int) -> None:
        self.regs[reg] = value


def _now_s(clock) -> float:
    return clock.now_ns() / 1e9 if clock is not None else 0.0


# ------------------------------------------------------------------ MPU-6050

class Mpu6050(RegisterChip):
    """InvenSense MPU-6050 (register map rev 4.2). Wakes from reset asleep (PWR_MGMT_1 0x40):
    asleep, the output registers do not update. Gyro and accelerometer outputs follow the
    true rates plus bias and seeded noise, scaled by FS_SEL/AFS_SEL, low-passed by the DLPF
    bandwidth (CONFIG), saturated to int16, big-endian."""

    address = 0x68
    size = 128
    GYRO_LSB = (131.0, 65.5, 32.8, 16.4)          # LSB per deg/s for FS_SEL 0..3
    ACCEL_LSB = (16384.0, 8192.0, 4096.0, 2048.0)  # LSB per g for AFS_SEL 0..3
    DLPF_BW_HZ = (256.0, 188.0, 98.0, 42.0, 20.0, 10.0, 5.0, 256.0)

    def __init__(self, clock=None, address: int | None = None, seed: int = 0, who_am_i: int = 0x68):
        self.clock = clock
        self.who_am_i = who_am_i
        self.rate_dps = np.zeros(3)                # true angular rate, chip axes
        self.bias_dps = np.array([1.5, -0.8, 2.0])  # a typical zero-rate offset
        self.noise_dps = 0.05
        self.accel_g = np.array([0.0, 0.0, 1.0])
        self.temp_c = 30.0
        self._rng = np.random.default_rng(seed)
        self._filtered: np.ndarray | None = None
        self._t_s = _now_s(clock)
        self._latched = bytes(14)
        super().__init__(address)

    def reset(self) -> None:
        super().reset()
        self.regs[0x6B] = 0x40          # PWR_MGMT_1: SLEEP
        self.regs[0x75] = self.who_am_i
        self._filtered = None

    def asleep(self) -> bool:
        return bool(self.regs[0x6B] & 0x40)

    def _sample(self) -> bytes:
        if self.asleep():
            return self._latched
        now = _now_s(self.clock)
        raw = np.concatenate([self.accel_g, self.rate_dps + self.bias_dps
                              + self._rng.normal(0.0, self.noise_dps, 3)])
        bw = self.DLPF_BW_HZ[self.regs[0x1A] & 0x07]
        if self._filtered is None:
            self._filtered = raw
        else:  # first-order low pass at the DLPF bandwidth, over the time since the last read
            alpha = 1.0 - math.exp(-2 * math.pi * bw * max(0.0, now - self._t_s))
            self._filtered = self._filtered + alpha * (raw - self._filtered)
        self._t_s = now
        a_lsb = self.ACCEL_LSB[(self.regs[0x1C] >> 3) & 3]
        g_lsb = self.GYRO_LSB[(self.regs[0x1B] >> 3) & 3]
        vals = [self._filtered[i] * a_lsb for i in range(3)]
        vals.append((self.temp_c - 36.53) * 340.0)
        vals += [self._filtered[3 + i] * g_lsb for i in range(3)]
        out = bytearray()
        for v in vals:
            out += int(max(-32768, min(32767, round(v)))).to_bytes(2, "big", signed=True)
        self._latched = bytes(out)
        return self._latched

    def read(self, reg: int, n: int) -> list[int]:
        # one burst sees one sample: the chip latches its output registers per read
        snapshot = self._sample() if any(0x3B <= r <= 0x48 for r in range(reg, reg + n)) else None
        out = []
        for i in range(n):
            r = (reg + i) % self.size
            out.append(snapshot[r - 0x3B] if snapshot is not None and 0x3B <= r <= 0x48 else self.regs[r])
        return out

    def write_reg(self, reg: int, value: int) -> None:
        if reg == 0x75:
            return                      # read-only
        if reg == 0x6B and value & 0x80:
            self.reset()                # DEVICE_RESET; the bit clears itself
            return
        self.regs[reg] = value


# ------------------------------------------------------------------ DRV2605L

class Drv2605l(RegisterChip):
    """TI DRV2605L haptic driver. Leaves reset in standby (MODE 0x40). In RTP mode (MODE=5,
    out of standby) the motor drive follows RTP_INPUT (0x02, signed or unsigned per CONTROL3
    bit 3). In internal-trigger mode (0) writing GO=1 plays WAV_FRM_SEQ1..8 (0x04-0x0B:
    effect ids, bit 7 = wait of (n & 0x7F) * 10 ms, 0 ends the sequence); GO reads 1 while
    playing and clears itself at the end. `drive` records (t_s, level 0..1) as the motor saw it."""

    address = 0x5A
    # Strength of every library effect 1..123, from the percentages in the DRV2605L datasheet's
    # "Waveform Library Effects List" (section 11.2; e.g. 1 Strong Click 100%, 2 Strong Click
    # 60%, 48 Buzz 2 80%, 119 Smooth Hum 1 50%); a ramp at its peak.
    EFFECT_LEVEL = dict(enumerate((
        1.0, .6, .3, 1.0, .6, .3, 1.0, .6, .3, 1.0, .6, 1.0, .6, 1.0, 1.0, 1.0,   # 1-16 clicks, bumps, alerts
        1.0, .8, .6, .3, 1.0, .8, .6, 1.0, .8, .6,                                 # 17-26 clicks, ticks
        1.0, .8, .6, .3, 1.0, .8, .6, 1.0, .8, .6,                                 # 27-36 short doubles
        1.0, .8, .6, .3, 1.0, .8, .6, 1.0, .8, .6,                                 # 37-46 long doubles
        1.0, .8, .6, .4, .2, 1.0, .6, 1.0, .6, 1.0, .6,                            # 47-57 buzz, pulsing
        1.0, .8, .6, .4, .2, .1, 1.0, .8, .6, .4, .2, .1,                          # 58-69 transition click, hum
        *(1.0,) * 24, *(0.5,) * 24,                                                # ramps: 70-93 100%, 94-117 50%
        1.0, .5, .4, .3, .2, .1), start=1))                                        # 118 long buzz, 119-123 smooth hum
    # Lengths: 15 and 16 are 750 and 1000 ms by name; the list gives no others, so these are
    # estimates, and 118 ("long buzz for programmatic stopping") buzzes until GO is cleared.
    EFFECT_S = {1: 0.06, 4: 0.04, 10: 0.25, 12: 0.4, 14: 0.2, 15: 0.75, 16: 1.0, 24: 0.03,
                47: 0.3, 48: 0.3, 49: 0.3, 50: 0.3, 51: 0.3, 118: 10.0}

    def __init__(self, clock=None, address: int | None = None, device_id: int = 7):
        self.clock = clock
        self.device_id = device_id
        self.drive: list[tuple[float, float]] = []
        self.played: list[list[int]] = []
        self._seq_end_s = 0.0
        self._seq_timeline: list[tuple[float, float]] = []
        super().__init__(address)

    def reset(self) -> None:
        super().reset()
        self.regs[0x00] = (self.device_id << 5)
        self.regs[0x01] = 0x40                      # standby
        self.regs[0x16] = 0x3E
        self.regs[0x17] = 0x8C
        self.regs[0x1A] = 0x36                      # ERM
        self.regs[0x1D] = 0xA0
        self._seq_end_s = 0.0
        self._level(0.0)

    def standby(self) -> bool:
        return bool(self.regs[0x01] & 0x40)

    def mode(self) -> int:
        return self.regs[0x01] & 0x07

    def _level(self, level: float) -> None:
        if not self.drive or self.drive[-1][1] != level:
            self.drive.append((_now_s(self.clock), level))

    def _rtp_level(self) -> float:
        v = self.regs[0x02]
        if self.regs[0x1D] & 0x08:                 # unsigned RTP data
            return v / 255.0
        signed = v - 256 if v & 0x80 else v
        return max(0.0, signed / 127.0)            # ERM: negative drive is braking, no vibration

    def level_now(self) -> float:
        """The motor drive level at the emulator clock's now."""
        if self.standby():
            return 0.0
        if self.mode() == 5:
            return self._rtp_level()
        now = _now_s(self.clock)
        if now < self._seq_end_s:
            level = 0.0
            for start, lvl in self._seq_timeline:
                if start <= now:
                    level = lvl
            return level
        return 0.0

    def read_reg(self, reg: int) -> int:
        if reg == 0x0C:
            return 1 if _now_s(self.clock) < self._seq_end_s and not self.standby() else 0
        return self.regs[reg]

    def write_reg(self, reg: int, value: int) -> None:
        if reg == 0x00:
            return                                  # STATUS is read-only
        if reg == 0x01 and value & 0x80:
            self.reset()
            return
        self.regs[reg] = value
        if reg == 0x0C and value & 1 and not self.standby() and self.mode() == 0:
            self._go()
        elif reg == 0x0C and not value & 1:       # clearing GO cancels the sequence (TI E2E thread 800585)
            self._seq_end_s = min(self._seq_end_s, _now_s(self.clock))
        self._level(self.level_now())

    def _go(self) -> None:
        t = _now_s(self.clock)
        timeline, ids = [], []
        for reg in range(0x04, 0x0C):
            v = self.regs[reg]
            if v == 0:
                break
            if v & 0x80:
                timeline.append((t, 0.0))
                t += (v & 0x7F) * 0.01
            else:
                ids.append(v)
                timeline.append((t, self.EFFECT_LEVEL.get(v, 1.0)))
                t += self.EFFECT_S.get(v, 0.1)
        self.played.append(ids)
        self._seq_timeline = timeline
        self._seq_end_s = t


# ------------------------------------------------------------------ MCP23017

class Mcp23017(RegisterChip):
    """Microchip MCP23017 16-bit I/O expander, IOCON.BANK=0 register map. Pins reset as inputs
    (IODIR 0xFF) without pull-ups; an open (floating) input without its pull-up reads as
    `floating_level`. GPIO reads give the pin levels XOR IPOL; sequential access toggles
    between the A/B pair and the next register (SEQOP=0)."""

    address = 0x20
    size = 0x16

    def __init__(self, address: int | None = None, floating_level: int = 0):
        self.floating_level = floating_level
        # external drive per pin: None open circuit, 0 pulled to ground (a closed switch to GND), 1 driven high
        self.external: list[int | None] = [None] * 16
        super().__init__(address)

    def reset(self) -> None:
        super().reset()
        self.regs[0x00] = 0xFF
        self.regs[0x01] = 0xFF

    def set_pin(self, pin: int, level: int | None) -> None:
        self.external[pin] = level

    def pin_level(self, pin: int) -> int:
        port, bit = divmod(pin, 8)
        if not self.regs[0x00 + port] & (1 << bit):          # an output drives its latch
            return (self.regs[0x14 + port] >> bit) & 1
        ext = self.external[pin]
        if ext is not None:
            return ext
        return 1 if self.regs[0x0C + port] & (1 << bit) else self.floating_level

    def next_reg(self, reg: int) -> int:
        if self.regs[0x0A] & 0x20:       # SEQOP=1: the pointer stays
            return reg
        return (reg + 1) % self.size

    def read_reg(self, reg: int) -> int:
        if reg in (0x12, 0x13):
            port = reg - 0x12
            levels = sum(self.pin_level(port * 8 + b) << b for b in range(8))
            return levels ^ self.regs[0x02 + port]
        return self.regs[reg]

    def write_reg(self, reg: int, value: int) -> None:
        if reg in (0x12, 0x13):
            self.regs[reg + 2] = value    # writing GPIO writes the output latch
        elif reg in (0x0A, 0x0B):
            self.regs[0x0A] = self.regs[0x0B] = value   # one IOCON, two addresses
        elif reg in (0x0E, 0x0F, 0x10, 0x11):
            return                         # INTF/INTCAP are read-only
        else:
            self.regs[reg] = value


# ------------------------------------------------------------------ INA219

class Ina219(RegisterChip):
    """TI INA219 current/power monitor: six big-endian 16-bit registers behind a pointer.
    Shunt voltage (10 uV LSB, clipped by the PGA range), bus voltage (bits 15..3, 4 mV LSB,
    CNVR bit 1 set per conversion and cleared by reading POWER, OVF bit 0), current = shunt
    * CAL / 4096, power = current * bus / 5000. CAL = 0 leaves current and power at 0."""

    address = 0x40

    def __init__(self, address: int | None = None, shunt_ohm: float = 0.1):
        self.shunt_ohm = shunt_ohm
        self.bus_v = 12.0             # VIN- to GND
        self.current_a = 0.5          # through the shunt, positive into the load
        self.words = [0] * 6
        self._pointer = 0
        self._cnvr = False
        super().__init__(address)

    def reset(self) -> None:
        self.words = [0x399F, 0, 0, 0, 0, 0]
        self._cnvr = False

    def _convert(self) -> None:
        cfg = self.words[0]
        if (cfg & 0x7) == 0:          # power-down
            return
        pga_v = (0.04, 0.08, 0.16, 0.32)[(cfg >> 11) & 3]
        shunt_v = self.current_a * self.shunt_ohm
        ovf = abs(shunt_v) > pga_v
        shunt_raw = int(round(max(-pga_v, min(pga_v, shunt_v)) / 10e-6))
        bus_range = 32.0 if cfg & 0x2000 else 16.0
        bus_v = max(0.0, min(bus_range, self.bus_v))
        bus_raw = int(round(bus_v / 0.004)) & 0x1FFF
        cal = self.words[5] & 0xFFFE     # bit 0 is not used
        current_raw = int(shunt_raw * cal / 4096) if cal else 0
        if not -32768 <= current_raw <= 32767:
            ovf, current_raw = True, max(-32768, min(32767, current_raw))
        power_raw = int(abs(current_raw) * bus_raw / 5000) if cal else 0
        self._cnvr = True
        self.words[1] = shunt_raw & 0xFFFF
        self.words[2] = (bus_raw << 3) | 0x2 | (1 if ovf else 0)
        self.words[3] = min(0xFFFF, power_raw)
        self.words[4] = current_raw & 0xFFFF

    def read(self, reg: int, n: int) -> list[int]:
        # a read reads the register the pointer names; block reads past 2 bytes repeat it
        reg = reg % 8
        if reg > 5:
            return [0xFF] * n
        self._convert()
        word = self.words[reg]
        if reg == 2 and not self._cnvr:
            word &= ~0x2
        if reg == 3:
            self._cnvr = False
        out = []
        for i in range(n):
            out.append((word >> 8) & 0xFF if i % 2 == 0 else word & 0xFF)
        return out

    def write(self, reg: int, data: list[int]) -> None:
        reg = reg % 8
        self.writes.append((reg, data[0] if data else -1))
        if len(data) < 2 or reg not in (0, 5):
            return                       # a pointer-only write, or a read-only register
        word = (data[0] << 8) | data[1]
        if reg == 0 and word & 0x8000:
            self.reset()
            return
        self.words[reg] = word
