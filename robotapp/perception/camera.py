"""The camera model: intrinsics, distortion, and where the camera sits on the robot.

Frames: camera C has X right, Y down, Z along the optical axis; robot R (REP 103) has x
forward, y left, z up, origin on the floor under the wheel axle. The camera is pitched down
by `pitch_down_deg` about its X axis and sits at (mount_x_m, mount_y_m, mount_height_m).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from hal.settings import CameraSettings


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class CameraModel:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...]
    mount_m: np.ndarray          # camera centre in the robot frame
    pitch_down_rad: float
    R_rc: np.ndarray             # camera -> robot rotation (columns: camera axes in robot frame)

    @classmethod
    def from_settings(cls, s: CameraSettings) -> "CameraModel":
        th = math.radians(s.pitch_down_deg)
        x_c = np.array([0.0, -1.0, 0.0])
        y_c = np.array([-math.sin(th), 0.0, -math.cos(th)])
        z_c = np.array([math.cos(th), 0.0, -math.sin(th)])
        return cls(s.width, s.height, s.fx_px, s.fy_px, s.cx_px, s.cy_px, tuple(s.distortion),
                   np.array([s.mount_x_m, s.mount_y_m, s.mount_height_m]), th,
                   np.stack([x_c, y_c, z_c], axis=1))

    def scaled(self, width: int, height: int) -> "CameraModel":
        """The same lens at another resolution (bench runs at VGA from a QVGA board)."""
        sx, sy = width / self.width, height / self.height
        return CameraModel(width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                           (self.cy + 0.5) * sy - 0.5, self.distortion, self.mount_m,
                           self.pitch_down_rad, self.R_rc)

    @property
    def height_m(self) -> float:
        return float(self.mount_m[2])

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan((self.width / 2) / self.fx)

    @functools.cached_property
    def down_c(self) -> np.ndarray:
        """The world's down direction in camera coordinates (computed once: it is asked for
        several times a frame)."""
        return self.R_rc.T @ np.array([0.0, 0.0, -1.0])

    @property
    def has_distortion(self) -> bool:
        return any(abs(k) > 0 for k in self.distortion)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    # ------------------------------------------------------------- points
    def undistort_px(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Matched points only (seed 001 section 5.4): distorted pixels -> ideal pinhole pixels."""
        if not self.has_distortion or x.size == 0:
            return x.astype(np.float64), y.astype(np.float64)
        import cv2
        pts = np.stack([x, y], axis=1).astype(np.float64).reshape(-1, 1, 2)
        K = self.matrix()
        out = cv2.undistortPoints(pts, K, np.array(self.distortion, np.float64), P=K).reshape(-1, 2)
        return out[:, 0], out[:, 1]

    def normalise(self, x_px: np.ndarray, y_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (x_px - self.cx) / self.fx, (y_px - self.cy) / self.fy

    def to_px(self, xn: np.ndarray, yn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return xn * self.fx + self.cx, yn * self.fy + self.cy

    # ------------------------------------------------------------- motion
    def relative_motion(self, dx_m: float, dy_m: float, dyaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """Robot motion (dx, dy in the robot frame at the first pose, dyaw CCW) ->
        (R_c, T_c): the second camera's orientation and position in the first camera's
        coordinates, so that a static point P in camera 1 is at R_c.T @ (P - T_c) in camera 2."""
        Rz = rot_z(dyaw_rad)
        t_r = np.array([dx_m, dy_m, 0.0]) + Rz @ self.mount_m - self.mount_m
        return self.R_rc.T @ Rz @ self.R_rc, self.R_rc.T @ t_r

    def camera_to_robot(self, P_c: np.ndarray) -> np.ndarray:
        """(N,3) camera points -> (N,3) robot-frame points."""
        return P_c @ self.R_rc.T + self.mount_m

    def floor_depth(self, xn: np.ndarray, yn: np.ndarray) -> np.ndarray:
        """Depth Z of the floor along each normalised ray; inf above the horizon."""
        d = self.down_c
        denom = xn * d[0] + yn * d[1] + d[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(denom > 1e-6, self.height_m / denom, np.inf)
