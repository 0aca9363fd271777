"""Backend-specific behaviour on the emulations: what the contract cannot say for every backend."""
from __future__ import annotations

import math
import time

import pytest
import smbus2

from hal.board import BuildContext
from hal.clocks import MonotonicClock, VirtualClock
from hal.errors import DeviceBadData, DeviceDisconnected, DeviceError, DeviceTimeout
from hal.mock.emulators.i2c import I2CBus, Drv2605l, Ina219, Mcp23017, Mpu6050


def _bus(monkeypatch, clock):
    bus = I2CBus(clock)
    monkeypatch.setattr(smbus2, "SMBus", bus.smbus)
    return bus


# ------------------------------------------------------------------ MPU-6050

def test_mpu6050_wakes_configures_and_removes_bias(monkeypatch):
    from hal.linux.mpu6050 import Mpu6050Gyro, Mpu6050Settings
    clock = VirtualClock()
    bus = _bus(monkeypatch, clock)
    chip = bus.attach(Mpu6050(clock))
    gyro = Mpu6050Gyro(Mpu6050Settings(range_dps=1000, dlpf_hz=20, axes=("+x", "-y", "-z")), BuildContext("t", clock=clock))
    assert not chip.asleep() and chip.regs[0x1B] == 2 << 3 and chip.regs[0x1A] == 4
    assert gyro.bias_dps[2] == pytest.approx(2.0, abs=0.05)        # the chip's zero-rate offset
    chip.rate_dps[2] = 30.0
    for _ in range(20):
        clock.advance_ns(10_000_000)
        s = gyro.read()
    assert s.yaw_rate_rps == pytest.approx(-math.radians(30.0), abs=0.01)   # mounted upside down
    assert s.accel_mps2[2] == pytest.approx(-9.80665, abs=0.05)
    gyro.close()
    assert chip.asleep()


def test_mpu6050_wrong_chip_and_motion_at_start(monkeypatch):
    from hal.linux.mpu6050 import Mpu6050Gyro, Mpu6050Settings
    clock = VirtualClock()
    bus = _bus(monkeypatch, clock)
    bus.attach(Mpu6050(clock, who_am_i=0x70))
    with pytest.raises(DeviceBadData, match="WHO_AM_I 0x70"):
        Mpu6050Gyro(Mpu6050Settings(), BuildContext("t", clock=clock))
    chip = bus.attach(Mpu6050(clock))
    chip.noise_dps = 2.0                  # somebody is carrying the robot
    with pytest.raises(DeviceBadData, match="moved during bias calibration"):
        Mpu6050Gyro(Mpu6050Settings(), BuildContext("t", clock=clock))
    bus.detach(0x68)
    with pytest.raises(DeviceDisconnected, match="errno 121"):
        Mpu6050Gyro(Mpu6050Settings(), BuildContext("t", clock=clock))


def test_i2c_single_nack_is_retried_two_are_a_fault(monkeypatch):
    from hal.linux.mpu6050 import Mpu6050Gyro, Mpu6050Settings
    clock = VirtualClock()
    bus = _bus(monkeypatch, clock)
    bus.attach(Mpu6050(clock))
    gyro = Mpu6050Gyro(Mpu6050Settings(calibration_samples=10), BuildContext("t", clock=clock))
    bus.fail(0x68, count=1)
    assert gyro.read() is not None
    bus.fail(0x68, count=2, code=110)
    with pytest.raises(DeviceTimeout):
        gyro.read()
    assert gyro.read() is not None        # the bus recovered: so does the gyro


# ------------------------------------------------------------------ MCP23017

def test_mcp23017_pullups_and_debounce(monkeypatch):
    from hal.linux.mcp23017 import Mcp23017Cane, Mcp23017CaneSettings
    clock = VirtualClock()
    bus = _bus(monkeypatch, clock)
    chip = bus.attach(Mcp23017(address=0x21))
    cane = Mcp23017Cane(Mcp23017CaneSettings(address=0x21, upper_pin=8, lower_pin=9, grip_pin=3, debounce_samples=3),
                        BuildContext("t", clock=clock))
    assert chip.regs[0x0D] & 0b11 == 0b11 and chip.regs[0x01] & 0b11 == 0b11   # GPB0/1 inputs with pull-ups
    s = cane.read()
    assert (s.upper, s.lower, s.grip) == (False, False, False)
    chip.set_pin(8, 0)                    # one bouncy sample closed...
    assert cane.read().upper is False
    chip.set_pin(8, None)                 # ...then open again: no change
    assert cane.read().upper is False and cane.read().upper is False
    chip.set_pin(8, 0)
    states = [cane.read().upper for _ in range(3)]
    assert states == [False, False, True]   # changed on the third equal sample


# ------------------------------------------------------------------ INA219

def test_ina219_registers_and_overflow(monkeypatch):
    from hal.linux.ina219 import Ina219Battery, Ina219Settings
    clock = VirtualClock()
    bus = _bus(monkeypatch, clock)
    chip = bus.attach(Ina219(shunt_ohm=0.1))
    bat = Ina219Battery(Ina219Settings(max_current_a=2.0), BuildContext("t", clock=clock))
    assert chip.words[5] == bat.calibration == int(0.04096 / (2.0 / 32768 * 0.1))
    assert (chip.words[0] >> 11) & 3 == 3          # 0.2 V across the shunt needs the 320 mV range
    chip.bus_v, chip.current_a = 11.8, 1.2
    s = bat.read()
    assert s.voltage_v == pytest.approx(11.92, abs=0.01) and s.current_a == pytest.approx(1.2, abs=0.01)
    assert 0.0 < s.fraction < 1.0
    chip.current_a = 5.0                            # beyond the PGA range: the chip flags overflow
    clock.advance_ns(10 ** 9)
    with pytest.raises(DeviceBadData, match="overflow"):
        bat.read()


# ------------------------------------------------------------------ DRV2605L

def test_drv2605l_setup_rtp_and_library(monkeypatch):
    from hal.interfaces import HapticPattern
    from hal.linux.drv2605l import Drv2605lHaptic, Drv2605lSettings
    clock = VirtualClock()
    bus = _bus(monkeypatch, clock)
    chip = bus.attach(Drv2605l(clock))
    hap = Drv2605lHaptic(Drv2605lSettings(library=2), BuildContext("t", clock=clock))
    assert hap.identity == "DRV2605L" and chip.regs[0x03] == 2 and chip.regs[0x1D] & 0x28 == 0x28
    hap.set_intensity(0.5)
    assert chip.mode() == 5 and chip.regs[0x02] == 128
    hap.play(HapticPattern("fault", ((1.0, 80_000_000),)))
    assert chip.played[-1] == [12, 12] and chip.regs[0x04:0x07] == bytes([12, 0x80 | 25, 12])
    assert chip.read_reg(0x0C) == 1
    clock.advance_ns(2 * 10 ** 9)
    assert chip.read_reg(0x0C) == 0                 # GO cleared itself at the end
    hap.close()
    assert chip.standby()


def test_drv2605l_bad_library_pattern_is_a_config_error():
    from hal.errors import ConfigError
    from hal.linux.drv2605l import Drv2605lSettings
    from hal.schema import from_dict
    with pytest.raises(ConfigError, match="library_patterns"):
        from_dict(Drv2605lSettings, {"library_patterns": ["x=1,2,3,4,5,6,7,8,9"]}, "b.toml", "haptic")


# ------------------------------------------------------------------ sysfs PWM

def test_pwm_exports_orders_writes_and_unexports(tmp_path):
    from hal.linux.pwm_haptic import PwmHaptic, PwmHapticSettings
    from hal.mock.emulators.sysfs_pwm import FakeSysfsPwm
    fake = FakeSysfsPwm(str(tmp_path))
    try:
        hap = PwmHaptic(PwmHapticSettings(sysfs_root=str(tmp_path), frequency_hz=250, min_duty=0.2),
                        BuildContext("t", clock=MonotonicClock()))
        hap.set_intensity(1.0)
        fake.poll()
        assert fake.state(0) == (True, 4_000_000, 4_000_000)
        hap.set_intensity(0.5)
        fake.poll()
        assert fake.state(0) == (True, 4_000_000, 2_400_000)
        hap.close()
        fake.poll()
        assert fake.state(0) is None and fake.violations == []
    finally:
        fake.close()


def test_pwm_missing_chip_is_disconnected(tmp_path):
    from hal.linux.pwm_haptic import PwmHaptic, PwmHapticSettings
    with pytest.raises(DeviceDisconnected, match="pwmchip0"):
        PwmHaptic(PwmHapticSettings(sysfs_root=str(tmp_path)), BuildContext("t", clock=MonotonicClock()))


# ------------------------------------------------------------------ Dynamixel

def _wait(cond, what, timeout_s=15.0):
    # a deadline for what must happen eventually, not a timing: generous, for a loaded machine
    # (the overload test missed 5 s once while a two-job bench ran beside the suite)
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(what)
        time.sleep(0.01)


def test_dynamixel_setup_sign_and_wraparound():
    from hal.linux.dynamixel import DynamixelDrive, DynamixelDriveSettings
    from hal.mock.emulators.dynamixel import DynamixelEmulator, EmulatedServo
    # the right servo's counter sits just below the int32 limit: it rolls over while driving
    emu = DynamixelEmulator([EmulatedServo(1, model_number=1030), EmulatedServo(2, position_ticks=2 ** 31 - 300)])
    try:
        d = DynamixelDrive(DynamixelDriveSettings(port=emu.port), BuildContext("t", clock=MonotonicClock()))
        left, right = emu.servos[1], emu.servos[2]
        assert left.table[11] == 1 and left.torque and right.torque and left.table[98] == 5
        assert d.probe()["servos"]["left"]["model"] == "XM430-W210"
        d.set_wheel_velocities(3.0, 3.0)
        _wait(lambda: right.get(132, 4, signed=True) < 0, "the right counter wrapped")
        _wait(lambda: d.read_encoders().right_rad > 2 * math.pi * 300 / 4096 + 0.5, "past the wrap")
        s = d.read_encoders()
        assert left.get(104, 4, signed=True) == -round(3.0 / (0.229 * 2 * math.pi / 60))   # mirrored
        assert s.left_rad == pytest.approx(s.right_rad, rel=0.1) and s.left_rps > 0
        d.close()
        assert not left.torque and not right.torque
    finally:
        emu.close()


def test_dynamixel_hardware_error_is_reported():
    from hal.linux.dynamixel import DynamixelDrive, DynamixelDriveSettings
    from hal.mock.emulators.dynamixel import DynamixelEmulator, EmulatedServo
    emu = DynamixelEmulator([EmulatedServo(1), EmulatedServo(2)])
    try:
        d = DynamixelDrive(DynamixelDriveSettings(port=emu.port), BuildContext("t", clock=MonotonicClock()))
        emu.servos[2].set_hardware_error(5)
        assert not emu.servos[2].torque                   # the servo shut itself down
        def faulted():
            try:
                d.read_encoders()
                return False
            except DeviceError as exc:
                return "right wheel servo 2 hardware error: overload" in str(exc)
        _wait(faulted, "the overload reported")
        d.close()
    finally:
        emu.close()


def test_dynamixel_bus_watchdog_stops_a_silent_bus_and_corrupt_packets_fault():
    from hal.linux.dynamixel import DynamixelDrive, DynamixelDriveSettings
    from hal.mock.emulators.dynamixel import DynamixelEmulator, EmulatedServo
    emu = DynamixelEmulator([EmulatedServo(1), EmulatedServo(2)])
    try:
        d = DynamixelDrive(DynamixelDriveSettings(port=emu.port, max_bus_failures=2), BuildContext("t", clock=MonotonicClock()))
        d.set_wheel_velocities(2.0, 2.0)
        _wait(lambda: abs(emu.servos[1].get(128, 4, signed=True)) > 0, "moving")
        emu.corrupt_next = 10 ** 6                        # every status packet fails its CRC now
        _wait(lambda: _raises(d.read_encoders, DeviceBadData), "corrupt packets faulted")
        d._stop.set(); d._wake.set(); d._thread.join()   # the process hangs: the bus goes silent
        _wait(lambda: emu.servos[1].table[98] == 0xFF, "the servo's bus watchdog tripped")
        assert emu.servos[1].get(104, 4) == 0
        emu.corrupt_next = 0
        d.close()
    finally:
        emu.close()


def _raises(fn, exc_type):
    try:
        fn()
    except exc_type:
        return True
    return False


def test_dynamixel_missing_port_and_servo():
    from hal.linux.dynamixel import DynamixelDrive, DynamixelDriveSettings
    from hal.mock.emulators.dynamixel import DynamixelEmulator, EmulatedServo
    ctx = BuildContext("t", clock=MonotonicClock())
    with pytest.raises(DeviceDisconnected, match="cannot open"):
        DynamixelDrive(DynamixelDriveSettings(port="/dev/does-not-exist"), ctx)
    emu = DynamixelEmulator([EmulatedServo(1)])
    try:
        with pytest.raises(DeviceTimeout, match="servo 2 did not answer"):
            DynamixelDrive(DynamixelDriveSettings(port=emu.port), ctx)
    finally:
        emu.close()


def test_dynamixel_open_survives_missed_status_packets():
    from hal.linux.dynamixel import SETUP_ATTEMPTS, DynamixelDrive, DynamixelDriveSettings
    from hal.mock.emulators.dynamixel import DynamixelEmulator, EmulatedServo
    ctx = BuildContext("t", clock=MonotonicClock())
    emu = DynamixelEmulator([EmulatedServo(1), EmulatedServo(2)])
    try:
        emu.drop_next = SETUP_ATTEMPTS - 1          # the first ping goes unanswered, and its retry
        drive = DynamixelDrive(DynamixelDriveSettings(port=emu.port), ctx)
        try:
            assert set(drive.models) == {1, 2}
        finally:
            drive.close()
        emu.drop_next = SETUP_ATTEMPTS              # every try of the first ping: the open fails
        with pytest.raises(DeviceTimeout, match="servo 1 did not answer"):
            DynamixelDrive(DynamixelDriveSettings(port=emu.port), ctx)
    finally:
        emu.close()


# ------------------------------------------------------------------ MAVLink

def test_mavlink_arms_in_guided_and_sends_checked_targets():
    from hal.linux.mavlink import MavlinkDrive, MavlinkDriveSettings
    from hal.mock.emulators.autopilot import FakeAutopilot, free_udp_port
    port = free_udp_port()
    ap = FakeAutopilot(port)
    try:
        d = MavlinkDrive(MavlinkDriveSettings(connection=f"udpin:127.0.0.1:{port}"), BuildContext("t", clock=MonotonicClock()))
        assert ap.armed and ap.mode == 15
        d.set_velocity(0.4, -0.25)
        _wait(lambda: ap.targets and ap.targets[-1] == pytest.approx((0.4, -0.25), abs=1e-6), "target taken")
        assert ap.rejected == []
        probe = d.probe()
        assert probe["heartbeat"] and probe["vehicle_type"] == 10
        d.close()
        _wait(lambda: not ap.armed, "disarmed at close")
    finally:
        ap.close()


def test_mavlink_no_autopilot_is_a_timeout():
    from hal.linux.mavlink import MavlinkGyro, MavlinkGyroSettings
    from hal.mock.emulators.autopilot import free_udp_port
    with pytest.raises(DeviceTimeout, match="no autopilot HEARTBEAT"):
        MavlinkGyro(MavlinkGyroSettings(connection=f"udpin:127.0.0.1:{free_udp_port()}", heartbeat_timeout_s=0.2),
                    BuildContext("t", clock=MonotonicClock()))


# ------------------------------------------------------------------ NMEA

def test_nmea_garbled_port_is_bad_data_then_recovers():
    from hal.linux.nmea_gps import NmeaGps, NmeaGpsSettings
    from hal.mock.emulators.nmea import NmeaFeeder
    feeder = NmeaFeeder(rate_hz=50)
    try:
        gps = NmeaGps(NmeaGpsSettings(port=feeder.port, bad_window=8), BuildContext("t", clock=MonotonicClock()))
        _wait(lambda: _value(gps.read) is not None, "a fix")
        feeder.mode = "bad_checksum"
        _wait(lambda: _raises(gps.read, DeviceBadData), "bad checksums faulted")
        feeder.mode = "good"
        _wait(lambda: _value(gps.read) is not None, "recovered")
        assert gps.parser.bad > 0
        gps.close()
    finally:
        feeder.close()


def _value(fn):
    try:
        return fn()
    except DeviceError:
        return None


# ------------------------------------------------------------------ V4L2 camera (fake capture injected)

def test_v4l2_negotiation_stereo_and_reopen():
    from hal.linux.camera import V4L2Camera, V4L2CameraSettings
    from hal.mock.emulators.v4l2 import FakeV4L2Device
    dev = FakeV4L2Device()
    ctx = BuildContext("t", clock=MonotonicClock())
    with pytest.raises(DeviceBadData, match="gives MJPG 640x480"):
        V4L2Camera(V4L2CameraSettings(width=200, height=100, capture_width=600, capture_height=470), ctx,
                   capture_factory=dev.open)
    cam = V4L2Camera(V4L2CameraSettings(width=320, height=240, stereo=True, exposure_us=8000), ctx, capture_factory=dev.open)
    try:
        assert cam.probe()["width"] == 640 and dev.captures[-1].auto_exposure == 1 and dev.captures[-1].exposure == 80
        _wait(lambda: cam.latest() is not None, "a frame")
        f = cam.latest()
        assert f.gray.shape == (240, 320) and f.right_gray.shape == (240, 320)
        dev.unplug()
        _wait(lambda: _raises(cam.latest, DeviceDisconnected), "unplug seen")
        opens = dev.opens
        dev.replug()
        _wait(lambda: _value(cam.latest) is not None and cam.reopens >= 1, "reopened")
        assert dev.opens > opens
    finally:
        cam.close()


@pytest.mark.hardware
def test_camera_hardware_real_v4l2_device():
    """A real camera at ROBOTAPP_CAMERA (default /dev/video0); runs with ROBOTAPP_HARDWARE=1."""
    import os
    from hal.linux.camera import V4L2Camera, V4L2CameraSettings
    cam = V4L2Camera(V4L2CameraSettings(device=os.environ.get("ROBOTAPP_CAMERA", "/dev/video0"),
                                        capture_width=640, capture_height=480),
                     BuildContext("t", clock=MonotonicClock()))
    try:
        _wait(lambda: cam.latest() is not None, "a frame from the real camera")
        assert cam.latest().gray.shape == (240, 320)
    finally:
        cam.close()
