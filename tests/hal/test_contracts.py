"""One contract suite per interface, run against every backend rig (see conftest.py)."""
from __future__ import annotations

import numpy as np
import pytest

from hal.errors import DeviceError
from hal.interfaces import (Battery, BatterySample, Camera, Cane, CaneSample, Drive, EncoderSample, Frame, Gps,
                            GpsFix, Gyro, GyroSample, Haptic, HapticPattern)
from rigs import wait_for

MS = 1_000_000


def _raises_device_error(r, call, steps=200):
    r.failed = True
    r.fail()
    for _ in range(steps):
        try:
            call()
        except DeviceError:
            return
        r.advance()
    raise AssertionError("a failed device kept answering")


# ------------------------------------------------------------------ gyro

def test_gyro_samples_and_rate(gyro_rig):
    r = gyro_rig
    assert isinstance(r.dev, Gyro)
    r.set_yaw_rate(0.5)
    wait_for(r, lambda: (s := r.dev.read()) is not None and abs(s.yaw_rate_rps - 0.5) < 0.02, what="yaw 0.5 rad/s")
    r.set_yaw_rate(-0.3)
    wait_for(r, lambda: abs(r.dev.read().yaw_rate_rps + 0.3) < 0.02, what="yaw -0.3 rad/s")
    a = r.dev.read()
    wait_for(r, lambda: r.dev.read().seq > a.seq, what="a new sample")
    b = r.dev.read()
    assert isinstance(b, GyroSample) and b.t_ns >= a.t_ns and b.seq > a.seq
    assert b.rates_rps is None or abs(b.rates_rps[2] - b.yaw_rate_rps) < 1e-9


def test_gyro_failure_raises(gyro_rig):
    _raises_device_error(gyro_rig, gyro_rig.dev.read)


# ------------------------------------------------------------------ cane

def test_cane_follows_inputs(cane_rig):
    r = cane_rig
    assert isinstance(r.dev, Cane)
    for state in ((True, False, True), (False, True, True), (False, False, False)):
        r.set_inputs(*state)
        wait_for(r, lambda: (s := r.dev.read()) is not None and (s.upper, s.lower, s.grip) == state, what=str(state))
    s = r.dev.read()
    assert isinstance(s, CaneSample)


def test_cane_failure_raises(cane_rig):
    _raises_device_error(cane_rig, cane_rig.dev.read)


# ------------------------------------------------------------------ battery

def test_battery_reports_charge(battery_rig):
    r = battery_rig
    assert isinstance(r.dev, Battery)
    r.set_battery(12.3, 1.0)
    wait_for(r, lambda: (s := r.dev.read()) is not None and (not r.reports_voltage or abs(s.voltage_v - 12.3) < 0.05),
             what="12.3 V")
    high = r.dev.read()
    r.set_battery(10.9, 1.0)
    wait_for(r, lambda: r.dev.read().fraction < high.fraction, what="a lower charge at 10.9 V")
    low = r.dev.read()
    assert isinstance(low, BatterySample) and 0.0 <= low.fraction < high.fraction <= 1.0
    if r.reports_voltage:
        assert abs(low.voltage_v - 10.9) < 0.05
        assert low.current_a is not None and abs(low.current_a - 1.0) < 0.05


def test_battery_failure_raises(battery_rig):
    _raises_device_error(battery_rig, battery_rig.dev.read)


# ------------------------------------------------------------------ gps

def test_gps_fix_and_no_fix(gps_rig):
    r = gps_rig
    assert isinstance(r.dev, Gps)
    r.set_fix(47.3769, 8.5417)
    wait_for(r, lambda: (f := r.dev.read()) is not None and abs(f.lat_deg - 47.3769) < 1e-4
             and abs(f.lon_deg - 8.5417) < 1e-4, what="the fix")
    f = r.dev.read()
    assert isinstance(f, GpsFix) and f.fix_quality >= 1
    r.set_no_fix()
    wait_for(r, lambda: r.dev.read() is None, what="no fix")


def test_gps_failure_raises(gps_rig):
    gps_rig.set_fix(47.0, 8.0)
    _raises_device_error(gps_rig, gps_rig.dev.read)


# ------------------------------------------------------------------ drive

def test_drive_wheels_follow_commands(drive_rig):
    r = drive_rig
    assert isinstance(r.dev, Drive)

    def reaches(left, right):
        def ok():
            r.dev.set_wheel_velocities(left, right)
            s = r.dev.read_encoders()
            return s is not None and abs(s.left_rps - left) < 0.15 and abs(s.right_rps - right) < 0.15
        return ok
    wait_for(r, reaches(2.0, 3.0), what="2, 3 rad/s")
    a = r.dev.read_encoders()
    wait_for(r, lambda: (r.dev.set_wheel_velocities(2.0, 3.0), r.dev.read_encoders())[1].left_rad > a.left_rad + 0.1,
             what="forward motion")
    b = r.dev.read_encoders()
    assert isinstance(b, EncoderSample) and b.seq > a.seq and b.t_ns > a.t_ns
    assert b.right_rad - a.right_rad > b.left_rad - a.left_rad > 0      # the right wheel is faster
    wait_for(r, reaches(-1.0, -1.0), what="reverse")
    r.dev.stop()
    wait_for(r, lambda: abs(r.dev.read_encoders().left_rps) < 0.05 and abs(r.dev.read_encoders().right_rps) < 0.05,
             what="stopped")


def test_drive_body_velocity_is_differential(drive_rig):
    r = drive_rig
    s = r.dev.settings
    left, right = s.wheel_velocities(0.1, 0.5)   # turning left: the right wheel is faster

    def ok():
        r.dev.set_velocity(0.1, 0.5)
        e = r.dev.read_encoders()
        return e is not None and abs(e.left_rps - left) < 0.15 and abs(e.right_rps - right) < 0.15
    wait_for(r, ok, what="v 0.1 m/s, omega 0.5 rad/s")


def test_drive_failure_raises(drive_rig):
    _raises_device_error(drive_rig, drive_rig.dev.read_encoders)


# ------------------------------------------------------------------ haptic

def test_haptic_intensity_and_off(haptic_rig):
    r = haptic_rig
    assert isinstance(r.dev, Haptic)
    r.dev.set_intensity(0.3)
    wait_for(r, lambda: r.drive_level() > 0, what="vibration at 0.3")
    weak = r.drive_level()
    r.dev.set_intensity(0.9)
    wait_for(r, lambda: r.drive_level() > weak, what="stronger at 0.9")
    r.dev.off()
    wait_for(r, lambda: r.drive_level() == 0, what="off")


def test_haptic_plays_patterns(haptic_rig):
    r = haptic_rig
    for name in ("fault", "start"):    # one the DRV2605L plays from its library, one it does not
        p = HapticPattern(name, ((1.0, 200 * MS), (0.0, 100 * MS)))
        r.dev.play(p)
        wait_for(r, lambda: r.pattern_seen(name), what=f"pattern {name}")


# ------------------------------------------------------------------ camera

def test_camera_delivers_newest_frames(camera_rig):
    r = camera_rig
    cam = r.dev
    assert isinstance(cam, Camera)
    info = cam.info
    wait_for(r, lambda: cam.latest() is not None, what="a first frame")
    a = cam.latest()
    assert isinstance(a, Frame) and a.gray.dtype == np.uint8 and a.gray.shape == (info.height, info.width)
    wait_for(r, lambda: cam.latest().seq > a.seq, what="a newer frame")
    b = cam.latest()
    assert b.t_ns > a.t_ns
    assert cam.latest().seq >= b.seq          # never an older frame after a newer one


def test_camera_failure_raises(camera_rig):
    _raises_device_error(camera_rig, camera_rig.dev.latest)
