"""Drive: two ROBOTIS X-series servos (XL430-W250, XM430) as wheels, protocol 2.0 through
dynamixel_sdk (a U2D2 or any half-duplex TTL/RS-485 adapter).

A bus thread owns the port: every 1/bus_rate_hz it writes both goal velocities in one
GroupSyncWrite and reads both present velocities and positions in one GroupSyncRead, and
every status_interval_s it reads each servo's Hardware Error Status. The loop's calls only
exchange values with that thread, so no call waits on the bus (a U2D2 with the FTDI default
16 ms latency timer would otherwise cost the loop a frame; set it to 1 ms with udev anyway).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

from hal.errors import DeviceBadData, DeviceDisconnected, DeviceError, DeviceTimeout
from hal.interfaces import EncoderSample
from hal.backoff import Backoff
from hal.linux._common import Newest
from hal.schema import setting
from hal.settings import DriveSettings

log = logging.getLogger("hal.linux.dynamixel")

# X-series (XL430/XM430) control table, protocol 2.0 (e-manual)
ADDR_MODEL_NUMBER, ADDR_FIRMWARE, ADDR_OPERATING_MODE, ADDR_VELOCITY_LIMIT = 0, 6, 11, 44
ADDR_TORQUE_ENABLE, ADDR_HARDWARE_ERROR, ADDR_BUS_WATCHDOG = 64, 70, 98
ADDR_GOAL_VELOCITY, ADDR_PRESENT_VELOCITY, ADDR_PRESENT_POSITION = 104, 128, 132
ADDR_INPUT_VOLTAGE, ADDR_TEMPERATURE = 144, 146
VELOCITY_MODE = 1
SETUP_ATTEMPTS = 3          # tries of each set-up transaction before the open fails
RPM_PER_UNIT = 0.229
TICKS_PER_REV = 4096
RAD_PER_TICK = 2 * math.pi / TICKS_PER_REV
RPS_PER_UNIT = RPM_PER_UNIT * 2 * math.pi / 60
MODELS = {1060: "XL430-W250", 1090: "2XL430-W250", 1160: "2XC430-W250", 1070: "XC430-W150",
          1080: "XC430-W240", 1030: "XM430-W210", 1020: "XM430-W350", 1120: "XM540-W150", 1130: "XM540-W270"}
HW_ERRORS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock", 5: "overload"}
INSTRUCTION_ERRORS = {1: "result fail", 2: "instruction error", 3: "CRC error", 4: "data range error",
                      5: "data length error", 6: "data limit error", 7: "access error"}


@dataclass(frozen=True)
class DynamixelDriveSettings(DriveSettings):
    port: str = setting("/dev/ttyUSB0", doc="serial device of the U2D2 (a udev symlink is better)")
    baud_rate: int = setting(1_000_000, doc="the servos' Baud Rate (8): 57600 from the factory; 1 Mbps set with Dynamixel Wizard")
    left_id: int = setting(1, ge=0, le=252)
    right_id: int = setting(2, ge=0, le=252)
    # The wheels face opposite ways: the left servo turns CW for forward, so its sign is -1.
    left_sign: int = setting(-1, ge=-1, le=1)
    right_sign: int = setting(1, ge=-1, le=1)
    bus_rate_hz: float = setting(100.0, gt=1, le=500, doc="sync write + sync read cycles per second")
    status_interval_s: float = setting(0.2, gt=0, doc="how often the hardware error status is read")
    command_timeout_s: float = setting(0.5, gt=0, doc="no command for this long: the wheels stop")
    bus_watchdog_s: float = setting(0.1, ge=0, le=2.5, doc="servo-side stop when the bus is silent (0 = off)")
    max_bus_failures: int = setting(3, ge=1, doc="failed cycles in a row before the drive is faulted")
    position_modulus_ticks: int = setting(2 ** 32, ge=4096, doc="the range Present Position wraps at")

    def __post_init__(self):
        if self.left_id == self.right_id:
            raise ValueError("left_id and right_id must differ")
        if self.left_sign == 0 or self.right_sign == 0:
            raise ValueError("left_sign and right_sign: 1 or -1")
        if self.baud_rate not in (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000):
            raise ValueError(f"baud_rate {self.baud_rate} is not an X-series rate")


def _s32(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v & 0x80000000 else v


class DynamixelBus:
    """Protocol 2.0 transactions through dynamixel_sdk, each result turned into a DeviceError."""

    def __init__(self, role: str, port, ids: tuple[int, int]):
        import dynamixel_sdk as dxl
        self._dxl = dxl
        self.role = role
        self.port = port
        self.ids = ids
        self.ph = dxl.PacketHandler(2.0)
        self.sync_write = dxl.GroupSyncWrite(port, self.ph, ADDR_GOAL_VELOCITY, 4)
        self.sync_read = dxl.GroupSyncRead(port, self.ph, ADDR_PRESENT_VELOCITY, 8)   # velocity 128 + position 132
        for i in ids:
            self.sync_read.addParam(i)
        self.alert_ids: set[int] = set()     # servos whose status packets carried the ALERT bit

    def _check(self, what: str, result: int, error: int = 0, dxl_id: int | None = None) -> None:
        dxl = self._dxl
        who = f"servo {dxl_id}" if dxl_id is not None else "bus"
        if result == dxl.COMM_RX_TIMEOUT:
            raise DeviceTimeout(self.role, f"{what}: {who} did not answer")
        if result == dxl.COMM_RX_CORRUPT:
            raise DeviceBadData(self.role, f"{what}: corrupt status packet from {who}")
        if result != dxl.COMM_SUCCESS:
            raise DeviceDisconnected(self.role, f"{what}: {self.ph.getTxRxResult(result)}")
        if error & 0x7F:
            raise DeviceBadData(self.role, f"{what}: {who} refused: {INSTRUCTION_ERRORS.get(error & 0x7F, error)}")
        if error & 0x80:
            self.alert_ids.add(dxl_id)

    def _call(self, fn, *args):
        import serial
        try:
            return fn(*args)
        except (serial.SerialException, OSError) as exc:
            raise DeviceDisconnected(self.role, f"serial port {getattr(self.port, 'port_name', '?')}: {exc}") from exc
        except (IndexError, ValueError, TypeError) as exc:
            # the SDK indexes into whatever arrived; a malformed packet can break it
            raise DeviceBadData(self.role, f"malformed status packet: {exc!r}") from exc
        finally:
            self.port.is_using = False

    def settle(self, transaction, *args, attempts: int = SETUP_ATTEMPTS):
        """A set-up transaction (idempotent), retried when its status packet does not come in
        time: one missed right after the port opens, or on a busy host, should not fail the
        open. The input is flushed first, so a late reply is not taken for the next one."""
        for attempt in range(attempts):
            try:
                return transaction(*args)
            except DeviceTimeout:
                if attempt == attempts - 1:
                    raise
                log.info("%s: set-up transaction timed out; retrying (%d/%d)", self.role, attempt + 2, attempts)
                self.port.clearPort()

    def ping(self, dxl_id: int) -> int:
        model, result, error = self._call(self.ph.ping, self.port, dxl_id)
        self._check("ping", result, error, dxl_id)
        return model

    def read(self, dxl_id: int, addr: int, size: int) -> int:
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[size]
        value, result, error = self._call(fn, self.port, dxl_id, addr)
        self._check(f"read {addr}", result, error, dxl_id)
        return value

    def write(self, dxl_id: int, addr: int, size: int, value: int) -> None:
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[size]
        result, error = self._call(fn, self.port, dxl_id, addr, value & ((1 << (8 * size)) - 1))
        self._check(f"write {addr}", result, error, dxl_id)

    def write_goals(self, goals: dict[int, int]) -> None:
        for dxl_id, units in goals.items():
            data = list((units & 0xFFFFFFFF).to_bytes(4, "little"))
            if not self.sync_write.changeParam(dxl_id, data):
                self.sync_write.addParam(dxl_id, data)
        result = self._call(self.sync_write.txPacket)
        self._check("sync write goal velocity", result)

    def read_present(self) -> dict[int, tuple[int, int]]:
        """{id: (present velocity units, present position ticks)}, signed."""
        result = self._call(self.sync_read.txRxPacket)
        self._check("sync read present velocity/position", result)
        out = {}
        for dxl_id in self.ids:
            data = self.sync_read.data_dict.get(dxl_id)
            if data is None or len(data) != 8 or not self.sync_read.isAvailable(dxl_id, ADDR_PRESENT_VELOCITY, 8):
                raise DeviceBadData(self.role, f"sync read: servo {dxl_id} sent {0 if data is None else len(data)} of 8 bytes")
            vel = self.sync_read.getData(dxl_id, ADDR_PRESENT_VELOCITY, 4)
            pos = self.sync_read.getData(dxl_id, ADDR_PRESENT_POSITION, 4)
            out[dxl_id] = (_s32(vel), _s32(pos))
        return out


class DynamixelDrive:
    role = "drive"

    def __init__(self, settings: DynamixelDriveSettings, ctx, port_factory=None):
        """port_factory(path) -> a PortHandler; dynamixel_sdk.PortHandler by default."""
        self.settings = settings
        self.clock = ctx.clock
        self._port_factory = port_factory
        self._lock = threading.Lock()
        self._goal_rps = (0.0, 0.0)
        self._last_cmd_ns = self.clock.now_ns()
        self._slot = Newest()
        self._seq = 0
        self._unwrap: dict[int, tuple[int, int]] = {}    # id -> (last raw ticks, cumulative ticks)
        self.models: dict[int, int] = {}
        self.firmware: dict[int, int] = {}
        self.bus_failures = 0
        self._bus: DynamixelBus | None = None
        self._open()                                     # a board that cannot start fails here, loudly
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dynamixel-bus", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ set-up
    def _open(self) -> None:
        import dynamixel_sdk as dxl
        s = self.settings
        factory = self._port_factory or dxl.PortHandler
        port = factory(s.port)
        try:
            if not port.openPort():
                raise DeviceDisconnected(self.role, f"cannot open {s.port}")
            if not port.setBaudRate(s.baud_rate):
                raise DeviceDisconnected(self.role, f"{s.port}: baud rate {s.baud_rate} not available")
        except DeviceError:
            raise
        except Exception as exc:  # serial.SerialException, OSError: no such device, permission
            raise DeviceDisconnected(self.role, f"cannot open {s.port}: {exc}") from exc
        bus = DynamixelBus(self.role, port, (s.left_id, s.right_id))
        limits = []
        try:
            for dxl_id in bus.ids:
                model = bus.settle(bus.ping, dxl_id)
                if model not in MODELS:
                    raise DeviceBadData(self.role, f"servo {dxl_id} is model {model}, not an X-series servo this driver knows")
                self.models[dxl_id] = model
                self.firmware[dxl_id] = bus.settle(bus.read, dxl_id, ADDR_FIRMWARE, 1)
                bus.settle(bus.write, dxl_id, ADDR_TORQUE_ENABLE, 1, 0)      # EEPROM is writable only with torque off
                bus.settle(bus.write, dxl_id, ADDR_OPERATING_MODE, 1, VELOCITY_MODE)
                limits.append(bus.settle(bus.read, dxl_id, ADDR_VELOCITY_LIMIT, 4))
                bus.settle(bus.write, dxl_id, ADDR_BUS_WATCHDOG, 1, 0)       # clears a tripped watchdog (-1)
                bus.settle(bus.write, dxl_id, ADDR_GOAL_VELOCITY, 4, 0)
                if s.bus_watchdog_s > 0:
                    bus.settle(bus.write, dxl_id, ADDR_BUS_WATCHDOG, 1, max(1, round(s.bus_watchdog_s / 0.020)))
                self._check_hardware(bus, dxl_id)
                bus.write(dxl_id, ADDR_TORQUE_ENABLE, 1, 1)
            present = bus.read_present()
            self._limit_units = min(limits)
        except BaseException:
            self._close_port(port)
            raise
        for dxl_id, (_, pos) in present.items():
            if dxl_id not in self._unwrap:
                self._unwrap[dxl_id] = (pos, 0)
            else:      # reopened: continue the cumulative count from the new raw value
                self._unwrap[dxl_id] = (pos, self._unwrap[dxl_id][1])
        self.max_rps = min(s.max_wheel_rps, self._limit_units * RPS_PER_UNIT)
        self._bus = bus
        log.info("dynamixel on %s: %s", s.port, ", ".join(f"id {i} {MODELS[m]}" for i, m in self.models.items()))

    def _check_hardware(self, bus: DynamixelBus, dxl_id: int) -> None:
        status = bus.read(dxl_id, ADDR_HARDWARE_ERROR, 1)
        if status:
            names = ", ".join(n for b, n in HW_ERRORS.items() if status & (1 << b)) or f"0x{status:02x}"
            side = "left" if dxl_id == self.settings.left_id else "right"
            raise DeviceError(self.role, f"{side} wheel servo {dxl_id} hardware error: {names} "
                                         f"(torque is off; power-cycle or reboot the servo)")
        if self.settings.bus_watchdog_s > 0 and bus.read(dxl_id, ADDR_BUS_WATCHDOG, 1) == 0xFF:
            raise DeviceError(self.role, f"servo {dxl_id}: bus watchdog tripped (the bus was silent); the servo stopped")

    @staticmethod
    def _close_port(port) -> None:
        try:
            port.closePort()
        except Exception:
            pass  # the port is already gone; nothing else to release

    # ------------------------------------------------------------ the bus thread
    def _goals_units(self) -> dict[int, int]:
        s = self.settings
        with self._lock:
            left, right = self._goal_rps
            if self.clock.now_ns() - self._last_cmd_ns > s.command_timeout_s * 1e9:
                left = right = 0.0          # the loop stopped commanding: stop the wheels
        lim = self._limit_units
        return {s.left_id: max(-lim, min(lim, round(s.left_sign * left / RPS_PER_UNIT))),
                s.right_id: max(-lim, min(lim, round(s.right_sign * right / RPS_PER_UNIT)))}

    def _cycle(self, check_status: bool) -> None:
        s, bus = self.settings, self._bus
        bus.write_goals(self._goals_units())
        present = bus.read_present()
        t_ns = self.clock.now_ns()
        if check_status or bus.alert_ids:
            for dxl_id in bus.ids:
                self._check_hardware(bus, dxl_id)
            bus.alert_ids.clear()
        angles, rates = {}, {}
        mod = s.position_modulus_ticks
        for dxl_id, (vel, pos) in present.items():
            last, cum = self._unwrap[dxl_id]
            delta = (pos - last + mod // 2) % mod - mod // 2     # shortest way round the wrap
            cum += delta
            self._unwrap[dxl_id] = (pos, cum)
            angles[dxl_id], rates[dxl_id] = cum * RAD_PER_TICK, vel * RPS_PER_UNIT
        self._seq += 1
        self._slot.put(EncoderSample(t_ns, self._seq,
                                     s.left_sign * angles[s.left_id], s.right_sign * angles[s.right_id],
                                     s.left_sign * rates[s.left_id], s.right_sign * rates[s.right_id]))

    def _run(self) -> None:
        s = self.settings
        period = 1.0 / s.bus_rate_hz
        next_status = 0.0
        backoff = Backoff()
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                if self._bus is None:
                    self._open()
                    backoff.reset()
                check = t0 >= next_status
                self._cycle(check)
                if check:
                    next_status = t0 + s.status_interval_s
                self.bus_failures = 0
            except DeviceError as exc:
                self.bus_failures += 1
                hard = isinstance(exc, DeviceDisconnected) or type(exc) is DeviceError
                if hard or self.bus_failures >= s.max_bus_failures:
                    self._slot.fail(exc)
                    log.error("%s", exc)
                if isinstance(exc, DeviceDisconnected) and self._bus is not None:
                    self._close_port(self._bus.port)
                    self._bus = None
                if self._bus is None or type(exc) is DeviceError:
                    self._stop.wait(backoff.failed())
                    continue
            self._wake.wait(max(0.0, period - (time.monotonic() - t0)))
            self._wake.clear()

    # ------------------------------------------------------------ the Drive interface
    def set_wheel_velocities(self, left_rps: float, right_rps: float) -> None:
        self._slot.get()                  # a faulted bus raises here, every call
        lim = self.max_rps
        with self._lock:
            self._goal_rps = (max(-lim, min(lim, left_rps)), max(-lim, min(lim, right_rps)))
            self._last_cmd_ns = self.clock.now_ns()

    def set_velocity(self, v_mps: float, omega_rps: float) -> None:
        self.set_wheel_velocities(*self.settings.wheel_velocities(v_mps, omega_rps))

    def stop(self) -> None:
        with self._lock:
            self._goal_rps = (0.0, 0.0)
            self._last_cmd_ns = self.clock.now_ns()
        self._wake.set()                  # the bus thread writes the zero goals at once

    def read_encoders(self) -> EncoderSample | None:
        return self._slot.get()

    def probe(self) -> dict:
        return {"port": self.settings.port, "baud_rate": self.settings.baud_rate,
                "servos": {("left" if i == self.settings.left_id else "right"):
                           {"id": i, "model_number": m, "model": MODELS.get(m, "?"), "firmware": self.firmware.get(i)}
                           for i, m in self.models.items()},
                "max_wheel_rps": round(self.max_rps, 3)}

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        bus, self._bus = self._bus, None
        if bus is None:
            return
        try:
            bus.write_goals({i: 0 for i in bus.ids})
            for dxl_id in bus.ids:
                bus.write(dxl_id, ADDR_TORQUE_ENABLE, 1, 0)
        finally:
            self._close_port(bus.port)
