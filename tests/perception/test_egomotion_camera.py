import math

import numpy as np

from hal.interfaces import EncoderSample, GyroSample
from hal.settings import CameraSettings, DriveSettings
from robotapp.perception.camera import CameraModel
from robotapp.perception.egomotion import ComplementaryFilter, Egomotion, mean_rate


def test_forward_motion_of_a_level_camera_is_along_its_axis():
    cam = CameraModel.from_settings(CameraSettings(pitch_down_deg=0.0))
    R, T = cam.relative_motion(0.5, 0.0, 0.0)
    assert np.allclose(R, np.eye(3)) and np.allclose(T, [0, 0, 0.5])


def test_pitched_camera_sees_the_floor_at_its_height():
    cam = CameraModel.from_settings(CameraSettings(pitch_down_deg=10.0, mount_height_m=0.45))
    # the principal ray meets the floor at h / sin(pitch)
    assert math.isclose(float(cam.floor_depth(np.array([0.0]), np.array([0.0]))[0]), 0.45 / math.sin(math.radians(10)), rel_tol=1e-9)
    # above the horizon there is no floor
    assert np.isinf(cam.floor_depth(np.array([0.0]), np.array([-0.5]))[0])


def test_yaw_of_an_offset_camera_moves_it_sideways():
    cam = CameraModel.from_settings(CameraSettings(pitch_down_deg=0.0, mount_x_m=0.2))
    _, T = cam.relative_motion(0.0, 0.0, 0.1)
    # camera ahead of the axle swings left = -X in the camera frame
    assert T[0] < -0.019 and abs(T[1]) < 1e-12


def test_complementary_filter_learns_the_gyro_bias():
    cf = ComplementaryFilter(0.5, 0.05)
    for _ in range(20000):                      # 200 s at 100 Hz standing still, gyro biased
        cf.update(0.01, 0.0, 0.01)
    assert abs(cf.heading_rad) < 0.01
    assert math.isclose(cf.integral, -0.01, abs_tol=1e-3)
    # the raw gyro integral would have drifted 2 rad


def test_odometry_arc():
    drive = DriveSettings(wheel_radius_m=0.05, track_width_m=0.3)
    ego = Egomotion(drive, 0.5, 0.05)
    v, w, dt = 0.5, 0.5, 0.01
    for k in range(101):
        t = k * dt
        s, psi = v * t, w * t
        b = drive.track_width_m / 2
        ego.update(EncoderSample(int(t * 1e9), k + 1, (s - psi * b) / 0.05, (s + psi * b) / 0.05, 0, 0),
                   GyroSample(int(t * 1e9), k + 1, w))
    x, y, psi = ego.pose_at(int(1e9))
    assert math.isclose(psi, 0.5, abs_tol=5e-3)
    # exact arc: radius 1 m
    assert math.isclose(x, math.sin(0.5), abs_tol=2e-3) and math.isclose(y, 1 - math.cos(0.5), abs_tol=2e-3)
    dx, dy, dyaw = ego.motion_between(int(0.5e9), int(1e9))
    assert math.isclose(dyaw, 0.25, abs_tol=5e-3) and dx > 0.24


def test_a_turn_that_speeds_up_is_integrated_without_a_lead():
    """The loop reads the gyro once a tick (30 Hz). Holding the newest rate over the whole
    step would lead the heading by half a step of every change of turn rate: 0.015 rad after
    0.3 s at 3 rad/s^2, which is 4 px at the image's edge. Its samples are linear between them."""
    drive = DriveSettings(wheel_radius_m=0.05, track_width_m=0.3)
    ego = Egomotion(drive, 0.5, 0.05)
    alpha, dt, b = 3.0, 1 / 30, drive.track_width_m / 2
    for k in range(10):
        t = k * dt
        psi = 0.5 * alpha * t * t                 # turning on the spot, faster and faster
        ego.update(EncoderSample(int(round(t * 1e9)), k + 1, -psi * b / 0.05, psi * b / 0.05, 0, 0),
                   GyroSample(int(round(t * 1e9)), k + 1, alpha * t))
    t_end = int(round(9 * dt * 1e9))
    assert math.isclose(ego.pose_at(t_end)[2], 0.5 * alpha * (9 * dt) ** 2, abs_tol=2e-4)
    _, _, dyaw = ego.motion_between(int(round(6 * dt * 1e9)), t_end)     # a three-frame flow span
    assert math.isclose(dyaw, 0.5 * alpha * ((9 * dt) ** 2 - (6 * dt) ** 2), abs_tol=1e-4)
    assert math.isclose(ego.yaw_rate_rps, alpha * 9 * dt, abs_tol=1e-3)   # the rate now, for extrapolation


def test_the_mean_rate_between_two_samples_is_their_line_held_beyond_them():
    g0, g1 = GyroSample(100, 1, 1.0), GyroSample(200, 2, 3.0)
    assert math.isclose(mean_rate(g0, g1, 100, 200), 2.0)
    assert math.isclose(mean_rate(g0, g1, 150, 200), 2.5)
    assert math.isclose(mean_rate(g0, g1, 150, 250), (0.5 * (2.0 + 3.0) * 50 + 3.0 * 50) / 100)
    assert math.isclose(mean_rate(g0, g1, 0, 100), 1.0)
    assert math.isclose(mean_rate(g1, g1, 0, 100), 3.0)
