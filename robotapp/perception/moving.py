"""Moving objects from a moving robot: seed 004 (Romero-Cano and Nieto, stereo-based motion
detection and tracking from a moving platform), adapted to a guide robot on a floor.

Per frame (current image `gray`, previous `prev_gray`, robot motion between them):

1. Measured flow, dense, backward (current -> previous) so that mask, depth and blobs are
   all in the current image: OpenCV DIS or Farneback (`flow_method`).
2. Depth of the current image, as inverse depth rho = 1/Z (camera z):
   - stereo (seed 004's set-up): SGBM on the left/right pair, sigma_Z = Z^2 sigma_d / (B f),
     i.e. a constant sigma_rho = sigma_d / (B f);
   - an optional dense depth map from elsewhere (DepthInput), with its sigma;
   - otherwise the ground plane (camera height and pitch) for floor pixels, and for pixels
     that are not floor a *ground-contact bound*: a static thing seen above the floor contact
     of its image column is at that contact or behind it, rho in [0, rho_contact]. The static
     prediction is then a segment of the epipolar line (x(rho) is the projection of
     R x + rho t, a line), and the gate asks for the nearest point of that segment. A crossing
     person violates the epipolar direction; an approaching one looks nearer than its own
     floor contact; both fail the gate. (A receding object can hide as a farther static one:
     a monocular limit, and no threat.)
3. Predicted flow of the static world, eq. 1 (x' ~ K R K^-1 x + K t / Z, with the mount and
   the robot's arc motion), and its covariance, eq. 2: Sigma_p = J_p P_a J_p^T with the
   quantisation of the pixel, the egomotion (v, omega and an attitude jitter of pitch/roll)
   and the depth; J_p by central differences of eq. 1 itself.
4. Measured-flow covariance, eq. 9 (Simoncelli): Sigma_v = [sum_w fs fs^T / (s1 |fs|^2 + s2)
   + Rp^-1]^-1 from the image gradients of the current frame, plus a floor for the flow
   method's own error.
5. Mahalanobis distance d^2 = r^T (Sigma_p + Sigma_v)^-1 r, gated by the chi-squared test at
   alpha = 0.1 (lambda = 4.6 for two dof): d^2 > lambda is a moving pixel.
6. Regions of interest (II.E): the 3-D points of the pixels in the robot frame; pixels on the
   floor are no objects; a polar grid of the floor; cells holding a point taller than
   `tall_height_m` are tall structure and removed; beyond `max_range_m` removed.
7. Moving pixels -> opening -> connected blobs (min area) -> a position on the floor each
   (robot frame, with a covariance) -> blobs closer than `merge_distance_m` merged.
8. Tracking (tracking.py): a constant-velocity Kalman filter per object in the robot frame,
   Hungarian assignment on Mahalanobis cost with a gate, confirmed after three detections.
9. For guidance: `assess_tracks` gives each confirmed track the time to closest approach,
   the closest distance, whether it is on a collision course, and a message label.

The Track the simulator scores (robot.last_percept.tracks), see tracking.Track:

    Track(id: int, confirmed: bool, position_m: (x, y), velocity_mps: (vx, vy), ...)

position_m is the object's centre on the floor in the robot frame (REP 103: x forward, y left)
of the frame the result belongs to; velocity_mps is its velocity over the ground in the same
axes (a person standing still reads ~0 while the robot drives). Scoring (proposed to the sim):
per camera frame, Hungarian-match the confirmed tracks to the sim's people (true centre in
the robot frame at that frame's capture time) on Euclidean floor distance with a gate of
0.8 m; a confirmed track matched to any person, at any range, is a true positive, an
unmatched one a false positive: precision = TP / (TP + FP) over all frames. A person counts
for recall if, at some frame, it is moving (> 0.2 m/s), within 5 m, and in view (its centre
inside the horizontal field of view); recall = such people matched at least once / such
people; frame_recall = (person, frame) pairs in that condition that are matched / all pairs.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from hal.schema import setting
from robotapp.perception.tracking import Measurement, MultiTracker, Track, TrackerParams, egomotion_transform

__all__ = ["MovingParams", "Egomotion", "DepthInput", "Blob", "MovingResult", "MovingObjectDetector",
           "Track", "Encounter", "EncounterParams", "assess_tracks", "CHI2_2DOF_ALPHA_0_1"]

CHI2_2DOF_ALPHA_0_1 = 4.605  # inverse chi-squared cdf at 0.9, two dof (seed 004: lambda = 4.6)

FLOW_METHODS = ("dis_ultrafast", "dis_fast", "dis_medium", "farneback")


@dataclass(frozen=True)
class MovingParams:
    """Tunables of the moving-object detector ([perception.moving] of a board file)."""
    enabled: bool = setting(True, doc="run moving-object detection")
    flow_method: Literal["dis_ultrafast", "dis_fast", "dis_medium", "farneback"] = setting(
        "dis_fast", doc="dense flow source in the region of interest")
    scale: float = setting(1.0, gt=0.1, le=1.0, doc="work on images resized by this factor (cost)")
    frame_stride: int = setting(3, ge=1, le=10, doc="flow between a frame and the one this many before (parallax)")
    gate_chi2: float = setting(CHI2_2DOF_ALPHA_0_1, gt=0, doc="lambda: chi-squared gate on d^2 (alpha = 0.1, 2 dof)")
    quantisation_sigma_px: float = setting(0.29, ge=0, doc="pixel quantisation, 1/sqrt(12) px (eq. 2 sigma_x, sigma_y)")
    v_sigma_mps: float = setting(0.05, ge=0, doc="egomotion speed sigma when the egomotion gives none")
    omega_sigma_rps: float = setting(0.01, ge=0, doc="egomotion yaw-rate sigma when the egomotion gives none")
    attitude_sigma_rad: float = setting(0.0005, ge=0, doc="unmodelled pitch/roll change per frame (eq. 2 sigma_R)")
    grad_sigma1: float = setting(0.08, ge=0, doc="eq. 9 sigma_1: flow-error variance per pixel, px^2")
    grad_sigma2: float = setting(4.0, gt=0, doc="eq. 9 sigma_2: temporal-derivative noise variance, grey^2")
    prior_sigma_px: float = setting(6.0, gt=0, doc="eq. 9 R_p: prior sigma of the flow, px")
    grad_window_px: int = setting(7, ge=3, doc="eq. 9 summation window, px (odd)")
    flow_sigma_floor_px: float = setting(0.12, ge=0, doc="least sigma of the measured flow (method error)")
    flow_sigma_rel: float = setting(0.05, ge=0, doc="sigma of the measured flow per px of flow (method error)")
    disparity_sigma_px: float = setting(0.5, gt=0, doc="stereo disparity sigma (sigma_Z = Z^2 sigma_d / (B f))")
    sgbm_num_disparities: int = setting(48, ge=16, doc="SGBM disparity range, a multiple of 16")
    sgbm_block_size: int = setting(5, ge=3, doc="SGBM block, odd")
    floor_sigma_rel: float = setting(0.03, ge=0, doc="relative depth sigma of the ground-plane model")
    contact_gate_chi2: float = setting(9.21, gt=0, doc="d^2 above which a pixel is not floor (alpha = 0.01)")
    contact_run_px: int = setting(6, ge=1, doc="rows of non-floor in a column that make a floor contact")
    contact_margin_px: int = setting(3, ge=0, doc="the contact bound is taken this many rows lower (nearer)")
    contact_tolerance: float = setting(0.1, ge=0, doc="relative slack on the contact's inverse depth")
    floor_height_m: float = setting(0.08, ge=0, doc="points below this height are floor, never objects")
    tall_height_m: float = setting(2.5, gt=0, doc="II.E: a polar cell with a point above this is tall structure")
    polar_sector_deg: float = setting(4.0, gt=0, doc="II.E polar grid: sector width")
    polar_range_step_m: float = setting(0.5, gt=0, doc="II.E polar grid: range step")
    max_range_m: float = setting(10.0, gt=0, doc="ignore points beyond this range")
    border_px: int = setting(6, ge=0, doc="image border without trusted flow")
    min_blob_area_px: int = setting(40, ge=1, doc="least blob area (at scale 1)")
    merge_distance_m: float = setting(0.6, ge=0, doc="blobs closer than this on the floor are one object")
    object_depth_offset_m: float = setting(0.15, ge=0, doc="from the seen surface back to the object's centre")
    range_sigma_rel: float = setting(0.08, ge=0, doc="relative range sigma of a blob position")
    range_sigma_m: float = setting(0.05, ge=0, doc="absolute range sigma of a blob position")
    tracker: TrackerParams = field(default_factory=TrackerParams)

    def __post_init__(self):
        if self.sgbm_num_disparities % 16:
            raise ValueError("moving.sgbm_num_disparities must be a multiple of 16")
        if self.sgbm_block_size % 2 == 0 or self.grad_window_px % 2 == 0:
            raise ValueError("moving.sgbm_block_size and moving.grad_window_px must be odd")


@dataclass(frozen=True)
class Egomotion:
    """Robot motion from the previous frame to the current one, robot frame, with sigmas."""
    v_mps: float
    omega_rps: float
    dt_s: float
    v_sigma_mps: float | None = None
    omega_sigma_rps: float | None = None

    @classmethod
    def of(cls, value) -> "Egomotion":
        if isinstance(value, Egomotion):
            return value
        return cls(*value)


@dataclass(frozen=True)
class PlanarMotion:
    """The current robot pose in an earlier robot frame, and the time and sigmas of the way."""
    x_m: float
    y_m: float
    yaw_rad: float
    dt_s: float
    along_sigma_m: float       # sigma of the travelled distance
    yaw_sigma_rad: float

    @classmethod
    def compose(cls, egos: list["Egomotion"], v_sigma_default: float, w_sigma_default: float) -> "PlanarMotion":
        """Chain per-frame arcs, oldest first; sigmas add as independent per-frame errors."""
        x = y = yaw = 0.0
        dt = vs = ws = 0.0
        for e in egos:
            R2, t2 = egomotion_transform(e.v_mps, e.omega_rps, e.dt_s)
            c, s = math.cos(yaw), math.sin(yaw)
            x, y = x + c * t2[0] - s * t2[1], y + s * t2[0] + c * t2[1]
            yaw += e.omega_rps * e.dt_s
            dt += e.dt_s
            sv = v_sigma_default if e.v_sigma_mps is None else e.v_sigma_mps
            sw = w_sigma_default if e.omega_sigma_rps is None else e.omega_sigma_rps
            vs += (sv * e.dt_s) ** 2
            ws += (sw * e.dt_s) ** 2
        return cls(x, y, yaw, dt, math.sqrt(vs), math.sqrt(ws))

    def perturbed(self, d_along_m: float = 0.0, d_yaw_rad: float = 0.0) -> "PlanarMotion":
        heading = self.yaw_rad / 2
        return PlanarMotion(self.x_m + d_along_m * math.cos(heading), self.y_m + d_along_m * math.sin(heading),
                            self.yaw_rad + d_yaw_rad, self.dt_s, self.along_sigma_m, self.yaw_sigma_rad)


@dataclass(frozen=True)
class DepthInput:
    """A dense camera-z depth map of the current image (NaN or <= 0 where unknown), with its
    sigma (a map or one number, m). A sparse depth goes in as NaN everywhere else.
    Mind: a depth derived from this same flow under a static-world assumption makes every
    radial motion look static; the ground-contact bound needs no such depth."""
    depth_m: np.ndarray
    sigma_m: np.ndarray | float


@dataclass(frozen=True)
class Blob:
    """A group of moving pixels. bbox (x0, y0, x1, y1) inclusive, px of the input image."""
    area_px: int
    bbox_px: tuple[int, int, int, int]
    centroid_px: tuple[float, float]
    position_m: tuple[float, float]
    position_cov_m2: np.ndarray
    mean_d2: float


@dataclass
class MovingResult:
    mask: np.ndarray                 # bool, moving pixels (work resolution)
    blobs: list[Blob]
    tracks: list[Track]              # every live track; `confirmed` tells which to report
    d2: np.ndarray | None = None     # Mahalanobis distance per pixel (work resolution)
    roi: np.ndarray | None = None    # bool, region of interest
    scale: float = 1.0

    @property
    def confirmed(self) -> list[Track]:
        return [t for t in self.tracks if t.confirmed]


# ------------------------------------------------------------------ geometry

def _rot_robot_from_camera(pitch_down_rad: float) -> np.ndarray:
    s, c = math.sin(pitch_down_rad), math.cos(pitch_down_rad)
    # columns: camera x (right), y (down), z (optical axis), in robot axes (x fwd, y left, z up)
    return np.array([[0.0, -s, c], [-1.0, 0.0, 0.0], [0.0, -c, -s]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


class CameraGeometry:
    """Pinhole with the mount: per-pixel rays, the floor, projection (with distortion)."""

    def __init__(self, camera_info, camera_settings, scale: float = 1.0):
        self.width = int(round(camera_info.width * scale))
        self.height = int(round(camera_info.height * scale))
        sx = self.width / camera_info.width
        sy = self.height / camera_info.height
        self.fx, self.fy = camera_info.fx * sx, camera_info.fy * sy
        self.cx = (camera_info.cx + 0.5) * sx - 0.5
        self.cy = (camera_info.cy + 0.5) * sy - 0.5
        self.dist = np.asarray(tuple(camera_info.distortion) + (0.0,) * 5, dtype=np.float64)[:5]
        self.baseline_m = camera_info.baseline_m
        self.R_rc = _rot_robot_from_camera(math.radians(camera_settings.pitch_down_deg))
        self.R_cr = self.R_rc.T
        self.mount_m = np.array([camera_settings.mount_x_m, camera_settings.mount_y_m,
                                 camera_settings.mount_height_m])
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        self.u, self.v = u, v
        if np.any(self.dist != 0):
            K = np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])
            pts = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
            n = cv2.undistortPoints(pts, K, self.dist).reshape(self.height, self.width, 2)
            self.xn, self.yn = n[..., 0], n[..., 1]
        else:
            self.xn, self.yn = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        # ray directions (camera z = 1) in robot axes
        R = self.R_rc
        self.ray_r = [R[i, 0] * self.xn + R[i, 1] * self.yn + R[i, 2] for i in range(3)]
        h = self.mount_m[2]
        # inverse camera-z depth of the floor along each ray (0 at and above the horizon)
        self.rho_floor = np.maximum(-self.ray_r[2] / h, 0.0)

    def project(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera coordinates (any common scale, Z > 0) -> pixel (u, v), with distortion."""
        x = X / Z
        y = Y / Z
        if np.any(self.dist != 0):
            k1, k2, p1, p2, k3 = self.dist
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            x, y = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                    y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
        return self.fx * x + self.cx, self.fy * y + self.cy

    def points_robot(self, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Robot-frame points of every pixel at inverse depth rho (> 0)."""
        z = 1.0 / np.maximum(rho, 1e-6)
        return tuple(self.mount_m[i] + self.ray_r[i] * z for i in range(3))

    def floor_point(self, u: float, v: float) -> tuple[float, float] | None:
        """Robot-frame (x, y) where the ray of pixel (u, v) meets the floor."""
        ui = int(np.clip(round(u), 0, self.width - 1))
        vi = int(np.clip(round(v), 0, self.height - 1))
        rho = self.rho_floor[vi, ui]
        if rho <= 0:
            return None
        return (float(self.mount_m[0] + self.ray_r[0][vi, ui] / rho),
                float(self.mount_m[1] + self.ray_r[1][vi, ui] / rho))

    def camera_motion(self, motion: "PlanarMotion", d_pitch: float = 0.0, d_roll: float = 0.0):
        """(R, t) taking a point from the current camera frame to the previous one, for the
        robot's planar motion (the current robot pose in the previous robot frame)."""
        Rz = _rz(motion.yaw_rad)
        t_r = np.array([motion.x_m, motion.y_m, 0.0])
        R = self.R_cr @ Rz @ self.R_rc
        t = self.R_cr @ (Rz @ self.mount_m + t_r - self.mount_m)
        if d_pitch or d_roll:
            Ra = _rx(d_pitch) @ np.array([[math.cos(d_roll), -math.sin(d_roll), 0],
                                          [math.sin(d_roll), math.cos(d_roll), 0], [0, 0, 1.0]])
            R, t = Ra @ R, Ra @ t
        return R, t

    def predict(self, R: np.ndarray, t: np.ndarray, rho: np.ndarray, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 1: where a static pixel of the current image at inverse depth rho was in the
        previous one (homogeneous: R x + rho t, exact also at rho = 0, the horizon).
        step > 1: on the grid of every step-th pixel (rho a scalar or of that grid)."""
        xn, yn = (self.xn, self.yn) if step == 1 else (self.xn[::step, ::step], self.yn[::step, ::step])
        a = [R[i, 0] * xn + R[i, 1] * yn + R[i, 2] + rho * t[i] for i in range(3)]
        az = np.maximum(a[2], 1e-6)   # a point behind the previous camera: far off, flagged by d^2
        return self.project(a[0], a[1], az)

    def d_predict_d_rho(self, R: np.ndarray, t: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """d(u', v')/d rho of eq. 1, analytic (pinhole part; distortion changes it little)."""
        xn, yn = self.xn, self.yn
        a = [R[i, 0] * xn + R[i, 1] * yn + R[i, 2] + rho * t[i] for i in range(3)]
        az = np.maximum(a[2], 1e-6)
        iz2 = 1.0 / (az * az)
        return (self.fx * (t[0] * az - a[0] * t[2]) * iz2, self.fy * (t[1] * az - a[1] * t[2]) * iz2)


# ------------------------------------------------------------------ the detector

def _sym2_inv(a, b, c):
    """Inverse of [[a, b], [b, c]] elementwise: (a', b', c'), det."""
    det = a * c - b * b
    det = np.maximum(det, 1e-12)
    return c / det, -b / det, a / det, det


class MovingObjectDetector:
    """See the module docstring. One instance per camera; not thread-safe."""

    def __init__(self, camera_info, camera_settings, params: MovingParams | None = None):
        self.p = params or MovingParams()
        self.info = camera_info
        self.geom = CameraGeometry(camera_info, camera_settings, self.p.scale)
        self.tracker = MultiTracker(self.p.tracker)
        self.stereo = bool(getattr(camera_info, "stereo", False)) and camera_info.baseline_m > 0
        self._flow = self._make_flow(self.p.flow_method)
        self._sgbm = None
        g = self.geom
        self._border = np.zeros((g.height, g.width), bool)
        b = int(round(self.p.border_px * self.p.scale))
        self._border[b:g.height - b, b:g.width - b] = True
        self._row = np.arange(g.height)[:, None].repeat(g.width, 1)
        self._boxes: dict[int, tuple[int, int, int, int]] = {}
        self._history: collections.deque = collections.deque(maxlen=self.p.frame_stride + 1)

    # -------------------------------------------------------------- sources
    @staticmethod
    def _make_flow(method: str):
        if method not in FLOW_METHODS:
            raise ValueError(f"moving.flow_method: expected one of {FLOW_METHODS}, got {method!r}")
        if method == "farneback":
            return None
        preset = {"dis_ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
                  "dis_fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
                  "dis_medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[method]
        dis = cv2.DISOpticalFlow_create(preset)
        return dis

    def measured_flow(self, gray: np.ndarray, prev_gray: np.ndarray) -> np.ndarray:
        """Backward flow: at each pixel of gray, the displacement to where it was in prev."""
        if self._flow is None:
            return cv2.calcOpticalFlowFarneback(gray, prev_gray, None, 0.5, 3, 13, 3, 5, 1.1, 0)
        return self._flow.calc(gray, prev_gray, None)

    def stereo_inverse_depth(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """SGBM disparity of the left image -> camera-z inverse depth, NaN where unmatched."""
        if self._sgbm is None:
            bs = self.p.sgbm_block_size
            nd = max(16, int(round(self.p.sgbm_num_disparities * self.p.scale / 16)) * 16)
            self._sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=bs,
                                               P1=8 * bs * bs, P2=32 * bs * bs, disp12MaxDiff=1,
                                               uniquenessRatio=10, speckleWindowSize=60, speckleRange=2,
                                               mode=cv2.STEREO_SGBM_MODE_SGBM)
        disp = self._sgbm.compute(left, right).astype(np.float32) / 16.0
        fb = self.geom.fx * self.geom.baseline_m
        rho = np.where(disp > 0.5, disp / fb, np.nan)
        return rho

    def gradient_covariance(self, gray: np.ndarray):
        """Eq. 9: the measured flow's covariance from the gradients (a, b, c of [[a, b], [b, c]])."""
        p = self.p
        g = cv2.GaussianBlur(gray.astype(np.float32), (3, 3), 0.8)
        ix = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        iy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        w = 1.0 / (p.grad_sigma1 * (ix * ix + iy * iy) + p.grad_sigma2)
        k = (p.grad_window_px, p.grad_window_px)
        sxx = cv2.boxFilter(w * ix * ix, -1, k, normalize=False).astype(np.float64)
        sxy = cv2.boxFilter(w * ix * iy, -1, k, normalize=False).astype(np.float64)
        syy = cv2.boxFilter(w * iy * iy, -1, k, normalize=False).astype(np.float64)
        rp = 1.0 / p.prior_sigma_px ** 2
        a, b, c, _ = _sym2_inv(sxx + rp, sxy, syy + rp)
        f2 = p.flow_sigma_floor_px ** 2
        return a + f2, b, c + f2

    # -------------------------------------------------------------- the frame
    def update(self, prev_gray: np.ndarray | None, gray: np.ndarray, egomotion, depth: DepthInput | None = None,
               right_gray: np.ndarray | None = None) -> MovingResult:
        """Detect and track moving objects in `gray` given the robot's motion since the frame
        before it. Call once per camera frame, in order.

        prev_gray: the frame before `gray`; only read when the detector holds no history (the
        first call, after reset()): the detector keeps the last `frame_stride` frames itself
        and measures the flow over that many frames (more parallax than one frame gives).
        egomotion: Egomotion or (v_mps, omega_rps, dt_s[, v_sigma_mps, omega_sigma_rps]),
        the robot's motion from the previous frame to this one.
        depth: optional DepthInput for the current image; right_gray: the right image of the
        current stereo pair (used when the camera is stereo)."""
        p, g = self.p, self.geom
        ego = Egomotion.of(egomotion)
        sv = p.v_sigma_mps if ego.v_sigma_mps is None else ego.v_sigma_mps
        sw = p.omega_sigma_rps if ego.omega_sigma_rps is None else ego.omega_sigma_rps
        gray = self._resize(gray)
        right_gray = self._resize(right_gray)
        if not self._history:
            if prev_gray is None:
                raise ValueError("MovingObjectDetector.update: prev_gray is needed on the first call")
            self._history.append((self._resize(prev_gray), None))
        self._history.append((gray, ego))
        frames = list(self._history)
        base = frames[0][0]
        motion = PlanarMotion.compose([e for _, e in frames[1:]], p.v_sigma_mps, p.omega_sigma_rps)
        self.tracker.predict(ego.dt_s, ego.v_mps, ego.omega_rps, sv, sw)
        if len(frames) <= 1:
            return MovingResult(mask=np.zeros((g.height, g.width), bool), blobs=[], tracks=self.tracker.update([]),
                                scale=p.scale)
        flow = self.measured_flow(gray, base)
        mu = g.u + flow[..., 0]
        mv = g.v + flow[..., 1]
        ca, cb, cc = self.gradient_covariance(gray)
        # quantisation (eq. 2 sigma_x, sigma_y) and the flow method's error growing with the flow
        q2 = p.quantisation_sigma_px ** 2 + (p.flow_sigma_rel ** 2) * (flow[..., 0] ** 2 + flow[..., 1] ** 2)
        ca, cc = ca + q2, cc + q2
        R, t = g.camera_motion(motion)
        jac = self._ego_jacobians(motion)

        # Gaussian depth (stereo or given), NaN where unknown
        rho_g = np.full((g.height, g.width), np.nan)
        srho_g = np.zeros((g.height, g.width))
        if self.stereo and right_gray is not None:
            rho_g = self.stereo_inverse_depth(gray, right_gray)
            srho_g[:] = p.disparity_sigma_px / (g.fx * g.baseline_m)
        if depth is not None:
            z = np.asarray(depth.depth_m, dtype=np.float64)
            if p.scale != 1.0:
                z = cv2.resize(z, (g.width, g.height), interpolation=cv2.INTER_NEAREST)
            sz = np.broadcast_to(np.asarray(depth.sigma_m, dtype=np.float64), z.shape)
            if p.scale != 1.0 and sz.ndim == 2 and sz.shape != (g.height, g.width):
                sz = cv2.resize(np.ascontiguousarray(sz), (g.width, g.height), interpolation=cv2.INTER_NEAREST)
            ok = np.isfinite(z) & (z > 0) & ~np.isfinite(rho_g)
            rho_g = np.where(ok, 1.0 / np.where(ok, z, 1.0), rho_g)
            srho_g = np.where(ok, sz / np.where(ok, z, 1.0) ** 2, srho_g)
        known = np.isfinite(rho_g)

        # ground plane and the ground-contact bound (pixels of no known depth)
        rho_f = g.rho_floor
        pf_u, pf_v = g.predict(R, t, rho_f)
        d2_floor = self._gate_point(mu - pf_u, mv - pf_v, ca, cb, cc, jac, R, t, rho_f,
                                    p.floor_sigma_rel * rho_f)
        off_floor = (d2_floor > p.contact_gate_chi2) | (rho_f <= 0)
        run = p.contact_run_px
        if run > 1:
            # a contact is the bottom of `run` consecutive off-floor rows
            kernel = np.ones((run, 1), np.uint8)
            off_run = cv2.erode(off_floor.astype(np.uint8), kernel, anchor=(0, run - 1),
                                borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)
        else:
            off_run = off_floor
        contact_row = np.where(off_run, self._row, -1).max(axis=0)        # per column, -1: none
        below = self._row > contact_row[None, :]
        bound_row = np.clip(contact_row + p.contact_margin_px, 0, g.height - 1)
        cols = np.arange(g.width)
        rho_contact = rho_f[np.clip(contact_row, 0, g.height - 1), cols]    # for positions
        rho_bound = rho_f[bound_row, cols] * (1 + p.contact_tolerance)
        # neighbouring columns share the nearest contact: object edges are ragged
        rho_bound = cv2.dilate(rho_bound[None, :].astype(np.float32), np.ones((1, 5), np.uint8))[0]
        rho_lo = np.where(known, rho_g, np.where(below, rho_f, 0.0))
        rho_hi = np.where(known, rho_g, np.where(below, rho_f, rho_bound[None, :]))
        srho = np.where(known, srho_g, np.where(below, p.floor_sigma_rel * rho_f, 0.0))

        d2 = self._gate_segment(mu, mv, ca, cb, cc, jac, R, t, rho_lo, rho_hi, srho)

        # regions of interest (II.E), on the nearest depth each pixel can have
        X, Y, Z = g.points_robot(rho_hi)
        rng_xy = np.hypot(X, Y)
        roi = self._border & (rho_hi > 0) & (Z > p.floor_height_m) & (rng_xy < p.max_range_m)
        roi &= ~self._tall_cells(X, Y, Z, rho_hi > 0)
        mask = roi & (d2 > p.gate_chi2)
        mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)

        self.debug = dict(d2_floor=d2_floor, off_floor=off_floor, contact_row=contact_row, rho_hi=rho_hi,
                          flow=flow, cov=(ca, cb, cc))
        blobs = self._blobs(mask, d2, known, rho_g, rho_contact, d2_floor)
        meas = [Measurement(b.position_m, b.position_cov_m2, i) for i, b in enumerate(blobs)]
        tracks = self.tracker.update(meas)
        for tr in tracks:
            if tr.blob_index >= 0:
                self._boxes[tr.id] = blobs[tr.blob_index].bbox_px
        live = {tr.id for tr in tracks}
        self._boxes = {i: b for i, b in self._boxes.items() if i in live}
        tracks = [dataclasses.replace(tr, bbox_px=self._boxes.get(tr.id)) for tr in tracks]
        return MovingResult(mask=mask, blobs=blobs, tracks=tracks, d2=d2, roi=roi, scale=p.scale)

    # -------------------------------------------------------------- eq. 2, eq. 10
    def _ego_jacobians(self, motion: PlanarMotion):
        """Eq. 2's J_p over the egomotion (distance, yaw, pitch and roll jitter), times each
        sigma, as J(rho) = J0 + rho J1: rotations move a pixel alike at every depth, the
        translation in proportion to rho. Computed on a coarse grid (the fields are smooth
        in the pixel) and interpolated: [(ju0, jv0, ju1, jv1), ...] at full resolution."""
        g, p = self.geom, self.p
        step = 4
        att = p.attitude_sigma_rad * math.sqrt(max(1, round(motion.dt_s * self.info.fps)))
        rho_ref = 1.0   # 1 m: the scale of the translation term
        out = []
        for name, sigma in (("along", motion.along_sigma_m), ("yaw", motion.yaw_sigma_rad),
                            ("pitch", att), ("roll", att)):
            if sigma <= 0:
                continue
            h = max(sigma, 1e-4)
            js = []
            for rho in (0.0, rho_ref):
                pm = []
                for sgn in (1, -1):
                    if name == "along":
                        Rk, tk = g.camera_motion(motion.perturbed(d_along_m=sgn * h))
                    elif name == "yaw":
                        Rk, tk = g.camera_motion(motion.perturbed(d_yaw_rad=sgn * h))
                    elif name == "pitch":
                        Rk, tk = g.camera_motion(motion, d_pitch=sgn * h)
                    else:
                        Rk, tk = g.camera_motion(motion, d_roll=sgn * h)
                    pm.append(g.predict(Rk, tk, rho, step=step))
                js.append(((pm[0][0] - pm[1][0]) * (sigma / (2 * h)), (pm[0][1] - pm[1][1]) * (sigma / (2 * h))))
            ju0, jv0 = js[0]
            ju1, jv1 = (js[1][0] - ju0) / rho_ref, (js[1][1] - jv0) / rho_ref
            size = (g.width, g.height)
            out.append(tuple(self._upsample(m, step, size) for m in (ju0, jv0, ju1, jv1)))
        return out

    @staticmethod
    def _upsample(m: np.ndarray, step: int, size: tuple[int, int]) -> np.ndarray:
        # coarse sample i sits at full pixel step * i: map by an affine warp, not a plain resize
        M = np.array([[1.0 / step, 0, 0], [0, 1.0 / step, 0]])
        return cv2.warpAffine(m.astype(np.float32), M, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE)

    def _covariance(self, ca, cb, cc, jac, R, t, rho, srho):
        """C = Sigma_v + Sigma_p (eq. 2: egomotion and depth terms) at inverse depth rho."""
        a, b, c = ca, cb, cc
        for ju0, jv0, ju1, jv1 in jac:
            ju, jv = ju0 + rho * ju1, jv0 + rho * jv1
            a, b, c = a + ju * ju, b + ju * jv, c + jv * jv
        du, dv = self.geom.d_predict_d_rho(R, t, rho)
        du, dv = du * srho, dv * srho
        return a + du * du, b + du * dv, c + dv * dv

    def _gate_point(self, ru, rv, ca, cb, cc, jac, R, t, rho, srho):
        ia, ib, ic, _ = _sym2_inv(*self._covariance(ca, cb, cc, jac, R, t, rho, srho))
        return ia * ru * ru + 2 * ib * ru * rv + ic * rv * rv

    def _gate_segment(self, mu, mv, ca, cb, cc, jac, R, t, rho_lo, rho_hi, srho):
        """Eq. 10 against the nearest static prediction: the segment x(rho), rho in [lo, hi]
        (a point where the depth is known), in the metric of C = Sigma_p + Sigma_v."""
        g = self.geom
        rho_mid = 0.5 * (rho_lo + rho_hi)
        ia, ib, ic, _ = _sym2_inv(*self._covariance(ca, cb, cc, jac, R, t, rho_mid, srho))
        u0, v0 = g.predict(R, t, rho_lo)
        u1, v1 = g.predict(R, t, rho_hi)
        su, sv_ = u1 - u0, v1 - v0
        ru, rv = mu - u0, mv - v0
        num = ia * ru * su + ib * (ru * sv_ + rv * su) + ic * rv * sv_
        den = ia * su * su + 2 * ib * su * sv_ + ic * sv_ * sv_
        s = np.clip(num / np.maximum(den, 1e-12), 0.0, 1.0)
        ru, rv = ru - s * su, rv - s * sv_
        return ia * ru * ru + 2 * ib * ru * rv + ic * rv * rv

    # -------------------------------------------------------------- II.E and blobs
    def _tall_cells(self, X, Y, Z, valid):
        """II.E: polar cells of the floor holding a point above tall_height_m."""
        p = self.p
        ang = np.degrees(np.arctan2(Y, X))
        rng = np.hypot(X, Y)
        n_sec = int(math.ceil(360.0 / p.polar_sector_deg))
        n_rng = int(math.ceil(p.max_range_m / p.polar_range_step_m)) + 1
        sec = np.clip(((ang + 180.0) / p.polar_sector_deg).astype(np.int64), 0, n_sec - 1)
        rb = np.clip((rng / p.polar_range_step_m).astype(np.int64), 0, n_rng - 1)
        cell = sec * n_rng + rb
        tall = np.zeros(n_sec * n_rng, bool)
        hit = valid & (Z > p.tall_height_m)
        tall[cell[hit]] = True
        return tall[cell]

    def _blobs(self, mask, d2, known, rho_g, rho_contact, d2_floor=None) -> list[Blob]:
        p, g = self.p, self.geom
        n, labels, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        min_area = max(1, int(round(p.min_blob_area_px * p.scale * p.scale)))
        inv = 1.0 / p.scale
        raw = []
        for k in range(1, n):
            area = int(stats[k, cv2.CC_STAT_AREA])
            if area < min_area:
                continue
            ys, xs = np.nonzero(labels == k)
            uc = float(np.median(xs))
            kn = known[ys, xs]
            pos = None
            if kn.sum() >= max(5, area // 4):
                # stereo / given depth: the median 3-D point of the blob
                rho = float(np.median(rho_g[ys, xs][kn]))
                if rho > 0:
                    vi = int(np.median(ys))
                    ui = int(round(uc))
                    z = 1.0 / rho
                    pos = (g.mount_m[0] + g.ray_r[0][vi, ui] * z, g.mount_m[1] + g.ray_r[1][vi, ui] * z)
            if pos is None and d2_floor is not None:
                # monocular: where the blob meets the floor. The flow smooths the object's step
                # into the floor below it; the edge of a blurred step is at half its height,
                # a quarter of the peak in d^2 (quadratic in the flow deviation), per column.
                x0b, wb = int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_WIDTH])
                y0b = int(stats[k, cv2.CC_STAT_TOP])
                y1b = min(g.height, y0b + int(stats[k, cv2.CC_STAT_HEIGHT]) + 4)
                sub = d2_floor[y0b:y1b, x0b:x0b + wb]
                peak = sub.max(axis=0)
                strong = sub >= 0.25 * peak[None, :]
                rows = np.where(strong, np.arange(y0b, y1b)[:, None], -1).max(axis=0)
                ok = (peak > p.contact_gate_chi2) & (rows >= 0)
                if ok.any():
                    vi = int(np.median(rows[ok]))
                    pos = g.floor_point(uc, vi)
            if pos is None:
                rc = rho_contact[xs]
                rc = rc[rc > 0]
                if rc.size:
                    rho = float(np.median(rc))
                    ui = int(round(uc))
                    col = g.rho_floor[:, ui]
                    vi = int(np.argmin(np.abs(col - rho)))
                    pos = g.floor_point(ui, vi)
            if pos is None:
                continue
            x, y = float(pos[0]), float(pos[1])
            cx_, cy_ = g.mount_m[0], g.mount_m[1]
            bx, by = x - cx_, y - cy_
            r = math.hypot(bx, by)
            if r < 1e-6:
                continue
            ex, ey = bx / r, by / r
            x, y = x + ex * p.object_depth_offset_m, y + ey * p.object_depth_offset_m
            r += p.object_depth_offset_m
            width_px = int(stats[k, cv2.CC_STAT_WIDTH])
            s_r = p.range_sigma_rel * r + p.range_sigma_m
            s_b = max(width_px / (math.sqrt(12.0) * g.fx), 0.01) * r
            J = np.array([[ex, -ey], [ey, ex]])
            cov = J @ np.diag([s_r * s_r, s_b * s_b]) @ J.T
            x0, y0 = int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_TOP])
            x1 = x0 + width_px - 1
            y1 = y0 + int(stats[k, cv2.CC_STAT_HEIGHT]) - 1
            raw.append(dict(area=area, bbox=(x0, y0, x1, y1), cent=(float(cents[k][0]), float(cents[k][1])),
                            pos=np.array([x, y]), cov=cov, d2=float(np.mean(d2[ys, xs]))))
        # merge blobs of one object (legs and torso, fragments): union-find on floor distance
        parent = list(range(len(raw)))

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for i in range(len(raw)):
            for j in range(i + 1, len(raw)):
                if np.linalg.norm(raw[i]["pos"] - raw[j]["pos"]) < p.merge_distance_m:
                    parent[find(i)] = find(j)
        groups: dict[int, list[dict]] = {}
        for i, b in enumerate(raw):
            groups.setdefault(find(i), []).append(b)
        blobs = []
        for members in groups.values():
            area = sum(b["area"] for b in members)
            w = np.array([b["area"] / area for b in members])
            pos = sum(wi * b["pos"] for wi, b in zip(w, members))
            cov = sum(wi * b["cov"] for wi, b in zip(w, members))
            x0 = min(b["bbox"][0] for b in members)
            y0 = min(b["bbox"][1] for b in members)
            x1 = max(b["bbox"][2] for b in members)
            y1 = max(b["bbox"][3] for b in members)
            cu = sum(wi * b["cent"][0] for wi, b in zip(w, members))
            cv_ = sum(wi * b["cent"][1] for wi, b in zip(w, members))
            md2 = sum(wi * b["d2"] for wi, b in zip(w, members))
            blobs.append(Blob(area_px=int(round(area * inv * inv)),
                              bbox_px=(int(x0 * inv), int(y0 * inv), int(round((x1 + 1) * inv)) - 1,
                                       int(round((y1 + 1) * inv)) - 1),
                              centroid_px=(cu * inv, cv_ * inv), position_m=(float(pos[0]), float(pos[1])),
                              position_cov_m2=cov, mean_d2=float(md2)))
        return blobs

    def _resize(self, img):
        if img is None or self.p.scale == 1.0:
            return img
        return cv2.resize(img, (self.geom.width, self.geom.height), interpolation=cv2.INTER_AREA)

    def reset(self) -> None:
        """Forget the frames and tracks (after a pause, a dropped frame or a jump of the camera)."""
        self._history.clear()
        self.tracker.reset()


# ------------------------------------------------------------------ for guidance

@dataclass(frozen=True)
class EncounterParams:
    horizon_s: float = setting(5.0, gt=0, doc="look this far ahead for a closest approach")
    collision_distance_m: float = setting(0.8, gt=0, doc="closest approach below this is a collision course")
    path_half_width_m: float = setting(0.6, gt=0, doc="half width of the corridor the robot and user sweep")
    crossing_speed_mps: float = setting(0.3, gt=0, doc="least lateral speed of a crossing")
    max_range_m: float = setting(6.0, gt=0, doc="tracks beyond this are not announced")


@dataclass(frozen=True)
class Encounter:
    """What a confirmed track means for the robot going straight at robot_v_mps."""
    track_id: int
    time_to_closest_s: float      # >= 0; 0 when the object is receding or already closest
    closest_distance_m: float     # of the object from the robot at that time, m
    path_crossing_s: float | None  # when the object enters the path corridor (None: never/already in)
    collision: bool               # closest approach inside collision_distance_m within the horizon
    label: str                    # "person ahead" | "person crossing from the left" | "... right" | ""


def assess_tracks(tracks, robot_v_mps: float, params: EncounterParams | None = None) -> list[Encounter]:
    """Time and distance of closest approach of each confirmed track, relative to the robot
    going straight at robot_v_mps, and the label the user hears for it."""
    p = params or EncounterParams()
    out = []
    for tr in tracks:
        if not tr.confirmed:
            continue
        x, y = tr.position_m
        vx, vy = tr.velocity_mps
        if math.hypot(x, y) > p.max_range_m:
            continue
        rvx, rvy = vx - robot_v_mps, vy
        vv = rvx * rvx + rvy * rvy
        t_star = 0.0 if vv < 1e-9 else max(0.0, -(x * rvx + y * rvy) / vv)
        t_star = min(t_star, p.horizon_s)
        cx, cy = x + rvx * t_star, y + rvy * t_star
        d_star = math.hypot(cx, cy)
        collision = d_star < p.collision_distance_m and (x + rvx * t_star) >= -0.2
        crossing_t = None
        if abs(y) > p.path_half_width_m and abs(vy) > 1e-3 and y * vy < 0:
            crossing_t = (abs(y) - p.path_half_width_m) / abs(vy)
        toward_path = abs(vy) >= p.crossing_speed_mps and (y * vy < 0 or abs(y) <= p.path_half_width_m)
        ahead = x > 0
        label = ""
        if ahead and toward_path and (collision or (crossing_t is not None and crossing_t < p.horizon_s)
                                      or abs(y) <= p.path_half_width_m):
            # moving right (vy < 0) means it comes from the left
            label = "person crossing from the left" if vy < 0 else "person crossing from the right"
        elif ahead and (abs(y) <= p.path_half_width_m or collision):
            label = "person ahead"
        out.append(Encounter(track_id=tr.id, time_to_closest_s=t_star, closest_distance_m=d_star,
                             path_crossing_s=crossing_t, collision=collision, label=label))
    return out
