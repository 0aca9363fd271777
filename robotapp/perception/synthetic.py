"""A textured wall seen by the camera model while the robot moves: exact plane homographies
of a multi-scale texture. For `robotapp bench tick` and for tests whose answer is known (the
wall's depth), without the simulated world."""
from __future__ import annotations

import math

import numpy as np

from robotapp.perception.camera import CameraModel


def texture(height: int, width: int, seed: int = 1) -> np.ndarray:
    """Multi-scale smooth noise: trackable at every scale, not white noise."""
    import cv2
    rng = np.random.default_rng(seed)
    acc = np.zeros((height, width), np.float32)
    # finer octaves at higher resolution, so a VGA view has detail at the pixel scale too
    for octave in range(2, max(8, int(math.log2(width)) - 1)):
        cells = 2 ** octave
        small = rng.standard_normal((max(2, cells * height // width) + 2, cells + 2)).astype(np.float32)
        acc += cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC) / octave ** 0.7
    acc -= acc.min()
    return (acc * (235.0 / max(float(acc.max()), 1e-6)) + 10).astype(np.uint8)


class WallScene:
    """A wall perpendicular to the robot's start heading, `distance_m` ahead of the camera.
    frame(dx, dy, dyaw) renders the view after that robot motion from the start pose."""

    def __init__(self, cam: CameraModel, distance_m: float, seed: int = 1):
        self.cam = cam
        self.distance_m = distance_m
        pad = 2
        self.tex = texture(cam.height * pad, cam.width * pad, seed)
        self.off = np.array([[1, 0, -(cam.width * (pad - 1)) / 2], [0, 1, -(cam.height * (pad - 1)) / 2], [0, 0, 1.0]])
        self.n_c = cam.R_rc.T @ np.array([1.0, 0.0, 0.0])     # wall normal in camera coordinates

    def homography(self, dx: float, dy: float, dyaw: float) -> np.ndarray:
        R_c, T_c = self.cam.relative_motion(dx, dy, dyaw)
        K = self.cam.matrix()
        return K @ R_c.T @ (np.eye(3) - np.outer(T_c, self.n_c) / self.distance_m) @ np.linalg.inv(K)

    def frame(self, dx: float = 0.0, dy: float = 0.0, dyaw: float = 0.0) -> np.ndarray:
        import cv2
        H = self.homography(dx, dy, dyaw) @ self.off
        return cv2.warpPerspective(self.tex, H, (self.cam.width, self.cam.height), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REFLECT)

    def depth_at(self, x_px: np.ndarray, y_px: np.ndarray, dx: float) -> np.ndarray:
        """True Z (optical axis) of the wall at pixels of the view after moving dx straight."""
        xn, yn = self.cam.normalise(x_px, y_px)
        ray = np.stack([xn, yn, np.ones_like(xn)], axis=1)
        dist = self.distance_m - dx
        return dist / (ray @ self.n_c)


def wall_sequence(cam: CameraModel, distance_m: float, speed_mps: float, yaw_rate_rps: float,
                  frames: int, fps: float, seed: int = 1):
    """(t_ns, gray, (x, y, yaw)) of a robot driving an arc toward the wall."""
    scene = WallScene(cam, distance_m, seed)
    out = []
    x = y = yaw = 0.0
    dt = 1.0 / fps
    for k in range(frames):
        out.append((int(k * dt * 1e9), scene.frame(x, y, yaw), (x, y, yaw)))
        x += speed_mps * dt * math.cos(yaw + 0.5 * yaw_rate_rps * dt)
        y += speed_mps * dt * math.sin(yaw + 0.5 * yaw_rate_rps * dt)
        yaw += yaw_rate_rps * dt
    return scene, out
