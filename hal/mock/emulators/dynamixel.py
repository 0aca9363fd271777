"""ROBOTIS Dynamixel X-series servos (XL430-W250 / XM430) speaking protocol 2.0 on a
pseudo-terminal, for the real dynamixel_sdk PortHandler to open by its path.

    bus = DynamixelEmulator([EmulatedServo(1), EmulatedServo(2)])
    PortHandler(bus.port)           # /dev/pts/N

Wire format (e-manual, protocol 2.0): FF FF FD 00 ID LEN_L LEN_H INST PARAMS CRC_L CRC_H,
LEN = params + 3, CRC-16 (poly 0x8005, init 0) over everything before it, byte stuffing
FF FF FD -> FF FF FD FD inside INST..PARAMS. Instructions: PING, READ, WRITE, SYNC READ,
SYNC WRITE, REBOOT. Status packets (INST 0x55) carry an error byte: bit 7 ALERT while the
Hardware Error Status (70) is non-zero, bits 0..6 the instruction error (2 instruction,
3 CRC, 4 data range, 5 data length, 6 data limit, 7 access). Broadcast instructions are
not answered except SYNC READ, answered by each listed servo in list order.

The servo model: the XL430 control table (EEPROM 0..63 writable only with torque off,
RAM 64..146), velocity mode (Operating Mode 11 = 1) where Present Velocity (128) follows
Goal Velocity (104, 0.229 rpm units, refused beyond Velocity Limit 44) with a first-order
lag and Present Position (132) integrates it (4096 ticks per rev, int32 wrap), a hardware
error that shuts the torque off when its bit is in Shutdown (63), and the Bus Watchdog (98,
20 ms units) that stops the motor when the bus goes quiet.
"""
from __future__ import annotations

import os
import select
import threading
import time
import tty

from hal.mock.emulators._pty import close_pty

TICKS_PER_REV = 4096
RPM_PER_UNIT = 0.229


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    crc = 0
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    out = bytearray()
    for b in body:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1
        i += 1
    return bytes(out)


def packet(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """A protocol 2.0 packet with stuffing and CRC (instruction or status)."""
    body = stuff(bytes([inst]) + bytes(params))
    head = bytes([0xFF, 0xFF, 0xFD, 0x00, dxl_id, (len(body) + 2) & 0xFF, (len(body) + 2) >> 8])
    data = head + body
    crc = crc16(data)
    return data + bytes([crc & 0xFF, crc >> 8])


def status_packet(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    return packet(dxl_id, 0x55, bytes([error]) + bytes(params))


# Control table: address -> (size, default, EEPROM?)
CONTROL_TABLE = {
    0: (2, 1060), 6: (1, 46), 7: (1, 1), 8: (1, 1), 9: (1, 250), 10: (1, 0), 11: (1, 3), 12: (1, 255),
    13: (1, 2), 20: (4, 0), 24: (4, 10), 31: (1, 72), 32: (2, 140), 34: (2, 60), 36: (2, 885),
    44: (4, 265), 48: (4, 4095), 52: (4, 0), 63: (1, 0x34),
    64: (1, 0), 65: (1, 0), 68: (1, 2), 69: (1, 0), 70: (1, 0), 76: (2, 1000), 78: (2, 100),
    98: (1, 0), 100: (2, 0), 104: (4, 0), 108: (4, 0), 112: (4, 0), 116: (4, 0), 120: (2, 0),
    122: (1, 0), 123: (1, 0), 124: (2, 0), 126: (2, 0), 128: (4, 0), 132: (4, 0), 136: (4, 0),
    140: (4, 0), 144: (2, 120), 146: (1, 35),
}
TABLE_SIZE = 147
EEPROM_END = 64
HW_ERROR_BITS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock", 5: "overload"}


def _s32(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v & 0x80000000 else v


class EmulatedServo:
    def __init__(self, dxl_id: int, model_number: int = 1060, position_ticks: int = 0,
                 position_modulus: int | None = None, tau_s: float = 0.02):
        self.model_number = model_number
        self.position_modulus = position_modulus   # None: int32 multi-turn; 4096: a one-turn counter
        self.tau_s = tau_s
        self.online = True
        self.table = bytearray(TABLE_SIZE)
        for addr, (size, default) in CONTROL_TABLE.items():
            self._put(addr, size, default)
        self._put(0, 2, model_number)
        self._put(7, 1, dxl_id)
        self._pos = float(position_ticks)
        self._vel = 0.0
        self._t = time.monotonic()
        self._last_rx = self._t
        self._sync_pos()

    @property
    def id(self) -> int:
        return self.table[7]

    def _put(self, addr: int, size: int, value: int) -> None:
        self.table[addr:addr + size] = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")

    def get(self, addr: int, size: int, signed: bool = False) -> int:
        return int.from_bytes(self.table[addr:addr + size], "little", signed=signed)

    @property
    def torque(self) -> bool:
        return bool(self.table[64])

    def set_hardware_error(self, bit: int) -> None:
        """Raise a hardware error bit (70); a bit in Shutdown (63) turns the torque off."""
        self.table[70] |= 1 << bit
        if self.table[63] & (1 << bit):
            self.table[64] = 0

    def _sync_pos(self) -> None:
        ticks = int(round(self._pos))
        if self.position_modulus:
            ticks %= self.position_modulus
        self._put(132, 4, ticks)
        self._put(128, 4, int(round(self._vel)))
        self.table[122] = 1 if abs(self._vel) > self.get(24, 4) else 0

    def update(self, now: float) -> None:
        dt = max(0.0, now - self._t)
        self._t = now
        wd = self.table[98]
        if 0 < wd < 0x80 and now - self._last_rx > wd * 0.020 and self.torque:
            self.table[98] = 0xFF                 # -1: Bus Watchdog Error
            self._put(104, 4, 0)
        target = 0.0
        if self.torque and self.table[11] == 1 and self.table[70] == 0:
            target = float(self.get(104, 4, signed=True))
        alpha = 1.0 if self.tau_s <= 0 else 1.0 - pow(2.718281828, -dt / self.tau_s)
        prev = self._vel
        self._vel += (target - self._vel) * alpha
        ticks_per_s_per_unit = RPM_PER_UNIT * TICKS_PER_REV / 60.0
        self._pos += 0.5 * (prev + self._vel) * ticks_per_s_per_unit * dt
        if not self.position_modulus and not -(1 << 31) <= self._pos < (1 << 31):
            self._pos = float(_s32(int(self._pos)))          # int32 roll-over
        self._sync_pos()

    def heard(self, now: float) -> None:
        self._last_rx = now

    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        if addr + length > TABLE_SIZE or length == 0:
            return 7, b""                                     # access error
        return 0, bytes(self.table[addr:addr + length])

    def write(self, addr: int, data: bytes) -> int:
        """The instruction error number for a write of data at addr (0 = done)."""
        n = len(data)
        if addr + n > TABLE_SIZE or n == 0:
            return 7
        if addr < EEPROM_END and self.torque:
            return 7                                          # EEPROM is locked while torque is on
        if addr <= 104 < addr + n:
            if self.table[98] == 0xFF:
                return 4                                      # goals refused until the watchdog is cleared
            if addr == 104 and n == 4:
                goal = int.from_bytes(data, "little", signed=True)
                if abs(goal) > self.get(44, 4):
                    return 6                                  # beyond Velocity Limit: data limit error
        if addr <= 0 < addr + n or addr <= 70 < addr + n or addr <= 128 < addr + n:
            return 7                                          # read-only items
        self.table[addr:addr + n] = data
        return 0

    def reboot(self) -> None:
        keep = bytes(self.table[:EEPROM_END])
        self.__init__(self.id, self.model_number, int(self._pos), self.position_modulus, self.tau_s)
        self.table[:EEPROM_END] = keep

    def error_byte(self, errnum: int) -> int:
        return (0x80 if self.table[70] else 0) | errnum


class DynamixelEmulator:
    """The servos on one RS-485/TTL bus behind a pty. `port` is the path to open."""

    def __init__(self, servos: list[EmulatedServo], honour_return_delay: bool = True):
        self.servos = {s.id: s for s in servos}
        self.honour_return_delay = honour_return_delay
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self.instructions: list[tuple[int, int]] = []     # (id, instruction) heard, bounded below
        self.crc_errors = 0
        self.corrupt_next = 0      # flip a CRC byte in the next N status packets
        self.drop_next = 0         # answer none of the next N addressed instructions (a missed status)
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dxl-emulator", daemon=True)
        self._thread.start()

    # -------------------------------------------------------- the wire
    def _send(self, data: bytes) -> None:
        if self.corrupt_next > 0:
            self.corrupt_next -= 1
            data = data[:-1] + bytes([data[-1] ^ 0x5A])
        os.write(self._master, data)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.005)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            with self._lock:
                for s in self.servos.values():
                    s.update(now)
            if not ready:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:
                return
            self._buf += chunk
            self._parse(now)

    def _parse(self, now: float) -> None:
        while True:
            start = self._buf.find(b"\xff\xff\xfd\x00")
            if start < 0:
                del self._buf[:-3]
                return
            del self._buf[:start]
            if len(self._buf) < 7:
                return
            length = self._buf[5] | (self._buf[6] << 8)
            if length < 3 or length > 1024:
                del self._buf[:1]
                continue
            if len(self._buf) < 7 + length:
                return
            pkt = bytes(self._buf[:7 + length])
            del self._buf[:7 + length]
            dxl_id = pkt[4]
            crc_ok = crc16(pkt[:-2]) == (pkt[-2] | (pkt[-1] << 8))
            body = unstuff(pkt[7:-2])
            with self._lock:
                self._handle(dxl_id, body, crc_ok, now)

    def _reply(self, servo: EmulatedServo, errnum: int, params: bytes = b"") -> None:
        if self.honour_return_delay:
            time.sleep(servo.table[9] * 2e-6)     # Return Delay Time, 2 us units
        self._send(status_packet(servo.id, servo.error_byte(errnum), params))

    def _handle(self, dxl_id: int, body: bytes, crc_ok: bool, now: float) -> None:
        if not body:
            return
        inst, params = body[0], body[1:]
        if len(self.instructions) > 10_000:
            del self.instructions[:5_000]
        self.instructions.append((dxl_id, inst))
        if dxl_id == 0xFE:
            for s in self.servos.values():
                if s.online:
                    s.heard(now)
            if not crc_ok:
                self.crc_errors += 1
                return
            self._broadcast(inst, params)
            return
        servo = self.servos.get(dxl_id)
        if servo is None or not servo.online:
            return                                     # nobody answers
        if self.drop_next > 0:
            self.drop_next -= 1
            return
        servo.heard(now)
        if not crc_ok:
            self.crc_errors += 1
            self._reply(servo, 3)
            return
        if inst == 0x01:
            self._reply(servo, 0, servo.get(0, 2).to_bytes(2, "little") + bytes([servo.table[6]]))
        elif inst == 0x02:
            if len(params) != 4:
                self._reply(servo, 5)
                return
            addr, n = params[0] | params[1] << 8, params[2] | params[3] << 8
            err, data = servo.read(addr, n)
            self._reply(servo, err, data)
        elif inst == 0x03:
            if len(params) < 3:
                self._reply(servo, 5)
                return
            err = servo.write(params[0] | params[1] << 8, params[2:])
            if err == 0:
                servo.update(now)
            self._reply(servo, err)
        elif inst == 0x08:
            servo.reboot()
            self._reply(servo, 0)
        else:
            self._reply(servo, 2)                      # instruction error

    def _broadcast(self, inst: int, params: bytes) -> None:
        if len(params) < 4:
            return
        addr, n = params[0] | params[1] << 8, params[2] | params[3] << 8
        if inst == 0x82:                               # SYNC READ: ids follow
            for dxl_id in params[4:]:
                s = self.servos.get(dxl_id)
                if s is None or not s.online:
                    return                            # the chain stops at a missing servo
                err, data = s.read(addr, n)
                self._reply(s, err, data)
        elif inst == 0x83:                             # SYNC WRITE: (id, data[n]) records
            rec = params[4:]
            if n == 0 or len(rec) % (n + 1):
                return
            for i in range(0, len(rec), n + 1):
                s = self.servos.get(rec[i])
                if s is not None and s.online:
                    s.write(addr, rec[i + 1:i + 1 + n])

    def close(self) -> None:
        close_pty(self._stop, self._thread, (self._master, self._slave))

    def unplug(self) -> None:
        """The adapter goes away: the pty hangs up, the port errors out."""
        self.close()


class InMemoryPort:
    """A dynamixel_sdk PortHandler stand-in over byte buffers (for fuzzing the SDK's status
    parser through the backend's error mapping without a wire). `reply` is what the bus will
    answer to the next transmission; the timeout triggers as soon as the bytes are used up."""

    def __init__(self, reply: bytes = b""):
        self.is_open = True
        self.is_using = False
        self.baudrate = 1_000_000
        self.port_name = "mem"
        self.reply = bytearray(reply)
        self.sent = bytearray()
        self._timeout_armed = False

    def openPort(self):
        return True

    def closePort(self):
        self.is_open = False

    def clearPort(self):
        pass

    def setBaudRate(self, baud):
        self.baudrate = baud
        return True

    def getBaudRate(self):
        return self.baudrate

    def getBytesAvailable(self):
        return len(self.reply)

    def readPort(self, length):
        out = bytes(self.reply[:length])
        del self.reply[:length]
        return out

    def writePort(self, packet):
        self.sent += bytes(packet)
        return len(packet)

    def setPacketTimeout(self, packet_length):
        self._timeout_armed = True

    def setPacketTimeoutMillis(self, msec):
        self._timeout_armed = True

    def isPacketTimeout(self):
        return not self.reply
