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
   quantisation of the pixel, the egomotion (v, omega and an attitude jitter of pitch/roll,
   absolute and relative to the motion) and the depth; J_p analytic (the derivative of the
   homogeneous point R x + rho t by each error, through the pinhole), float32, vectorised.
4. Measured-flow covariance, eq. 9 (Simoncelli): Sigma_v = [sum_w fs fs^T / (s1 |fs|^2 + s2)
   + Rp^-1]^-1 from the image gradients of the current frame, the camera noise's expected
   share of the gradient energy taken out (a flat wall is not texture), plus a floor for the
   flow method's own error.
5. Mahalanobis distance d^2 = r^T (Sigma_p + Sigma_v)^-1 r, gated by the chi-squared test at
   alpha = 0.1 (lambda = 4.6 for two dof): d^2 > lambda is a moving pixel.
6. Regions of interest (II.E): the 3-D points of the pixels in the robot frame; pixels on the
   floor are no objects; a polar grid of the floor; cells holding a point taller than
   `tall_height_m` are tall structure and removed; beyond `max_range_m` removed.
   The gate (eq. 10) runs only where it can flag something: the floor test on the rows
   below the horizon, the segment test inside the region of interest.
7. Moving pixels -> opening -> connected blobs (min area), cut where their foot row steps in
   range (two objects side by side in the image at different ranges) -> a position on the floor each
   (robot frame, with a covariance; monocular: the foot found in the two images near the
   blob's lowest rows, by whether the object's motion or the floor's explains each pixel
   better (the dense flow smooths the two into each other over several px, a 1.5 m error
   in range at 4 m); else those rows less the flow's smear; against the ground plane)
   -> a soft person-size prior (reaches
   min_object_height_m where it stands, not wider than max_object_width_m) -> blobs closer
   than `merge_distance_m` merged. A blob reaching both sides of the view is dropped (no edge
   in view: the scene moving against the egomotion, or a person too near to place), one
   reaching a side gets the bearing sigma of its whole width (its centre may be out of view).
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
import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from hal.schema import setting
from robotapp.perception.tracking import Measurement, MultiTracker, Track, TrackerParams, egomotion_transform

log = logging.getLogger(__name__)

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
    dis_finest_scale: int | None = setting(1, doc="DIS: finest pyramid level (0: the work image itself; the fast preset's 2 smears a person's motion ~4 px onto the floor, misplacing its foot; 1 smears a person 6 m away, ~12 px wide at scale 0.5, into the background: a head-on walker's expansion reads as a static thing's, 1.2 px for its 2.1 px at its head; column_test needs 0); None: the preset's")
    scale: float = setting(0.5, gt=0.1, le=1.0, doc="work on images resized by this factor (cost)")
    frame_stride: int = setting(3, ge=1, le=10, doc="flow between a frame and the one this many runs before (parallax)")
    run_every: int = setting(1, ge=1, le=10, doc="run the detector on every n-th frame; tracks are carried between (cost; at 2 a person is confirmed later: frame recall over crossing and open-space-person, seeds 0-2, 0.53 at 2 against 0.70 at 1)")
    worker: bool = setting(False, doc="run the detector in a child process, on another core (worker.py): its tracks come one frame later")
    worker_timeout_s: float = setting(1.0, gt=0, doc="worker: a run not answered this long after the frame it was due is a fault of the people detector")
    max_gap_s: float = setting(0.5, gt=0, doc="a longer gap between frames resets the detector and its tracks")
    report_max_misses: int = setting(3, ge=0, doc="a confirmed track coasting longer than this many runs is not reported")
    report_max_speed_mps: float = setting(3.0, gt=0, doc="a track faster than this over the ground is not reported (no walker)")
    predict_unseen_s: float = setting(2.0, ge=0, doc="a confirmed track no longer reported is predicted (constant velocity, growing covariance) this long for guidance")
    unseen_accel_sigma_mps2: float = setting(0.5, gt=0, doc="a walker's acceleration sigma while predicted out of view (a person turns or stops within a step or two)")
    report_max_range_m: float = setting(6.5, gt=0, doc="a track farther than this is not reported: the monocular range (floor contact) is too coarse there, and guidance looks nearer")
    gate_chi2: float = setting(CHI2_2DOF_ALPHA_0_1, gt=0, doc="lambda: chi-squared gate on d^2 (alpha = 0.1, 2 dof)")
    quantisation_sigma_px: float = setting(0.29, ge=0, doc="pixel quantisation, 1/sqrt(12) px (eq. 2 sigma_x, sigma_y)")
    v_sigma_mps: float = setting(0.05, ge=0, doc="egomotion speed sigma when the egomotion gives none")
    omega_sigma_rps: float = setting(0.01, ge=0, doc="egomotion yaw-rate sigma when the egomotion gives none")
    along_sigma_rel: float = setting(0.03, ge=0, doc="egomotion: sigma of the travelled distance per m travelled (odometry scale, clock offset)")
    yaw_sigma_rel: float = setting(0.05, ge=0, doc="egomotion: sigma of the turned angle per rad turned (gyro scale, clock offset)")
    yaw_rate_change_sigma_s: float = setting(0.01, ge=0, doc="egomotion: sigma of the turned angle per rad/s the turn rate changed over the flow's frames (the heading is integrated from gyro samples a loop period apart, so it leads or lags in every change of turn rate)")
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
    split_range_ratio: float = setting(1.5, ge=0, doc="monocular: a group of moving pixels is cut where its foot (lowest row per column) steps by this ratio in floor range, an object beside a farther one (0: off)")
    split_window_px: int = setting(8, ge=2, doc="... the step judged on the median foot of this many columns either side (each piece at least twice as wide), px of the full image")
    split_min_rows_px: float = setting(8.0, ge=0, doc="... and only a step of at least this many rows, px of the full image (near the horizon a row or two is a large ratio in range)")
    object_depth_offset_m: float = setting(0.15, ge=0, doc="from the seen surface back to the object's centre")
    range_sigma_rel: float = setting(0.08, ge=0, doc="relative range sigma of a blob position")
    contact_method: Literal["bottom", "d2", "contact"] = setting("bottom", doc="monocular blob position: its lowest rows, the d^2 step below it, or the floor-contact rows of its columns")
    range_sigma_m: float = setting(0.05, ge=0, doc="absolute range sigma of a blob position")
    contact_smear_px: float = setting(2.0, ge=0, doc="monocular contact: the dense flow's smear below an object's foot, px of the full image (the camera's optics and the object's size in it, not the work scale, set it)")
    contact_sigma_px: float = setting(1.0, ge=0, doc="monocular contact: its pixel sigma beyond the work image's quantisation (the smear's spread), px of the full image; carried to a range sigma through the ground plane")
    near_min_range_m: float = setting(0.2, ge=0, doc="monocular: a blob cut by the bottom of the view has its seen surface between this floor range from the camera and that of the view's lowest row")
    contact_percentile: float = setting(50.0, ge=0, le=100, doc="monocular contact: percentile of the blob's per-column lowest rows")
    contact_refine_px: float = setting(24.0, ge=0, doc="monocular contact: the foot is searched this far above and below the blob's lowest rows, px of the full image, by which of two motions explains the images better: the object's or the floor's (the dense flow smooths one into the other over several px; 0: off)")
    contact_refine_window_px: int = setting(5, ge=1, doc="... the window the two motions' image differences are summed over, px of the work image (odd)")
    noise_sigma_grey: float | None = setting(None, doc="camera noise sigma, grey levels at scale 1; None: estimated per frame")
    min_object_height_m: float = setting(0.5, ge=0, doc="size prior (monocular): a blob must reach this high where it stands")
    max_object_width_m: float = setting(2.5, gt=0, doc="size prior (monocular): ... and be no wider (people, with their motion smear)")
    flow_blur_px: float = setting(8.0, ge=0, doc="smear of the dense flow across an object's edges (both sides), px of the work image")
    max_moving_fraction: float = setting(1.0, gt=0, le=1, doc="more of the image flagged than this: the egomotion does not fit the image (a bump, a slip), the run's blobs are dropped; off (1.0) by default: a person at arm's length fills 70 % of the view")
    column_test: bool = setting(False, doc="monocular: per image column, the foot of what stands above the floor contact found by which explains the rows below better, that thing's static-equivalent depth (from its flow over column_window_px rows) or the floor; a thing nearer-looking than its own foot allows is moving (a head-on walker: its flow alone looks like a static thing at the meeting point, and near the horizon the floor test cannot place its foot)")
    column_window_px: int = setting(32, ge=4, doc="column test: rows above the floor contact its static-equivalent depth is fitted over, px of the full image")
    column_band_px: int = setting(10, ge=1, doc="column test: the evidence is summed over this many neighbouring columns, px of the full image")
    column_gain_chi2: float = setting(9.21, gt=0, doc="column test: least evidence (summed d^2 difference) for a foot below the floor contact")
    column_ratio: float = setting(1.3, ge=1, doc="column test: moving only when the thing looks this many times nearer than its foot's bound (against the flow's smear and model errors)")
    tracker: TrackerParams = field(default_factory=TrackerParams)

    def __post_init__(self):
        if self.sgbm_num_disparities % 16:
            raise ValueError("moving.sgbm_num_disparities must be a multiple of 16")
        if self.sgbm_block_size % 2 == 0 or self.grad_window_px % 2 == 0 or self.contact_refine_window_px % 2 == 0:
            raise ValueError("moving.sgbm_block_size, moving.grad_window_px and moving.contact_refine_window_px must be odd")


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
    radial_mps: float | None = None      # column test: its radial velocity over the ground (outward +)
    radial_sigma_mps: float = 0.0


@dataclass
class MovingResult:
    mask: np.ndarray                 # bool, moving pixels (work resolution)
    blobs: list[Blob]
    tracks: list[Track]              # every live track; `confirmed` tells which to report
    d2: np.ndarray | None = None     # Mahalanobis distance per pixel of the roi (work resolution; 0 elsewhere)
    roi: np.ndarray | None = None    # bool, region of interest
    scale: float = 1.0
    # per work column, where the scene fitted the egomotion (None where it did not): the row of
    # the floor contact (-1: none) and the inverse depth (1/m) of the nearest a pixel above it can
    # be (the ground-contact bound): what the static obstacle pipeline checks its movers against
    contact_row: np.ndarray | None = None
    near_rho: np.ndarray | None = None

    @property
    def confirmed(self) -> list[Track]:
        return [t for t in self.tracks if t.confirmed]


# ------------------------------------------------------------------ geometry

def _rot_robot_from_camera(pitch_down_rad: float) -> np.ndarray:
    s, c = math.sin(pitch_down_rad), math.cos(pitch_down_rad)
    # columns: camera x (right), y (down), z (optical axis), in robot axes (x fwd, y left, z up)
    return np.array([[0.0, -s, c], [-1.0, 0.0, 0.0], [0.0, -c, -s]])


def _rays(R: np.ndarray, xn: np.ndarray, yn: np.ndarray) -> list[np.ndarray]:
    """R (xn, yn, 1) per pixel, float32."""
    R = R.astype(np.float32)
    return [R[i, 0] * xn + R[i, 1] * yn + R[i, 2] for i in range(3)]


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _piece_stats(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """A group of pixels' box and area in the layout of cv2.connectedComponentsWithStats' rows
    (CC_STAT_LEFT, TOP, WIDTH, HEIGHT, AREA)."""
    x0, y0 = int(xs.min()), int(ys.min())
    return np.array([x0, y0, int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1, xs.size])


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
        self.has_dist = bool(np.any(self.dist != 0))
        self.xn32 = self.xn.astype(np.float32)
        self.yn32 = self.yn.astype(np.float32)
        self.u32, self.v32 = u.astype(np.float32), v.astype(np.float32)
        # ray directions (camera z = 1) in robot axes
        R = self.R_rc
        self.ray_r = [R[i, 0] * self.xn + R[i, 1] * self.yn + R[i, 2] for i in range(3)]
        h = self.mount_m[2]
        # inverse camera-z depth of the floor along each ray (0 at and above the horizon)
        self.rho_floor = np.maximum(-self.ray_r[2] / h, 0.0)
        self.rho_floor32 = self.rho_floor.astype(np.float32)
        self.ray_r32 = [r.astype(np.float32) for r in self.ray_r]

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

    def floor_point_sub(self, u: float, v: float) -> tuple[float, float] | None:
        """floor_point at a sub-pixel (u, v): the ray interpolated between pixel rows/columns."""
        u = float(np.clip(u, 0, self.width - 1))
        v = float(np.clip(v, 0, self.height - 1))
        i0, j0 = int(v), int(u)
        i1, j1 = min(i0 + 1, self.height - 1), min(j0 + 1, self.width - 1)
        fi, fj = v - i0, u - j0

        def bil(m):
            return ((1 - fi) * ((1 - fj) * m[i0, j0] + fj * m[i0, j1]) + fi * ((1 - fj) * m[i1, j0] + fj * m[i1, j1]))
        rz = bil(self.ray_r[2])
        if rz >= -1e-6:
            return None
        z = -self.mount_m[2] / rz
        return (float(self.mount_m[0] + bil(self.ray_r[0]) * z), float(self.mount_m[1] + bil(self.ray_r[1]) * z))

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

    def rotated_rays(self, R: np.ndarray, sel=None) -> list[np.ndarray]:
        """R x for every pixel's ray x = (xn, yn, 1), float32 planes (the rho-free part of eq. 1);
        sel (any numpy index of the image): for those pixels only."""
        if sel is None:
            return _rays(R, self.xn32, self.yn32)
        return _rays(R, self.xn32[sel], self.yn32[sel])

    def project_fast(self, a0, a1, a2):
        """Homogeneous camera points (float32 planes) -> pixel (u, v) and 1/z, pinhole or with
        the lens distortion (project())."""
        iz = 1.0 / np.maximum(a2, np.float32(1e-6))
        x, y = a0 * iz, a1 * iz
        if self.has_dist:
            u, v = self.project(x, y, np.float32(1.0))
            return u.astype(np.float32), v.astype(np.float32), iz, x, y
        return np.float32(self.fx) * x + np.float32(self.cx), np.float32(self.fy) * y + np.float32(self.cy), iz, x, y

    def d_predict_d_rho(self, R: np.ndarray, t: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """d(u', v')/d rho of eq. 1, analytic (pinhole part; distortion changes it little)."""
        xn, yn = self.xn, self.yn
        a = [R[i, 0] * xn + R[i, 1] * yn + R[i, 2] + rho * t[i] for i in range(3)]
        az = np.maximum(a[2], 1e-6)
        iz2 = 1.0 / (az * az)
        return (self.fx * (t[0] * az - a[0] * t[2]) * iz2, self.fy * (t[1] * az - a[1] * t[2]) * iz2)


# ------------------------------------------------------------------ the detector

def _rate_change_rps(frames) -> float:
    """How much the turn rate changed over the frames of a flow window (max - min of the
    per-frame yaw rates, the earlier window's last rate included when known)."""
    rates = [e.omega_rps for _, e in frames if e is not None]
    return max(rates) - min(rates) if len(rates) > 1 else 0.0


def _sym2_inv(a, b, c):
    """Inverse of [[a, b], [b, c]] elementwise: (a', b', c'), det."""
    det = a * c
    det -= b * b
    np.maximum(det, 1e-12, out=det)
    idet = 1.0 / det
    return c * idet, -b * idet, a * idet, det


class MovingObjectDetector:
    """See the module docstring. One instance per camera; not thread-safe."""

    def __init__(self, camera_info, camera_settings, params: MovingParams | None = None):
        self.p = params or MovingParams()
        self.info = camera_info
        self.geom = CameraGeometry(camera_info, camera_settings, self.p.scale)
        self.tracker = MultiTracker(self.p.tracker)
        self.stereo = bool(getattr(camera_info, "stereo", False)) and camera_info.baseline_m > 0
        self._flow = self._make_flow(self.p.flow_method)
        if self._flow is not None and self.p.dis_finest_scale is not None:
            # the preset's finest scale (2 for fast: flow at a quarter of the work image, then
            # upsampled) smears a person's motion over the floor below it by ~4 px
            self._flow.setFinestScale(int(self.p.dis_finest_scale))
        self._sgbm = None
        g = self.geom
        self._border = np.zeros((g.height, g.width), bool)
        b = int(round(self.p.border_px * self.p.scale))
        self._border[b:g.height - b, b:g.width - b] = True
        self._row = np.arange(g.height)[:, None].repeat(g.width, 1)
        # rows above this see no floor anywhere (rho_floor 0): no floor test there. The d^2
        # contact methods read the floor test over a blob's rows, above the horizon too.
        floor_rows = np.flatnonzero((g.rho_floor > 0).any(axis=1))
        self._floor_row0 = (int(floor_rows[0]) if floor_rows.size else g.height) if self.p.contact_method == "bottom" else 0
        self._noise_sigma: float | None = None
        self._noise_age = 0
        # white noise of unit variance through the blur and the Sobel of gradient_covariance
        imp = np.zeros((9, 9), np.float32)
        imp[4, 4] = 1.0
        kx = cv2.Sobel(cv2.GaussianBlur(imp, (3, 3), 0.8), cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
        self._grad_noise_gain = float((kx * kx).sum())
        self._boxes: dict[int, tuple[int, int, int, int]] = {}
        self._pair = None       # the images and flow of the current run, for _refined_contact
        self._col = None        # the column test's per-column results of the current run, for _blobs
        self._view_wide = 0     # blobs dropped for spanning the view (logged now and then)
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

    def derotated_flow(self, gray: np.ndarray, base: np.ndarray, A: list[np.ndarray]):
        """Measured flow with the robot's rotation taken out first: the base image is warped by
        the rotation part of eq. 1 (each pixel's ray R x, the point at infinity, through the
        lens), the dense flow measures only what is left (parallax and independent motion, a few
        px: a turn of 0.8 rad/s shifts the view by ~20 px between runs, more than DIS follows on
        weak texture), and each match is mapped back into the base image. Returns the residual
        flow (H, W, 2) and, per pixel of gray, where it was found in base (mu, mv), px."""
        g = self.geom
        ui, vi, _, _, _ = g.project_fast(A[0], A[1], A[2])
        warped = cv2.remap(base, ui, vi, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        flow = self.measured_flow(gray, warped)
        mx, my = g.u32 + flow[..., 0], g.v32 + flow[..., 1]
        mu = cv2.remap(ui, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mv = cv2.remap(vi, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return flow, mu, mv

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

    @staticmethod
    def noise_sigma(gray: np.ndarray) -> float:
        """The image noise sigma, grey levels (Immerkaer's fast estimate: the Laplacian
        difference kernel over the image; texture inflates it a little)."""
        k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
        r = cv2.filter2D(gray.astype(np.float32), -1, k, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
        return float(np.median(np.abs(r))) * 1.4826 / 6.0

    def gradient_covariance(self, gray: np.ndarray):
        """Eq. 9: the measured flow's covariance from the gradients (a, b, c of [[a, b], [b, c]]),
        float32 planes."""
        p = self.p
        g = cv2.GaussianBlur(gray.astype(np.float32), (3, 3), 0.8)
        ix = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
        iy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
        ixx, iyy = ix * ix, iy * iy
        w = 1.0 / (np.float32(p.grad_sigma1) * (ixx + iyy) + np.float32(p.grad_sigma2))
        # the camera noise makes gradients of its own: a flat wall would look textured and its
        # (interpolated) flow trusted. Take the noise's expected share out of the tensor.
        if p.noise_sigma_grey is None and (self._noise_sigma is None or self._noise_age >= 8):
            # the noise changes slowly: estimate it on every 8th run (a median over the image)
            self._noise_sigma, self._noise_age = self.noise_sigma(gray), 0
        self._noise_age += 1
        sn = self._noise_grey()
        n2 = np.float32(sn * sn * self._grad_noise_gain)
        k = (p.grad_window_px, p.grad_window_px)
        rp = np.float32(1.0 / p.prior_sigma_px ** 2)
        sxx = np.maximum(cv2.boxFilter(w * (ixx - n2), -1, k, normalize=False), 0) + rp
        sxy = cv2.boxFilter(w * ix * iy, -1, k, normalize=False)
        syy = np.maximum(cv2.boxFilter(w * (iyy - n2), -1, k, normalize=False), 0) + rp
        lim = np.sqrt((sxx - rp) * (syy - rp))
        sxy = np.clip(sxy, -lim, lim)
        a, b, c, _ = _sym2_inv(sxx, sxy, syy)
        f2 = np.float32(p.flow_sigma_floor_px ** 2)
        return a + f2, b, c + f2

    def _noise_grey(self) -> float:
        """The camera noise sigma of the work image, grey levels (given, or estimated)."""
        if self.p.noise_sigma_grey is not None:
            return self.p.noise_sigma_grey * self.p.scale
        return self._noise_sigma if self._noise_sigma is not None else 1.0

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
        current stereo pair (used when the camera is stereo).

        All per-pixel work is vectorised float32; eq. 2's Jacobian is analytic (the
        derivative of eq. 1 with respect to each egomotion error and the depth)."""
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
        # errors that grow with the motion itself (a scale error of the odometry or the gyro, a
        # few ms between the image's and the egomotion's clocks): relative sigmas
        motion = dataclasses.replace(
            motion, along_sigma_m=math.hypot(motion.along_sigma_m, p.along_sigma_rel * math.hypot(motion.x_m, motion.y_m)),
            yaw_sigma_rad=math.hypot(motion.yaw_sigma_rad, p.yaw_sigma_rel * abs(motion.yaw_rad),
                                     p.yaw_rate_change_sigma_s * _rate_change_rps(frames)))
        self.tracker.predict(ego.dt_s, ego.v_mps, ego.omega_rps, sv, sw)
        if len(frames) <= 1:
            return MovingResult(mask=np.zeros((g.height, g.width), bool), blobs=[], tracks=self.tracker.update([]),
                                scale=p.scale)
        R, t = g.camera_motion(motion)
        t32 = t.astype(np.float32)
        A = g.rotated_rays(R)                       # R x per pixel
        flow, mu, mv = self.derotated_flow(gray, base, A)
        fu, fv = flow[..., 0], flow[..., 1]         # what the dense flow itself had to find
        ca, cb, cc = self.gradient_covariance(gray)
        # quantisation (eq. 2 sigma_x, sigma_y) and the flow method's error growing with the flow
        q2 = np.float32(p.quantisation_sigma_px ** 2) + np.float32(p.flow_sigma_rel ** 2) * (fu * fu + fv * fv)
        ca, cc = ca + q2, cc + q2
        gens = self._ego_generators(motion, R, t)   # eq. 2: (dR_k, dt_k) per egomotion error, times sigma_k

        # Gaussian depth (stereo or given), NaN where unknown
        known = None
        if self.stereo and right_gray is not None:
            rho_g = self.stereo_inverse_depth(gray, right_gray).astype(np.float32)
            srho_g = np.full(rho_g.shape, p.disparity_sigma_px / (g.fx * g.baseline_m), np.float32)
        else:
            rho_g = srho_g = None
        if depth is not None:
            z = np.asarray(depth.depth_m, dtype=np.float32)
            if p.scale != 1.0:
                z = cv2.resize(z, (g.width, g.height), interpolation=cv2.INTER_NEAREST)
            sz = np.broadcast_to(np.asarray(depth.sigma_m, dtype=np.float32), z.shape)
            if p.scale != 1.0 and sz.ndim == 2 and sz.shape != (g.height, g.width):
                sz = cv2.resize(np.ascontiguousarray(sz), (g.width, g.height), interpolation=cv2.INTER_NEAREST)
            if rho_g is None:
                rho_g = np.full((g.height, g.width), np.nan, np.float32)
                srho_g = np.zeros((g.height, g.width), np.float32)
            ok = np.isfinite(z) & (z > 0) & ~np.isfinite(rho_g)
            zs = np.where(ok, z, 1.0)
            rho_g = np.where(ok, 1.0 / zs, rho_g).astype(np.float32)
            srho_g = np.where(ok, sz / (zs * zs), srho_g).astype(np.float32)
        if rho_g is not None:
            known = np.isfinite(rho_g)
            if not known.any():
                known = None

        # ground plane and the ground-contact bound (pixels of no known depth)
        rho_f = g.rho_floor32
        rows_f = np.s_[self._floor_row0:]
        d2_floor = np.zeros((g.height, g.width), np.float32)     # 0 where not computed: no floor there
        d2_floor[rows_f] = self._gate(rows_f, mu, mv, ca, cb, cc, A, t32, gens, rho_f, rho_f,
                                      np.float32(p.floor_sigma_rel) * rho_f)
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
        if p.column_test:
            # a contact is where the floor is seen below something that is not floor: an
            # off-floor band reaching the view's bottom with no floor below it is no contact when
            # floor is seen above it (the near floor failing the test as a whole, its flow too
            # large for the dense method while driving; or a low thing cut by the bottom, floor
            # behind it): the bound of the pixels above is then the lowest off-floor run that
            # has floor below it. With the column test only: on its own (the default path) it
            # made a false "person crossing" of corridor's wall, and the robot waited for it
            if run > 1:
                on_run = cv2.erode((~off_floor).astype(np.uint8), kernel, anchor=(0, 0),
                                   borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
                floor_below = np.zeros_like(off_run)
                floor_below[:-1] = off_run[:-1] & on_run[1:]
            else:
                floor_below = np.zeros_like(off_run)
                floor_below[:-1] = off_run[:-1] & ~off_floor[1:]
            contact_seen = np.where(floor_below, self._row, -1).max(axis=0)
            contact_row = np.where(contact_seen >= 0, contact_seen, contact_row)
        col_movers = None
        self._col = None
        if p.column_test and known is None:
            contact_row, col_movers = self._column_test(mu, mv, A, t32, ca, cb, cc, contact_row, motion)
        below = self._row > contact_row[None, :]
        bound_row = np.clip(contact_row + p.contact_margin_px, 0, g.height - 1)
        cols = np.arange(g.width)
        rho_contact = g.rho_floor[np.clip(contact_row, 0, g.height - 1), cols]    # for positions
        # the floor test cannot tell the floor from a surface slightly nearer (less so the
        # slower the robot moves): the true contact may lie that much lower, so the bound
        # takes the test's resolution in inverse depth on top of the contact's floor depth
        rho_c = rho_f[bound_row, cols]
        rho_res = self._rho_resolution(bound_row, ca, cb, cc, A, t32, gens, rho_c,
                                       np.float32(p.floor_sigma_rel) * rho_c)
        rho_near = rho_f[g.height - 1, cols]        # the nearest floor in view
        rho_bound = (np.minimum(rho_c + rho_res, np.maximum(rho_near, rho_c))
                     * np.float32(1 + p.contact_tolerance)).astype(np.float32)
        # neighbouring columns share the nearest contact: object edges are ragged
        rho_bound = cv2.dilate(rho_bound[None, :], np.ones((1, 5), np.uint8))[0]
        zero = np.float32(0.0)
        rho_lo = np.where(below, rho_f, zero)
        rho_hi = np.where(below, rho_f, rho_bound[None, :])
        srho = np.where(below, np.float32(p.floor_sigma_rel) * rho_f, zero)
        if known is not None:
            rho_lo = np.where(known, rho_g, rho_lo)
            rho_hi = np.where(known, rho_g, rho_hi)
            srho = np.where(known, srho_g, srho)

        # the ends of each pixel's static prediction (eq. 1 at rho_lo and rho_hi)
        ends = (self._ends(A, t32, rho_lo), self._ends(A, t32, rho_hi))
        (u0, v0), (u1, v1) = ends[0][:2], ends[1][:2]

        # regions of interest (II.E), on the nearest depth each pixel can have
        zc = 1.0 / np.maximum(rho_hi, np.float32(1e-6))
        X = np.float32(g.mount_m[0]) + g.ray_r32[0] * zc
        Y = np.float32(g.mount_m[1]) + g.ray_r32[1] * zc
        Z = np.float32(g.mount_m[2]) + g.ray_r32[2] * zc
        rng2 = X * X + Y * Y
        roi = self._border & (rho_hi > 0) & (Z > p.floor_height_m) & (rng2 < np.float32(p.max_range_m ** 2))
        # where the static prediction leaves the base image (the view's entering edge while
        # turning, the bottom rows while driving) the measured flow has nothing to match
        inside = self._inside(u0, v0) & self._inside(u1, v1)
        roi &= inside
        roi &= ~self._tall_cells(X, Y, Z, roi)
        # the gate only where a moving object may be flagged (most of the image is floor or tall)
        d2 = np.zeros((g.height, g.width), np.float32)
        d2[roi] = self._gate(roi, mu, mv, ca, cb, cc, A, t32, gens, rho_lo, rho_hi, srho, ends)
        mask = roi & (d2 > np.float32(p.gate_chi2))
        if col_movers is not None:
            mask |= col_movers & roi
        mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)

        self.debug = dict(d2_floor=d2_floor, off_floor=off_floor, contact_row=contact_row, rho_hi=rho_hi,
                          flow=flow, cov=(ca, cb, cc))
        kn = known if known is not None else np.zeros((g.height, g.width), bool)
        rg = rho_g if rho_g is not None else np.full((g.height, g.width), np.nan, np.float32)
        fits = np.count_nonzero(mask) <= p.max_moving_fraction * np.count_nonzero(self._border)
        if not fits:
            blobs = []            # the image does not fit the egomotion: no detections this run
        else:
            # per column, the lowest row the view can show a moving object in: the border, the
            # rows whose static prediction leaves the base image, and the band near the bottom
            # that the ROI takes for floor height at that row's nearest depth bound
            view = self._border & inside
            vb = np.where(view, self._row, -1).max(axis=0)
            zb = 1.0 / np.maximum(rho_hi[np.clip(vb, 0, g.height - 1), np.arange(g.width)], np.float32(1e-6))
            above = view & (np.float32(g.mount_m[2]) + g.ray_r32[2] * zb[None, :] > np.float32(p.floor_height_m))
            view_bottom = np.where(above, self._row, -1).max(axis=0)
            self._pair = (gray, base, A, t32, mu, mv)      # for the contact refinement of _blobs
            blobs = self._blobs(mask, d2, kn, rg, rho_contact, d2_floor, contact_row, view_bottom, view)
        cam_xy = (float(g.mount_m[0]), float(g.mount_m[1]))
        meas = [Measurement(b.position_m, b.position_cov_m2, i, b.radial_mps, b.radial_sigma_mps, cam_xy)
                for i, b in enumerate(blobs)]
        tracks = self.tracker.update(meas)
        for tr in tracks:
            if tr.blob_index >= 0:
                self._boxes[tr.id] = blobs[tr.blob_index].bbox_px
        live = {tr.id for tr in tracks}
        self._boxes = {i: b for i, b in self._boxes.items() if i in live}
        tracks = [dataclasses.replace(tr, bbox_px=self._boxes.get(tr.id)) for tr in tracks]
        return MovingResult(mask=mask, blobs=blobs, tracks=tracks, d2=d2, roi=roi, scale=p.scale,
                            contact_row=contact_row.astype(np.int16) if fits else None,
                            near_rho=rho_bound if fits else None)

    def _column_test(self, mu, mv, A, t, ca, cb, cc, contact_row, motion):
        """The monocular column test (column_test): per column, the static-equivalent inverse
        depth rho_o of what is seen over column_window_px rows above the floor contact (each
        pixel's flow along its epipolar line, weighted by its information), then the foot: the
        row k below the contact maximising the summed evidence (over column_band_px columns)
        that the rows between move as that thing rather than as the floor. A static thing
        standing there is no nearer than the floor at its foot; one that looks column_ratio
        times nearer than that, significantly, is moving: its rows are returned as movers.
        Returns (contact_row refined where a foot was found, the movers' mask or None)."""
        p, g = self.p, self.geom
        H, W = g.height, g.width
        rho1 = np.float32(0.5)
        u0, v0, _, _, _ = self._ends(A, t, np.float32(0.0))
        u1, v1, _, _, _ = self._ends(A, t, rho1)
        ju, jv = (u1 - u0) / rho1, (v1 - v0) / rho1
        att = p.attitude_sigma_rad * math.sqrt(max(1, round(motion.dt_s * self.info.fps)))
        a2 = np.float32((att * g.fy) ** 2)
        ia, ib, ic, _ = _sym2_inv(ca + a2, cb.copy(), cc + a2)
        ru, rv = mu - u0, mv - v0
        info = ia * ju * ju + np.float32(2) * ib * ju * jv + ic * jv * jv          # 1 / sigma_rho^2
        rho_hat = (ia * ju * ru + ib * (ju * rv + jv * ru) + ic * jv * rv) / np.maximum(info, np.float32(1e-9))
        info = np.where(self._border, info, np.float32(0))
        rows = self._row
        cr = contact_row[None, :]
        win = int(round(p.column_window_px * p.scale))
        top = np.maximum(cr - win, 0)
        in_win = (rows <= cr) & (rows >= top) & self._border
        w = np.where(in_win, info, np.float32(0))
        band = max(1, int(round(p.column_band_px * p.scale)))
        kb = (band, 1)

        def band_sum(x):
            """Per column, the sum over rows of x, summed over the band of columns around it."""
            return cv2.boxFilter(x.sum(axis=0, keepdims=True).astype(np.float32), -1, kb, normalize=False)[0]
        sw = band_sum(w)
        swr = band_sum(w * rho_hat)
        rho_o = swr / np.maximum(sw, np.float32(1e-9))
        # what shifts the whole image alike (a pitch jitter, the turned angle's error) does not
        # average out over the window: rho_o's sensitivity to a shift of u and of v, per column
        inv_info = 1.0 / np.maximum(info, np.float32(1e-9))
        gu = (ia * ju + ib * jv) * inv_info
        gv = (ib * ju + ic * jv) * inv_info
        sgu = band_sum(w * gu)
        sgv = band_sum(w * gv)
        sgu, sgv = sgu / np.maximum(sw, np.float32(1e-9)), sgv / np.maximum(sw, np.float32(1e-9))
        s_cm2 = (g.fx * motion.yaw_sigma_rad * sgu) ** 2 + (g.fy * att * sgv) ** 2
        # the evidence per row below the contact: the floor's misfit less the thing's (d^2 along
        # the epipolar line), summed over the band of columns, each row's share clipped (outliers)
        rho_f = g.rho_floor32
        e = info * ((rho_hat - rho_f) ** 2 - (rho_hat - rho_o[None, :]) ** 2)
        e = np.clip(e, -p.contact_gate_chi2, p.contact_gate_chi2)
        e = np.where((rows > cr) & self._border & (rho_f > 0), e, np.float32(0)).astype(np.float32)
        e = cv2.boxFilter(e, -1, kb, normalize=False, borderType=cv2.BORDER_CONSTANT)
        cum = np.cumsum(e, axis=0)
        k = np.argmax(cum, axis=0)
        cols = np.arange(W)
        gain = cum[k, cols]
        found = (gain > p.column_gain_chi2) & (k > contact_row)
        new_contact = np.where(found, k, contact_row)
        # moving: the thing looks nearer than a static one standing at its foot could be
        bound_row = np.clip(new_contact + p.contact_margin_px, 0, H - 1)
        rho_b = rho_f[bound_row, cols] * np.float32(1 + p.contact_tolerance)
        # the fit's sigma, its pixels' noise correlated over the dense flow's patch (~4 rows)
        s_o = np.sqrt(4.0 / np.maximum(sw, np.float32(1e-9)) + s_cm2)
        # the rows between the floor contact and the foot (a walker's legs) must look as near: a
        # static thing whose window above reads nearer than it is (the flow's bias where it is
        # small, near the horizon) has its lower rows at its true depth, its foot's
        low = (rows > cr) & (rows <= ((contact_row + new_contact) // 2)[None, :])
        il = band_sum(np.where(low, info, np.float32(0)))
        ilr = band_sum(np.where(low, info * rho_hat, np.float32(0)))
        rho_low = np.where(il > 0, ilr / np.maximum(il, np.float32(1e-9)), np.float32(0))
        rho_m = np.minimum(rho_o, rho_low)
        moving = found & (rho_m > p.column_ratio * rho_b) & ((rho_m - rho_b) > math.sqrt(p.gate_chi2) * s_o)
        # for the blobs: a static thing at rho_o moved by the robot's travel d along the ray as this
        # one does by d + w dt at its foot's rho_t: w = -(d / dt)(rho_o / rho_t - 1) outward; rho_t
        # to a row either way, rho_o to its sigma
        rho_t = rho_f[np.clip(new_contact, 0, H - 1), cols]
        rho_t_lo = rho_f[np.clip(new_contact - 1, 0, H - 1), cols]
        self._col = dict(moving=moving, contact=new_contact, rho_o=rho_o, s_o=s_o, rho_t=rho_t, rho_t_lo=rho_t_lo,
                         speed=math.hypot(motion.x_m, motion.y_m) / max(motion.dt_s, 1e-6))
        if not moving.any():
            return new_contact, None
        movers = moving[None, :] & (rows >= top) & (rows <= new_contact[None, :])
        return new_contact, movers

    def _ends(self, A, t, rho):
        """Eq. 1 at inverse depth rho for every pixel: project_fast of R x + rho t."""
        return self.geom.project_fast(A[0] + rho * t[0], A[1] + rho * t[1], A[2] + rho * t[2])

    def _inside(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        g = self.geom
        b = max(1.0, self.p.border_px * self.p.scale)
        return (u >= b) & (u <= g.width - 1 - b) & (v >= b) & (v <= g.height - 1 - b)

    # -------------------------------------------------------------- eq. 2, eq. 10
    def _ego_generators(self, motion: PlanarMotion, R: np.ndarray, t: np.ndarray):
        """Eq. 2's egomotion part, analytic: for each error e_k (travelled distance, yaw, and a
        pitch/roll jitter of the camera) the derivative of eq. 1's homogeneous point
        a = R x + rho t, da/de_k = dR_k x + rho dt_k, times sigma_k. Returns (dR_k, dt_k) per
        error, float32 (dR_k None: the error moves no ray), for rotated_rays on the pixels used."""
        g, p = self.geom, self.p
        att = p.attitude_sigma_rad * math.sqrt(max(1, round(motion.dt_s * self.info.fps)))
        S = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])   # d Rz / d angle at 0
        Gx = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # camera pitch
        Rz = _rz(motion.yaw_rad)
        heading = motion.yaw_rad / 2
        gens = []
        if motion.along_sigma_m > 0:
            gens.append((None, g.R_cr @ np.array([math.cos(heading), math.sin(heading), 0.0]) * motion.along_sigma_m))
        if motion.yaw_sigma_rad > 0:
            dRz = Rz @ S
            gens.append(((g.R_cr @ dRz @ g.R_rc) * motion.yaw_sigma_rad, (g.R_cr @ dRz @ g.mount_m) * motion.yaw_sigma_rad))
        if att > 0:
            gens.append(((Gx @ R) * att, (Gx @ t) * att))
            gens.append(((S @ R) * att, (S @ t) * att))
        return [(None if dR is None else dR.astype(np.float32), dt.astype(np.float32)) for dR, dt in gens]

    def _rho_resolution(self, rows, ca, cb, cc, A, t, gens, rho, srho):
        """Per column i, at pixel (rows[i], i) and inverse depth rho[i]: the change of inverse
        depth the static prediction must undergo before the floor test (d^2 > contact_gate_chi2)
        can see it, sqrt(lambda / J^T C^-1 J), with J = d(u', v')/d rho (eq. 1) and C = Sigma_p
        + Sigma_v there (eq. 2 and 9)."""
        g = self.geom
        cols = np.arange(rows.shape[0])
        fx, fy = np.float32(g.fx), np.float32(g.fy)
        a0, a1, a2 = (A[k][rows, cols] + rho * t[k] for k in range(3))
        iz = 1.0 / np.maximum(a2, np.float32(1e-6))
        xp, yp = a0 * iz, a1 * iz
        su, sv_ = fx * iz, fy * iz
        ju = su * (t[0] - xp * t[2])
        jv = sv_ * (t[1] - yp * t[2])
        a = ca[rows, cols] + (ju * srho) ** 2
        b = cb[rows, cols] + ju * jv * srho * srho
        c = cc[rows, cols] + (jv * srho) ** 2
        for dR, dtk in gens:
            dAk = None if dR is None else g.rotated_rays(dR, (rows, cols))
            d0, d1, d2_ = (rho * dtk[k] + (0 if dAk is None else dAk[k]) for k in range(3))
            du = su * (d0 - xp * d2_)
            dv = sv_ * (d1 - yp * d2_)
            a, b, c = a + du * du, b + du * dv, c + dv * dv
        ia, ib, ic, _ = _sym2_inv(a, b, c)
        jcj = ia * ju * ju + np.float32(2) * ib * ju * jv + ic * jv * jv
        return np.sqrt(np.float32(self.p.contact_gate_chi2) / np.maximum(jcj, np.float32(1e-12))).astype(np.float32)

    def _gate(self, sel, mu, mv, ca, cb, cc, A, t, gens, rho_lo, rho_hi, srho, ends=None):
        """Eq. 10 against the nearest static prediction: the segment x(rho), rho in [lo, hi]
        (a point where lo is hi), in the metric of C = Sigma_p + Sigma_v at the segment's middle
        (eq. 2: egomotion and depth terms, analytic), at the pixels `sel` (a numpy index of the
        image: a row slice, a boolean mask); returns their d^2. ends: the segment's end points
        as _ends gives them for the whole image (rho_lo's, rho_hi's), else computed here.
        The per-pixel arithmetic runs in place in a few float32 buffers (it is this detector's
        hottest loop); each value is the same sequence of float32 operations as written out
        in the comments, whatever the selection."""
        g = self.geom
        fx, fy = np.float32(g.fx), np.float32(g.fy)
        mul, add, sub = np.multiply, np.add, np.subtract
        point = rho_hi is rho_lo
        A = [a[sel] for a in A]
        rho_lo, srho = rho_lo[sel], srho[sel]
        rho_hi = rho_lo if point else rho_hi[sel]
        if ends is None:
            u0, v0, iz0, x0, y0 = g.project_fast(A[0] + rho_lo * t[0], A[1] + rho_lo * t[1], A[2] + rho_lo * t[2])
        else:
            u0, v0, iz0, x0, y0 = (e[sel] if point or i < 2 else None for i, e in enumerate(ends[0]))
        if point:
            # the middle of the segment is its one point: its projection is the end point's
            u1, v1 = u0, v0
            rho_m, iz, xp, yp = rho_lo, iz0, x0, y0
        else:
            if ends is None:
                u1, v1, _, _, _ = g.project_fast(A[0] + rho_hi * t[0], A[1] + rho_hi * t[1], A[2] + rho_hi * t[2])
            else:
                u1, v1 = ends[1][0][sel], ends[1][1][sel]
            rho_m = np.float32(0.5) * (rho_lo + rho_hi)
            a2 = A[2] + rho_m * t[2]
            iz = 1.0 / np.maximum(a2, np.float32(1e-6))
            xp = (A[0] + rho_m * t[0]) * iz
            yp = (A[1] + rho_m * t[1]) * iz
        su, sv_ = fx * iz, fy * iz
        # the depth term: da/drho = t, times sigma_rho: du = su (t0 - xp t2) srho, dv alike
        du = su * (t[0] - xp * t[2])
        mul(du, srho, out=du)
        dv = sv_ * (t[1] - yp * t[2])
        mul(dv, srho, out=dv)
        tmp = du * du
        a = ca[sel] + tmp                              # a = ca + du du
        mul(du, dv, out=tmp)
        b = cb[sel] + tmp                              # b = cb + du dv
        mul(dv, dv, out=tmp)
        c = cc[sel] + tmp                              # c = cc + dv dv
        d0, d1, d2_ = np.empty_like(a), np.empty_like(a), np.empty_like(a)
        xn, yn = g.xn32[sel], g.yn32[sel]
        for dR, dtk in gens:
            # d_i = dAk_i + rho_m dtk_i (dAk = dR x, absent: rho_m dtk_i); du = su (d0 - xp d2), dv = sv (d1 - yp d2)
            dAk = None if dR is None else _rays(dR, xn, yn)
            for k, dk in enumerate((d0, d1, d2_)):
                mul(rho_m, dtk[k], out=dk)
                if dAk is not None:
                    add(dAk[k], dk, out=dk)
            mul(xp, d2_, out=du)
            sub(d0, du, out=du)
            mul(su, du, out=du)
            mul(yp, d2_, out=dv)
            sub(d1, dv, out=dv)
            mul(sv_, dv, out=dv)
            add(a, mul(du, du, out=tmp), out=a)        # a += du du, b += du dv, c += dv dv
            add(b, mul(du, dv, out=tmp), out=b)
            add(c, mul(dv, dv, out=tmp), out=c)
        ia, ib, ic, _ = _sym2_inv(a, b, c)
        ru, rv = mu[sel] - u0, mv[sel] - v0
        if not point:
            su_, sv2 = u1 - u0, v1 - v0
            num = ia * ru * su_ + ib * (ru * sv2 + rv * su_) + ic * rv * sv2
            den = ia * su_ * su_ + np.float32(2) * ib * su_ * sv2 + ic * sv2 * sv2
            s = np.clip(num / np.maximum(den, np.float32(1e-12)), 0.0, 1.0)
            ru, rv = ru - s * su_, rv - s * sv2
        d2 = ia * ru * ru + np.float32(2) * ib * ru * rv + ic * rv * rv
        return d2

    # -------------------------------------------------------------- II.E and blobs
    def _tall_cells(self, X, Y, Z, valid):
        """II.E: polar cells of the floor holding a point above tall_height_m (only the pixels
        of `valid` are looked at; the result is False elsewhere)."""
        p = self.p
        out = np.zeros(X.shape, bool)
        idx = np.flatnonzero(valid)
        if not idx.size:
            return out
        x, y, z = X.ravel()[idx], Y.ravel()[idx], Z.ravel()[idx]
        hit = z > p.tall_height_m
        if not hit.any():
            return out
        ang = np.degrees(np.arctan2(y, x))
        rng = np.sqrt(x * x + y * y)
        n_sec = int(math.ceil(360.0 / p.polar_sector_deg))
        n_rng = int(math.ceil(p.max_range_m / p.polar_range_step_m)) + 1
        sec = np.clip(((ang + 180.0) / p.polar_sector_deg).astype(np.int64), 0, n_sec - 1)
        rb = np.clip((rng / p.polar_range_step_m).astype(np.int64), 0, n_rng - 1)
        cell = sec * n_rng + rb
        tall = np.zeros(n_sec * n_rng, bool)
        tall[cell[hit]] = True
        out.ravel()[idx] = tall[cell]
        return out

    def _blobs(self, mask, d2, known, rho_g, rho_contact, d2_floor=None, contact_row=None, view_bottom=None,
               view=None) -> list[Blob]:
        p, g = self.p, self.geom
        n, labels, comp_stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        min_area = max(1, int(round(p.min_blob_area_px * p.scale * p.scale)))
        inv = 1.0 / p.scale
        pieces = []
        for k in range(1, n):
            if int(comp_stats[k, cv2.CC_STAT_AREA]) < min_area:
                continue
            ys, xs = np.nonzero(labels == k)
            pieces.extend(self._split_at_foot_steps(xs, ys, min_area) if p.split_range_ratio > 0 else [(xs, ys)])
        raw = []
        stats = np.array([_piece_stats(xs, ys) for xs, ys in pieces]).reshape(-1, 5)
        for k, (xs, ys) in enumerate(pieces):
            area = int(stats[k][cv2.CC_STAT_AREA])
            uc = float(np.median(xs))
            kn = known[ys, xs]
            pos = far_pos = None
            s_geo = 0.0
            known_pos = False
            if kn.sum() >= max(5, area // 4):
                # stereo / given depth: the median 3-D point of the blob
                rho = float(np.median(rho_g[ys, xs][kn]))
                if rho > 0:
                    vi = int(np.median(ys))
                    ui = int(round(uc))
                    z = 1.0 / rho
                    pos = (g.mount_m[0] + g.ray_r[0][vi, ui] * z, g.mount_m[1] + g.ray_r[1][vi, ui] * z)
                    known_pos = True
            if pos is None and p.contact_method == "contact" and contact_row is not None:
                # monocular: per column of the blob, the lowest row of its run of pixels that do
                # not move as the floor would (contact_row): the object's foot on the floor;
                # columns whose contact is above the blob or far below it belong to something else
                x0b, wb = int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_WIDTH])
                y0b, hb = int(stats[k, cv2.CC_STAT_TOP]), int(stats[k, cv2.CC_STAT_HEIGHT])
                cr = contact_row[x0b:x0b + wb]
                colmass = np.bincount(xs - x0b, minlength=wb)
                ok = (cr >= y0b + hb // 2) & (cr <= y0b + hb + p.contact_margin_px) & (colmass >= 0.3 * colmass.max())
                if ok.any():
                    vi = float(np.median(cr[ok]))
                    pos = g.floor_point_sub(uc, vi)
            if pos is None and p.contact_method == "bottom":
                # monocular: the blob's lowest row per column is where it stands on the floor
                y0_blob = int(stats[k, cv2.CC_STAT_TOP])
                cols_ = xs - xs.min()
                bottom = np.full(cols_.max() + 1, -1)
                np.maximum.at(bottom, cols_, ys)
                seen = bottom >= 0
                cut = view_bottom is not None and bool(np.median(
                    bottom[seen] >= view_bottom[xs.min() + np.flatnonzero(seen)]))
                if cut:
                    # its foot is below what the view can show (the image bottom, or the rows the
                    # motion uncovered): the contact is only a bound, range <= that row's floor range
                    near = self._below_view(uc, float(np.median(bottom[seen])))
                    if near is None:
                        continue
                    pos, s_geo, far_pos = near
                else:
                    # the dense flow smears the object's motion onto the floor below it: take the
                    # smear off (contact_smear_px, at scale 1), unless the images themselves place the foot
                    vi = self._refined_contact(xs, ys, bottom, seen)
                    if vi is None:
                        vi = float(np.percentile(bottom[seen], p.contact_percentile)) - p.contact_smear_px * p.scale
                    vi = max(vi, float(y0_blob))
                    pos = g.floor_point_sub(uc, vi)
                    if pos is None:
                        continue      # its foot is above the horizon: no floor contact to place it by
                    s_geo = self._contact_range_sigma(uc, vi, pos)
                    far_pos = pos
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
            if not known_pos and not self._person_sized(stats[k], uc, far_pos if far_pos is not None else pos):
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
            sides = self._sides_cut(stats[k], view)
            if sides == 2:
                # no edge of it in view: not placeable, and what the whole scene drifting against
                # the egomotion (a calibration or egomotion fault) looks like; a person fills the
                # view only nearer than ~0.5 m, where guidance has long stopped for it
                if self._view_wide % 150 == 0:
                    log.warning("moving: a mover spans the whole view (the scene moving against the "
                                "egomotion: camera calibration or odometry?); not taken for an object (%d times)",
                                self._view_wide + 1)
                self._view_wide += 1
                continue
            # the model's share, and the contact's pixel uncertainty through the floor's geometry
            # (a row at 6 m spans ~0.7 m of floor at the work scale, at 2 m ~0.07 m)
            s_r = math.hypot(p.range_sigma_rel * r + p.range_sigma_m, s_geo)
            # the bearing of the blob's median column: the person's centre up to the flow's smear
            # on either side, whose imbalance (uniform over flow_blur_px) moves it; not the whole
            # width (a person 1.5 m away is 60 px wide, its centre known to a few px); cut by a
            # side of the view, its centre is anywhere over the part seen
            s_b = max((width_px if sides else p.flow_blur_px) / (math.sqrt(12.0) * g.fx), 0.01) * r
            J = np.array([[ex, -ey], [ey, ex]])
            cov = J @ np.diag([s_r * s_r, s_b * s_b]) @ J.T
            x0, y0 = int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_TOP])
            x1 = x0 + width_px - 1
            y1 = y0 + int(stats[k, cv2.CC_STAT_HEIGHT]) - 1
            radial = self._radial(xs, ex)
            if radial is not None:
                # placed at the foot the column test found (the lower edge of its row), its range
                # known to that row's floor spread
                foot = g.floor_point_sub(uc, radial[3])
                if foot is not None:
                    fx_, fy_ = foot[0] - cx_, foot[1] - cy_
                    rf = math.hypot(fx_, fy_)
                    x = foot[0] + fx_ / rf * p.object_depth_offset_m
                    y = foot[1] + fy_ / rf * p.object_depth_offset_m
                s_r = max(s_r, radial[2])
                cov = J @ np.diag([s_r * s_r, s_b * s_b]) @ J.T
            raw.append(dict(area=area, bbox=(x0, y0, x1, y1), cent=(float(xs.mean()), float(ys.mean())),
                            pos=np.array([x, y]), cov=cov, d2=float(np.mean(d2[ys, xs])), radial=radial))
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
            rad = [b["radial"] for b in members if b["radial"] is not None]
            radial = None
            if rad:
                wr = np.array([1.0 / r[1] ** 2 for r in rad])
                radial = (float(sum(wi * r[0] for wi, r in zip(wr, rad)) / wr.sum()), float(1.0 / math.sqrt(wr.sum())))
            blobs.append(Blob(area_px=int(round(area * inv * inv)),
                              bbox_px=(int(x0 * inv), int(y0 * inv), int(round((x1 + 1) * inv)) - 1,
                                       int(round((y1 + 1) * inv)) - 1),
                              centroid_px=(cu * inv, cv_ * inv), position_m=(float(pos[0]), float(pos[1])),
                              position_cov_m2=cov, mean_d2=float(md2),
                              radial_mps=None if radial is None else radial[0],
                              radial_sigma_mps=0.0 if radial is None else radial[1]))
        return blobs

    def _split_at_foot_steps(self, xs, ys, min_area: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """One connected group of moving pixels may hold several objects side by side in the
        image at different ranges (a walker passing behind a nearer one, two people the dense
        flow's smear joins): where the group's lowest row per column (its foot on the floor)
        steps by at least `split_min_rows_px` and by `split_range_ratio` in floor range, it is
        cut into pieces by columns, each then placed by its own foot. A step is judged on the
        median foot row of `split_window_px` columns either side (a person's foot row is flat
        across its width), and every piece is at least twice that wide (the smear's rounded
        corners at a group's sides are no object of their own). The blob merge after this
        joins pieces that still land within merge_distance_m of each other."""
        p, g = self.p, self.geom
        x_min = int(xs.min())
        # a connected group spans its columns without a gap: every column has a lowest row
        bottom = np.full(int(xs.max()) - x_min + 1, -1)
        np.maximum.at(bottom, xs - x_min, ys)
        w = max(2, int(round(p.split_window_px * p.scale)))
        n = bottom.size
        if n < 4 * w:
            return [(xs, ys)]
        rho = g.rho_floor[bottom, np.arange(n) + x_min]
        # medians of the w columns starting at each column; a cut before column i compares the
        # window ending there (starting at i - w) with the one starting at i
        med_row = np.median(np.lib.stride_tricks.sliding_window_view(bottom, w), axis=1)
        med_rho = np.median(np.lib.stride_tricks.sliding_window_view(rho, w), axis=1)
        i = np.arange(2 * w, n - 2 * w + 1)
        step_rows = np.abs(med_row[i - w] - med_row[i])
        hi = np.maximum(med_rho[i - w], med_rho[i])
        lo = np.minimum(med_rho[i - w], med_rho[i])
        # rho 0: a foot above the horizon (no floor to place it by) is far
        far_step = np.where(lo > 0, hi >= p.split_range_ratio * lo, hi > 0)
        ok = (step_rows >= p.split_min_rows_px * p.scale) & far_step
        steps = sorted(zip(step_rows[ok].tolist(), i[ok].tolist()), reverse=True)
        cuts: list[int] = []
        for _, c_new in steps:                             # the largest steps first
            if all(abs(c_new - c) >= 2 * w for c in cuts):
                cuts.append(c_new)
        if not cuts:
            return [(xs, ys)]
        edges = [0] + sorted(cuts) + [n]
        rel = xs - x_min
        pieces = [(xs[sel], ys[sel]) for sel in ((rel >= c0) & (rel < c1) for c0, c1 in zip(edges[:-1], edges[1:]))]
        if any(px.size < min_area for px, _ in pieces):
            return [(xs, ys)]           # a sliver: too little to place an object by; the group stays whole
        return pieces

    def _radial(self, xs, ex: float):
        """A blob the column test flagged (most of its columns): its radial velocity over the
        ground (outward +, m/s), that velocity's sigma, its range's sigma (m) and its foot row
        (the lower edge of the columns' contact, px of the work image); else None."""
        c = self._col
        if c is None:
            return None
        cols = np.unique(xs)
        mv = c["moving"][cols]
        if np.count_nonzero(mv) < max(2, cols.size // 2):
            return None
        cols = cols[mv]
        rho_o = float(np.median(c["rho_o"][cols]))
        rho_t = float(np.median(c["rho_t"][cols]))
        rho_lo = float(np.median(c["rho_t_lo"][cols]))
        s_o = float(np.median(c["s_o"][cols]))
        if rho_t <= 0 or rho_lo <= 0:
            return None
        d = c["speed"] * max(ex, 0.0)
        ratio = rho_o / rho_t
        s_ratio = ratio * math.hypot(s_o / rho_o, (rho_t - rho_lo) / rho_t)
        w = -d * (ratio - 1.0)
        s_w = max(d * s_ratio, 0.1)
        s_range = 0.5 * (1.0 / rho_lo - 1.0 / rho_t)
        return w, s_w, s_range, float(np.median(c["contact"][cols])) + 0.5

    def _refined_contact(self, xs, ys, bottom, seen) -> float | None:
        """The foot of a blob from the two images rather than the dense flow: per column, near
        the blob's lowest row, each pixel is explained either by the object's motion (the
        blob's median displacement over its lowest rows) or by the floor's (eq. 1 on the ground
        plane); the foot is the row that best splits the column into object above and floor
        below (the maximum of the cumulative evidence, windowed image differences). The median
        over the columns, at the lower edge of that row (sub-pixel v). None: no evidence (too
        little texture, an object moving as the floor would, or off)."""
        p, g = self.p, self.geom
        reach = int(round(p.contact_refine_px * p.scale))
        if reach <= 0 or self._pair is None:
            return None
        gray, base, A, t, mu, mv = self._pair
        x_min = int(xs.min())
        cols = x_min + np.flatnonzero(seen)
        b = bottom[seen]
        # the object's displacement (current -> base image) from its pixels just above its foot
        low = ys >= (bottom[xs - x_min] - reach)
        du = float(np.median(mu[ys[low], xs[low]] - xs[low]))
        dv = float(np.median(mv[ys[low], xs[low]] - ys[low]))
        half = p.contact_refine_window_px // 2
        y0 = max(int(b.min()) - reach - half, self._floor_row0)
        y1 = min(int(b.max()) + reach + half, g.height - 1)
        c0, c1 = max(int(cols.min()) - half, 0), min(int(cols.max()) + half, g.width - 1)
        if y1 - y0 < 2 * half + 2:
            return None
        win = np.s_[y0:y1 + 1, c0:c1 + 1]
        u, v = g.u32[win], g.v32[win]
        fu, fv, _, _, _ = g.project_fast(*(A[k][win] + g.rho_floor32[win] * t[k] for k in range(3)))
        obj = cv2.remap(base, u + np.float32(du), v + np.float32(dv), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        flo = cv2.remap(base, fu, fv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        cur = gray[win].astype(np.float32)
        k = (p.contact_refine_window_px, p.contact_refine_window_px)
        # evidence for the object: how much better its motion explains each pixel than the floor's
        ev = cv2.blur(np.abs(cur - flo.astype(np.float32)), k) - cv2.blur(np.abs(cur - obj.astype(np.float32)), k)
        noise = self._noise_grey()
        rows = np.arange(y0, y1 + 1)
        ci = cols - c0
        lo = np.maximum(b - reach, y0 + half)
        hi = np.minimum(b + reach, y1 - half)
        band = (rows[:, None] >= lo[None, :]) & (rows[:, None] <= hi[None, :])
        e = np.where(band, ev[:, ci], 0.0)
        cum = np.cumsum(e, axis=0)
        best = np.argmax(np.where(band, cum, -np.inf), axis=0)
        # a column speaks when its split is clear: the object's motion better above by more
        # than the noise would make it, over the rows it claims
        gain = cum[best, np.arange(len(ci))]            # e is 0 above the band
        speaks = gain > 2.0 * noise * np.sqrt(np.maximum(best + y0 - lo + 1, 1))
        if np.count_nonzero(speaks) < max(2, len(ci) // 4):
            return None
        return float(np.median(rows[best[speaks]])) + 0.5

    def _contact_range_sigma(self, u: float, v: float, pos) -> float:
        """Range sigma of a floor contact at row v from its pixel uncertainty (the work image's
        quantisation and contact_sigma_px), through the ground plane: |dr/dv| sigma_v."""
        p, g = self.p, self.geom
        s_v = math.hypot(1.0 / math.sqrt(12.0), p.contact_sigma_px * p.scale)
        m = g.mount_m
        r = math.hypot(pos[0] - m[0], pos[1] - m[1])
        nearer = g.floor_point_sub(u, min(v + s_v, g.height - 1))
        farther = g.floor_point_sub(u, max(v - s_v, 0.0))
        r_near = r if nearer is None else math.hypot(nearer[0] - m[0], nearer[1] - m[1])
        if farther is None:
            return max(p.max_range_m - r, r - r_near)      # up to the horizon: no range to speak of
        r_far = math.hypot(farther[0] - m[0], farther[1] - m[1])
        return 0.5 * (r_far - r_near)

    def _below_view(self, u: float, v_bottom: float):
        """A blob cut by the bottom of the view: its floor contact is below row v_bottom, so its
        seen surface is between near_min_range_m and the floor range of that row from the
        camera. Returns (position at the middle, its uniform sigma, position at the far end)."""
        p, g = self.p, self.geom
        far = g.floor_point_sub(u, v_bottom)
        if far is None:
            return None
        m = g.mount_m
        dx, dy = far[0] - m[0], far[1] - m[1]
        r_far = math.hypot(dx, dy)
        r_near = min(p.near_min_range_m, r_far)
        k = 0.5 * (r_near + r_far) / max(r_far, 1e-6)
        return (float(m[0] + k * dx), float(m[1] + k * dy)), (r_far - r_near) / math.sqrt(12.0), far

    @staticmethod
    def _sides_cut(st, view) -> int:
        """How many of the view's sides (left, right; in the blob's rows) a blob's box reaches."""
        if view is None:
            return 0
        x0, y0 = int(st[cv2.CC_STAT_LEFT]), int(st[cv2.CC_STAT_TOP])
        x1, y1 = x0 + int(st[cv2.CC_STAT_WIDTH]) - 1, y0 + int(st[cv2.CC_STAT_HEIGHT]) - 1
        cols = np.flatnonzero(view[y0:y1 + 1].any(axis=0))
        if cols.size == 0:
            return 0
        return int(x0 <= cols[0] + 1) + int(x1 >= cols[-1] - 1)

    def _person_sized(self, st, uc: float, pos) -> bool:
        """A soft size prior for a blob placed on the floor at pos (monocular): what stands there
        must reach up to min_object_height_m (unless the blob is cut by the top of the image) and
        be no wider than max_object_width_m plus the smear of the flow (flow_blur_px). Rejects
        floor noise near the robot (flat) and smeared far blobs whose contact came out too near."""
        p, g = self.p, self.geom
        x0, y0, w = int(st[cv2.CC_STAT_LEFT]), int(st[cv2.CC_STAT_TOP]), int(st[cv2.CC_STAT_WIDTH])
        ui = int(np.clip(round(uc), 0, g.width - 1))
        d = math.hypot(pos[0] - g.mount_m[0], pos[1] - g.mount_m[1])
        top_cut = y0 <= int(round(p.border_px * p.scale)) + 1
        if not top_cut:
            rx, ry, rz = (g.ray_r[i][y0, ui] for i in range(3))
            z = d / max(math.hypot(rx, ry), 1e-6)
            if g.mount_m[2] + rz * z < p.min_object_height_m:
                return False
        width_m = max(0.0, w - p.flow_blur_px) / g.fx * d
        return width_m <= p.max_object_width_m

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
