"""Test rigs: one per (device kind, backend). A rig opens the backend on its emulation and
lets a contract test set the physical truth and make the device fail.

Every rig has: `dev` (the device under test), `advance()` (let about one sample period pass:
a virtual clock steps, a real-time rig sleeps), `fail()` (make the device fail for good:
unplug, bus NACKs, heartbeat loss), `close()`. Kind-specific setters:
  gyro:    set_yaw_rate(rps)
  cane:    set_inputs(upper, lower, grip)
  battery: set_battery(voltage_v, current_a)
  gps:     set_fix(lat_deg, lon_deg) / set_no_fix()
  drive:   (truth comes back through read_encoders)
  haptic:  drive_level() -> 0..1 what the motor gets now; pattern_seen(name) -> bool
  camera:  (frames come from the emulated camera)

Add backends (the sim) by writing tests/hal/rigs_<name>.py with @rig("kind", "name")
factories; conftest imports every rigs_*.py, and every contract test then runs on them.
"""
from __future__ import annotations

import math
import time
from typing import Callable

from hal.board import BuildContext
from hal.clocks import MonotonicClock, VirtualClock
from hal.errors import DeviceDisconnected, DeviceError

RIGS: dict[str, dict[str, Callable]] = {k: {} for k in ("camera", "drive", "gyro", "haptic", "cane", "gps", "battery")}
MS = 1_000_000


def rig(kind: str, name: str):
    def register(factory):
        RIGS[kind][name] = factory
        return factory
    return register


def wait_for(rig_, cond: Callable[[], bool], steps: int = 300, what: str = "condition"):
    """Advance the rig until cond() holds; a bound on steps, not a timing assertion."""
    for _ in range(steps):
        if cond():
            return
        rig_.advance()
    raise AssertionError(f"{what} not reached after {steps} steps")


class Rig:
    dev = None
    real_time = False

    def __init__(self, clock):
        self.clock = clock
        self.ctx = BuildContext("<test>", clock=clock)
        self._cleanup: list[Callable] = []

    def advance(self) -> None:
        if self.real_time:
            time.sleep(0.02)
        else:
            self.clock.advance_ns(20 * MS)

    failed = False      # set by a test that made the device fail: its close may then raise

    def close(self) -> None:
        try:
            self.dev.close()
        except DeviceError:
            if not self.failed:
                raise
        finally:
            for fn in reversed(self._cleanup):
                fn()


def _fail_mock(r: Rig) -> None:
    now = r.clock.now_ns()
    r.dev.inject_fault(now, now + 10 ** 15, DeviceDisconnected(r.dev.role, "unplugged (injected)"))


# ------------------------------------------------------------------ mock backends

@rig("gyro", "mock")
def mock_gyro(request):
    from hal.mock.devices import MockGyro, MockGyroSettings
    r = Rig(VirtualClock())
    r.dev = MockGyro(MockGyroSettings(), r.ctx)
    r.set_yaw_rate = lambda rps: setattr(r.dev, "yaw_rate_rps", rps)
    r.fail = lambda: _fail_mock(r)
    return r


@rig("cane", "mock")
def mock_cane(request):
    from hal.mock.devices import MockCane, MockCaneSettings
    r = Rig(VirtualClock())
    r.dev = MockCane(MockCaneSettings(), r.ctx)
    r.set_inputs = lambda upper, lower, grip: r.dev.set_state(r.clock.now_ns(), upper=upper, lower=lower, grip=grip)
    r.fail = lambda: _fail_mock(r)
    return r


@rig("battery", "mock")
def mock_battery(request):
    from hal.mock.devices import MockBattery, MockBatterySettings
    r = Rig(VirtualClock())
    s = MockBatterySettings()
    r.dev = MockBattery(s, r.ctx)
    r.set_battery = lambda v, a: setattr(r.dev, "fraction", min(1, max(0, (v - s.empty_v) / (s.full_v - s.empty_v))))
    r.fail = lambda: _fail_mock(r)
    r.reports_voltage = False      # the mock models charge, its voltage follows from it
    return r


@rig("gps", "mock")
def mock_gps(request):
    from hal.mock.devices import MockGps
    from hal.settings import GpsSettings
    r = Rig(VirtualClock())
    r.dev = MockGps(GpsSettings(), r.ctx)
    r.set_fix = lambda lat, lon: setattr(r.dev, "fix", (lat, lon))
    r.set_no_fix = lambda: setattr(r.dev, "fix", None)
    r.fail = lambda: _fail_mock(r)
    return r


@rig("drive", "mock")
def mock_drive(request):
    from hal.mock.devices import MockDrive
    from hal.settings import DriveSettings
    r = Rig(VirtualClock())
    r.dev = MockDrive(DriveSettings(), r.ctx)
    r.fail = lambda: _fail_mock(r)
    return r


@rig("haptic", "mock")
def mock_haptic(request):
    from hal.mock.devices import MockHaptic
    from hal.settings import HapticSettings
    r = Rig(VirtualClock())
    r.dev = MockHaptic(HapticSettings(), r.ctx)
    r.drive_level = lambda: (r.dev.levels.last() or (0, 0.0))[1]
    r.pattern_seen = lambda name: name in r.dev.patterns.values()
    return r


@rig("camera", "mock")
def mock_camera(request):
    from hal.mock.devices import MockCamera, MockCameraSettings
    r = Rig(VirtualClock())
    r.dev = MockCamera(MockCameraSettings(width=160, height=120), r.ctx)
    r.fail = lambda: _fail_mock(r)
    return r


# ------------------------------------------------------------------ I2C chips on the fake bus

def _i2c_rig(request, clock) -> tuple[Rig, object]:
    import smbus2
    from hal.mock.emulators.i2c import I2CBus
    r = Rig(clock)
    bus = I2CBus(clock)
    mp = request.getfixturevalue("monkeypatch")
    mp.setattr(smbus2, "SMBus", bus.smbus)       # the backend's smbus2.SMBus(1) opens the fake
    r.bus = bus
    return r, bus


@rig("gyro", "mpu6050")
def mpu6050_gyro(request):
    from hal.linux.mpu6050 import Mpu6050Gyro, Mpu6050Settings
    from hal.mock.emulators.i2c import Mpu6050
    r, bus = _i2c_rig(request, VirtualClock())
    r.chip = bus.attach(Mpu6050(r.clock))
    r.dev = Mpu6050Gyro(Mpu6050Settings(calibration_samples=50), r.ctx)
    r.set_yaw_rate = lambda rps: r.chip.rate_dps.__setitem__(2, math.degrees(rps))
    r.fail = lambda: bus.fail(0x68)
    return r


@rig("cane", "mcp23017")
def mcp23017_cane(request):
    from hal.linux.mcp23017 import Mcp23017Cane, Mcp23017CaneSettings
    from hal.mock.emulators.i2c import Mcp23017
    r, bus = _i2c_rig(request, VirtualClock())
    r.chip = bus.attach(Mcp23017())
    r.chip.set_pin(2, 0)                 # touch sensor output low: no hand
    r.dev = Mcp23017Cane(Mcp23017CaneSettings(), r.ctx)

    def set_inputs(upper, lower, grip):
        r.chip.set_pin(0, 0 if upper else None)   # a closed switch grounds the pin; open floats on the pull-up
        r.chip.set_pin(1, 0 if lower else None)
        r.chip.set_pin(2, 1 if grip else 0)       # the touch sensor drives its output
    r.set_inputs = set_inputs
    r.fail = lambda: bus.fail(0x20)
    return r


@rig("battery", "ina219")
def ina219_battery(request):
    from hal.linux.ina219 import Ina219Battery, Ina219Settings
    from hal.mock.emulators.i2c import Ina219
    r, bus = _i2c_rig(request, VirtualClock())
    r.chip = bus.attach(Ina219(shunt_ohm=0.1))
    r.dev = Ina219Battery(Ina219Settings(sample_interval_s=0.01), r.ctx)

    def set_battery(v, a):
        r.chip.current_a = a
        r.chip.bus_v = v - a * r.chip.shunt_ohm      # the bus pin is below the shunt
    r.set_battery = set_battery
    r.fail = lambda: bus.fail(0x40)
    r.reports_voltage = True
    return r


@rig("haptic", "drv2605l")
def drv2605l_haptic(request):
    from hal.linux.drv2605l import Drv2605lHaptic, Drv2605lSettings
    from hal.mock.emulators.i2c import Drv2605l
    r, bus = _i2c_rig(request, VirtualClock())
    r.chip = bus.attach(Drv2605l(r.clock))
    r.dev = Drv2605lHaptic(Drv2605lSettings(), r.ctx)
    r.drive_level = r.chip.level_now
    start = len(r.chip.drive)
    r.pattern_seen = lambda name: bool(r.chip.played) or any(lvl > 0 for _, lvl in r.chip.drive[start:])
    return r


@rig("haptic", "sysfs_pwm")
def sysfs_pwm_haptic(request):
    from hal.linux.pwm_haptic import PwmHaptic, PwmHapticSettings
    from hal.mock.emulators.sysfs_pwm import FakeSysfsPwm
    tmp = request.getfixturevalue("tmp_path")
    r = Rig(MonotonicClock())
    r.real_time = True
    fake = FakeSysfsPwm(str(tmp / "pwm"))
    r._cleanup.append(fake.close)
    r.fake = fake
    r.dev = PwmHaptic(PwmHapticSettings(sysfs_root=str(tmp / "pwm")), r.ctx)

    def drive_level():
        state = fake.state(0)
        return 0.0 if state is None or not state[0] or state[1] == 0 else state[2] / state[1]
    r.drive_level = drive_level
    mark = len(fake.history)
    r.pattern_seen = lambda name: any(en and duty > 0 for _, en, _, duty in fake.history[mark:])
    return r


# ------------------------------------------------------------------ serial / UDP / capture emulations

@rig("drive", "dynamixel")
def dynamixel_drive(request):
    from hal.linux.dynamixel import DynamixelDrive, DynamixelDriveSettings
    from hal.mock.emulators.dynamixel import DynamixelEmulator, EmulatedServo
    r = Rig(MonotonicClock())
    r.real_time = True
    r.emu = DynamixelEmulator([EmulatedServo(1), EmulatedServo(2)])
    r._cleanup.append(r.emu.close)
    r.dev = DynamixelDrive(DynamixelDriveSettings(port=r.emu.port, max_bus_failures=2), r.ctx)

    def fail():
        for s in r.emu.servos.values():
            s.online = False          # the servo cable is cut: nobody answers
    r.fail = fail
    return r


def _autopilot(r: Rig):
    from hal.mock.emulators.autopilot import FakeAutopilot, free_udp_port
    port = free_udp_port()
    r.ap = FakeAutopilot(port)
    r._cleanup.append(r.ap.close)
    r.conn = f"udpin:127.0.0.1:{port}"
    r.fail = lambda: r.ap.silence()
    r.real_time = True


@rig("drive", "mavlink")
def mavlink_drive(request):
    from hal.linux.mavlink import MavlinkDrive, MavlinkDriveSettings
    r = Rig(MonotonicClock())
    _autopilot(r)
    r.dev = MavlinkDrive(MavlinkDriveSettings(connection=r.conn, heartbeat_timeout_s=0.6), r.ctx)
    return r


@rig("gyro", "mavlink")
def mavlink_gyro(request):
    from hal.linux.mavlink import MavlinkGyro, MavlinkGyroSettings
    r = Rig(MonotonicClock())
    _autopilot(r)
    r.dev = MavlinkGyro(MavlinkGyroSettings(connection=r.conn, heartbeat_timeout_s=0.6), r.ctx)
    r.set_yaw_rate = lambda rps: setattr(r.ap, "yaw_rate_rps", rps)
    return r


@rig("gps", "mavlink")
def mavlink_gps(request):
    from hal.linux.mavlink import MavlinkGps, MavlinkGpsSettings
    r = Rig(MonotonicClock())
    _autopilot(r)
    r.dev = MavlinkGps(MavlinkGpsSettings(connection=r.conn, heartbeat_timeout_s=0.6), r.ctx)

    def set_fix(lat, lon):
        r.ap.lat_deg, r.ap.lon_deg, r.ap.fix_type = lat, lon, 3
    r.set_fix = set_fix
    r.set_no_fix = lambda: setattr(r.ap, "fix_type", 1)
    r.ap.heartbeat_hz = 20.0          # GPS_RAW_INT rides with the heartbeat in the fake
    return r


@rig("battery", "mavlink")
def mavlink_battery(request):
    from hal.linux.mavlink import MavlinkBattery, MavlinkBatterySettings
    r = Rig(MonotonicClock())
    _autopilot(r)
    r.ap.heartbeat_hz = 20.0
    r.dev = MavlinkBattery(MavlinkBatterySettings(connection=r.conn, heartbeat_timeout_s=0.6), r.ctx)

    def set_battery(v, a):
        r.ap.voltage_v, r.ap.current_a = v, a
        r.ap.remaining_pct = int(max(0, min(100, (v - 10.5) / 2.1 * 100)))   # the autopilot's own estimate
    r.set_battery = set_battery
    r.reports_voltage = True
    return r


@rig("gps", "nmea")
def nmea_gps(request):
    from hal.linux.nmea_gps import NmeaGps, NmeaGpsSettings
    from hal.mock.emulators.nmea import NmeaFeeder
    r = Rig(MonotonicClock())
    r.real_time = True
    r.feeder = NmeaFeeder(rate_hz=20)
    r._cleanup.append(r.feeder.close)
    r.dev = NmeaGps(NmeaGpsSettings(port=r.feeder.port, silence_timeout_s=0.5), r.ctx)

    def set_fix(lat, lon):
        r.feeder.lat_deg, r.feeder.lon_deg, r.feeder.quality = lat, lon, 1
    r.set_fix = set_fix
    r.set_no_fix = lambda: setattr(r.feeder, "quality", 0)
    r.fail = lambda: setattr(r.feeder, "mode", "silent")
    return r


@rig("camera", "v4l2")
def v4l2_camera(request):
    """The real V4L2Camera with hal.mock.emulators.v4l2.FakeV4L2Device injected as its
    capture_factory (in place of cv2.VideoCapture); see test_camera_hardware for a real one."""
    from hal.linux.camera import V4L2Camera, V4L2CameraSettings
    from hal.mock.emulators.v4l2 import FakeV4L2Device
    r = Rig(MonotonicClock())
    r.real_time = True
    r.device = FakeV4L2Device("/dev/video0")
    r.dev = V4L2Camera(V4L2CameraSettings(width=160, height=120, capture_width=320, capture_height=240),
                       r.ctx, capture_factory=r.device.open)
    r.fail = r.device.unplug
    return r
