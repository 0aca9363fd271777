"""Synthetic scenes with known answers: 3D points seen by the camera model before and after a
known robot motion (the true projection, not the formulas under test)."""
from __future__ import annotations

import numpy as np

from hal.settings import CameraSettings
from robotapp.perception.camera import CameraModel
from robotapp.perception.trackers import FlowField


def camera(**kw) -> CameraModel:
    return CameraModel.from_settings(CameraSettings(**kw))


def project(cam: CameraModel, P_c: np.ndarray):
    return cam.fx * P_c[:, 0] / P_c[:, 2] + cam.cx, cam.fy * P_c[:, 1] / P_c[:, 2] + cam.cy


def robot_points_to_cam(cam: CameraModel, P_r: np.ndarray) -> np.ndarray:
    return (P_r - cam.mount_m) @ cam.R_rc


def flow_of(cam: CameraModel, P_r: np.ndarray, dx: float, dy: float, dyaw: float, dt_s: float = 1 / 30,
            noise_px: float = 0.0, seed: int = 0):
    """Points given in the robot frame at the first pose; the field and true Z at frame 2."""
    R_c, T_c = cam.relative_motion(dx, dy, dyaw)
    P0 = robot_points_to_cam(cam, P_r)
    P1 = (P0 - T_c) @ R_c
    x0, y0 = project(cam, P0)
    x1, y1 = project(cam, P1)
    rng = np.random.default_rng(seed)
    x1 = x1 + rng.normal(0, noise_px, x1.size) if noise_px else x1
    y1 = y1 + rng.normal(0, noise_px, y1.size) if noise_px else y1
    inside = (P0[:, 2] > 0.1) & (P1[:, 2] > 0.1) & (x0 >= 0) & (x0 < cam.width) & (y0 >= 0) & (y0 < cam.height) \
        & (x1 >= 0) & (x1 < cam.width) & (y1 >= 0) & (y1 < cam.height)
    f = FlowField(x0[inside], y0[inside], x1[inside], y1[inside], np.ones(int(inside.sum())), 0, int(dt_s * 1e9))
    return f, P1[inside, 2], R_c, T_c


def wall_points(x_m: float, y_range, z_range, n: int, seed: int = 1) -> np.ndarray:
    """Points on a wall facing the robot at distance x_m (robot frame)."""
    rng = np.random.default_rng(seed)
    return np.stack([np.full(n, x_m), rng.uniform(*y_range, n), rng.uniform(*z_range, n)], axis=1)


def side_wall_points(y_m: float, x_range, z_range, n: int, seed: int = 2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(*x_range, n), np.full(n, y_m), rng.uniform(*z_range, n)], axis=1)


def floor_points(x_range, y_range, n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(*x_range, n), rng.uniform(*y_range, n), np.zeros(n)], axis=1)
