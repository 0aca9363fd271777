"""Someone walking head-on, seen from far: the looming test (issue 6).

Why a test of its own. A person walking straight at the robot moves in the image exactly as
a static thing nearer than them would (radial flow from the focus of expansion, only
faster), and the people detector's gate cannot tell the two apart without the person's foot,
which near the horizon moves like the floor around it. At 7 m, between frames 0.1 s apart,
the walker's head moves ~1.5 px and a static thing standing where the walker stands ~0.6 px;
the floor just below the walker's feet ~0.4 px, too little to measure against the flow's
noise. Stepping aside in time needs the walker at ~6 m or more (a perfect track from 4.5 m
was too late in `sidewalk`, from 6 m it was enough).

The test, over a long baseline (`baseline_s`, 0.4 s: the floor below a walker at 7 m then
moves ~1.5 px). A static thing standing on the floor hides the floor behind it, so the floor
seen below it in the same image column is nearer than it and reaches the camera sooner: its
time to contact is the shorter. A thing whose time to contact is much shorter than that of
the floor seen just below it is not a static thing standing there: it comes toward the robot
(or it hangs above the floor nearer than it, a table top or a shelf: the robot has to keep
clear of those too). Its range is at least that floor's (the floor below is in front of its
feet), so the speed it closes at is at least that range over its time to contact, and its own
speed over the ground at least that less the robot's.

The flow: Lucas-Kanade (OpenCV) on good features in the region ahead where such a person
would be (the robot's path, `half_width_m` either side, from `near_m` out), from the newest
frame back to the one `baseline_s` before, with the rotation from egomotion as the initial
guess and the forward-backward check; then the perception's own depth stage (derotation,
FOE, time to contact, the floor) on those vectors. The groups it finds are measurements for
a tracker of their own; its confirmed tracks are moving objects like the people detector's.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from hal.schema import setting
from robotapp.perception.arrays import stack_columns
from robotapp.perception.camera import CameraModel
from robotapp.perception.depth import DepthResult, DepthStage, structure_tensor
from robotapp.perception.tracking import Measurement, MultiTracker, Track, TrackerParams
from robotapp.perception.trackers import FlowField

__all__ = ["LoomingParams", "LoomingFlow", "LoomingWatch", "looming_groups", "LoomingGroup"]

#: track ids of the looming watch start here, apart from the people detector's
ID_BASE = 1_000_000


@dataclass(frozen=True)
class LoomingParams:
    enabled: bool = setting(True, doc="watch the path ahead for someone walking head-on (the looming test)")
    baseline_s: float = setting(0.4, gt=0, le=1.0, doc="flow between the newest frame and the one this long before")
    run_every: int = setting(2, ge=1, le=30, doc="run on every n-th run of the people detector (in its worker when it has one), which runs every frame: every other frame, as when the detector ran every other frame (every 4th frame was too few hits: sidewalk's walker was tracked too late; every frame made more false looms of walls seen head-on: doorway seed 0 walked the user into a wall)")
    max_misses: int = setting(12, ge=0, doc="consecutive runs without its group that drop a confirmed looming track (0.8 s: the test runs every other frame)")
    min_speed_mps: float = setting(0.3, ge=0, doc="only while the robot walks forward at least this fast")
    max_yaw_rad: float = setting(0.15, gt=0, doc="... and turned less than this over the baseline")
    half_width_m: float = setting(1.2, gt=0, doc="the region watched: this far either side of the path ...")
    near_m: float = setting(3.0, gt=0, doc="... from this range out (nearer, the people detector sees a walker well)")
    max_features: int = setting(300, ge=10, le=3000, doc="good features tracked in the region")
    feature_quality: float = setting(0.001, gt=0, lt=1, doc="good features to track: quality level (low: a concrete floor has weak corners beside a person's)")
    feature_spacing_px: int = setting(4, ge=1, doc="good features to track: least distance")
    lk_window_px: int = setting(9, ge=5, le=61, doc="Lucas-Kanade window (small: a window across a person's outline mixes their motion into the background's)")
    lk_levels: int = setting(2, ge=0, le=6, doc="Lucas-Kanade pyramid levels (the rotation is in the initial guess)")
    crop_margin_px: int = setting(32, ge=0, doc="the flow works on the region and this margin (the motion's reach)")
    fb_max_px: float = setting(0.5, gt=0, doc="forward-backward check: largest round-trip error")
    rot_min_vectors: int = setting(20, ge=1, doc="its depth stage fits the residual rotation from this many vectors on, "
                                   "whatever the frame stage's rot_min_vectors (over this baseline the gyro's error is four "
                                   "times a 3-frame span's; 20 is what the fit itself needs: foe_min_vectors)")
    band_px: float = setting(6.0, gt=0, doc="the floor below a point: within this many columns of it")
    min_floor_flow_px: float = setting(1.0, ge=0, doc="a floor point counts only where the floor's flow is this large (measurable)")
    ratio: float = setting(1.6, gt=1, doc="looming: the thing's time to contact at most the floor's below it over this")
    min_radial_px: float = setting(2.0, gt=0, doc="... measured on at least this much radial flow")
    group_gap_px: float = setting(10.0, gt=0, doc="looming points closer than this (columns) are one thing")
    min_points: int = setting(3, ge=1, doc="a thing needs this many looming points")
    min_height_m: float = setting(0.08, ge=0, doc="points lower than this (at their static depth) are floor")
    max_height_m: float = setting(2.0, gt=0, doc="points higher than this (at their static depth) cannot be hit")
    min_walker_speed_mps: float = setting(0.6, ge=0, doc="a track is confirmed once it walks this fast (a static thing whose time to contact was read 30 % short reads ~0.4 m/s)")
    max_speed_mps: float = setting(3.0, gt=0, doc="a thing faster than this over the ground is no walker: not reported")
    range_sigma_rel: float = setting(0.15, ge=0, doc="range sigma of a group, per m (its floor is a bound, not its foot)")
    bearing_sigma_rad: float = setting(0.03, ge=0, doc="bearing sigma of a group")
    radial_sigma_mps: float = setting(1.0, gt=0, doc="least sigma of a group's speed toward the robot (range over time to contact): loose, so that the track's own positions over time carry its speed (beside a near pillar's edge the floor seen past it made the pillar loom, run after run, at ~1 m/s; its track's range fell at the robot's 0.4 m/s)")
    detector_merge_m: float = setting(1.2, ge=0, doc="a looming track this near a people-detector track is that person: the detector's is reported")


@dataclass(frozen=True)
class LoomingGroup:
    """A thing that looms faster than the floor below it: robot frame, the camera's view."""
    bearing_rad: float          # from the camera, + left
    range_m: float              # the middle of the two below
    range_min_m: float          # the floor's seen below it: it is at least this far
    range_max_m: float          # the floor's at its lowest point: standing, it is at most this far
    ttc_s: float                # its time to contact (median of its points)
    closing_mps: float          # range / ttc: the speed it and the robot close at
    points: int


def looming_groups(res: DepthResult, cam: CameraModel, travel_m: float, p: LoomingParams) -> list[LoomingGroup]:
    """The looming test on one depth result (see the module's doc); travel_m: the camera's
    forward travel over the result's baseline."""
    n = res.n
    if n == 0 or res.radial_px is None or res.speed_fwd_mps <= 1e-6 or travel_m <= 1e-6:
        return []
    ux1, uy1 = cam.undistort_px(res.x1_px, res.y1_px)
    xn, yn = cam.normalise(ux1, uy1)
    zf = cam.floor_depth(xn, yn)                       # the floor's depth along each ray, now
    f = cam.fx
    ttc_floor = zf / res.speed_fwd_mps
    # how far the floor moved there over the baseline (radially: d0 Tz / (Z + Tz)); where that
    # is too little to measure, a point passing the floor test says nothing
    d0 = np.hypot(xn * f - res.foe.x_px, yn * f - res.foe.y_px)
    floor_flow = d0 * travel_m / (zf + travel_m)
    floor_ok = res.floor & np.isfinite(zf) & (floor_flow >= p.min_floor_flow_px)
    thing = (~res.floor & np.isfinite(res.ttc_s) & (res.ttc_s > 0) & (res.radial_px >= p.min_radial_px)
             & ~res.inconsistent & (res.height_m >= p.min_height_m) & (res.height_m <= p.max_height_m))
    if not thing.any() or not floor_ok.any():
        return []
    fi = np.nonzero(floor_ok)[0]
    ti = np.nonzero(thing)[0]
    # For each thing point, the highest floor point below the lowest thing point of its band
    # of columns: the floor under the thing itself. (The highest below the point alone may be
    # floor seen past the thing's edge: beside the edge of a pillar 1.4 m away, floor 4 m away.)
    ob = np.nonzero(~res.floor & np.isfinite(uy1))[0]
    near_cols = np.abs(ux1[ti][:, None] - ux1[ob][None, :]) <= p.band_px
    lowest = np.max(np.where(near_cols, uy1[ob][None, :], -np.inf), axis=1)
    dx = np.abs(ux1[ti][:, None] - ux1[fi][None, :])
    below = (dx <= p.band_px) & (uy1[fi][None, :] > lowest[:, None])
    row = np.where(below, uy1[fi][None, :], np.inf)
    j = np.argmin(row, axis=1)
    has = np.isfinite(row[np.arange(ti.size), j])
    ti, j = ti[has], fi[j[has]]
    # the floor's time to contact there, or what was measured there if shorter: near the horizon
    # a far wall passes the floor test, and its own (short) time to contact must not count as
    # the floor's (the floor's at that pixel would be twice as long)
    ttc_ref = np.where(res.ttc_s[j] > 0, np.fmin(ttc_floor[j], res.ttc_s[j]), ttc_floor[j])
    loom = res.ttc_s[ti] * p.ratio <= ttc_ref
    ti, j = ti[loom], j[loom]
    if ti.size < p.min_points:
        return []
    # Its range: at least the floor's below it (in front of its feet), at most the floor's at
    # its own lowest point if it stands on the floor (its feet are there or lower): the
    # estimate is the middle, the spread half the difference.
    range_floor = _floor_range(cam, xn[j], yn[j], zf[j])
    range_foot = _floor_range(cam, xn[ti], yn[ti], zf[ti])
    order = np.argsort(ux1[ti])
    cols = ux1[ti][order]
    cuts = np.nonzero(np.diff(cols) > p.group_gap_px)[0] + 1
    out = []
    for part in np.split(np.arange(order.size), cuts):
        if part.size < p.min_points:
            continue
        k = order[part]
        ttc = float(np.median(res.ttc_s[ti[k]]))
        near = float(np.median(range_floor[k]))
        foot = float(np.min(range_foot[k]))            # the lowest point's: the nearest floor range
        far = foot if math.isfinite(foot) and foot >= near else near
        r = (near + far) / 2
        col = float(np.median(cols[part]))
        bearing = math.atan2(cam.cx - col, f)
        if abs(r * math.sin(bearing)) > p.half_width_m:
            continue                                   # beside the path: no one walking at the robot
        out.append(LoomingGroup(bearing, r, near, far, ttc, r / max(ttc, 1e-6), int(part.size)))
    return out


def _floor_range(cam: CameraModel, xn: np.ndarray, yn: np.ndarray, zf: np.ndarray) -> np.ndarray:
    """Ground range from the camera's mount of the floor point on each ray (inf above the horizon)."""
    P = stack_columns(xn * zf, yn * zf, zf)
    xy = cam.camera_to_robot(np.where(np.isfinite(P), P, 0.0))[:, :2]
    r = np.hypot(xy[:, 0] - cam.mount_m[0], xy[:, 1] - cam.mount_m[1])
    return np.where(np.isfinite(zf), r, np.inf)


class LoomingFlow:
    """One run of the test: the flow from `gray` back to `base`, the depth stage, the groups.
    Keeps nothing between runs but its image regions (it may run in the people detector's
    worker process).

    cam: the perception's CameraModel; pc: the perception parameters (its depth stage's)."""

    def __init__(self, cam: CameraModel, pc, params: LoomingParams):
        self.cam = cam
        self.p = params
        self.depth = DepthStage(cam, dataclasses.replace(pc, rot_min_vectors=params.rot_min_vectors))
        self._roi = None

    def run(self, base: np.ndarray, gray: np.ndarray, t0_ns: int, t1_ns: int,
            motion: tuple[float, float, float]) -> list[LoomingGroup]:
        """motion: (dx, dy, dyaw) of the robot from base's time to gray's (egomotion)."""
        R_c, T_c = self.cam.relative_motion(*motion)
        field = self._flow(base, gray, t0_ns, t1_ns, R_c)
        if field is None:
            return []
        res = self.depth.run(field, R_c, T_c, True)
        return looming_groups(res, self.cam, float(T_c[2]), self.p)

    def _regions(self, shape: tuple[int, int]) -> tuple[tuple[int, int, int, int], list[np.ndarray]]:
        """Where a walker on the path from near_m out is in the image: the crop the flow works
        on (y0, y1, x0, x1: the region and a margin for the motion) and, in it, the masks above
        the horizon and below it, each given half the features (the floor's texture is often
        weaker than a person's or a wall's, and the test needs both)."""
        if self._roi is None or self._roi[0] != shape:
            cam, p = self.cam, self.p
            h, w = shape
            half = cam.fx * p.half_width_m / p.near_m
            x0, x1 = int(max(0, cam.cx - half)), int(min(w, cam.cx + half + 1))
            # the floor at near_m straight ahead: its image row is the region's lowest
            P_r = np.array([[p.near_m + float(cam.mount_m[0]), 0.0, 0.0]])
            P_c = (P_r - cam.mount_m) @ cam.R_rc
            y_floor = cam.fy * P_c[0, 1] / P_c[0, 2] + cam.cy if P_c[0, 2] > 0 else h
            y_low = int(min(h, max(0, y_floor)))
            y_hor = int(min(y_low, max(0, cam.cy - cam.fy * math.tan(cam.pitch_down_rad))))
            m = p.crop_margin_px
            box = (0, min(h, y_low + m), max(0, x0 - m), min(w, x1 + m))
            up = np.zeros((box[1] - box[0], box[3] - box[2]), np.uint8)
            down = up.copy()
            up[:y_hor, x0 - box[2]:x1 - box[2]] = 255
            down[y_hor:y_low, x0 - box[2]:x1 - box[2]] = 255
            self._roi = (shape, box, [up, down])
        return self._roi[1], self._roi[2]

    def _flow(self, base: np.ndarray, gray: np.ndarray, t0_ns: int, t1_ns: int, R_c: np.ndarray) -> FlowField | None:
        p, cam = self.p, self.cam
        (y0, y1, x0, x1), masks = self._regions(gray.shape)
        cur, prev = gray[y0:y1, x0:x1], base[y0:y1, x0:x1]
        found = [cv2.goodFeaturesToTrack(cur, p.max_features // 2, p.feature_quality, p.feature_spacing_px, mask=m)
                 for m in masks]
        found = [f.reshape(-1, 2) for f in found if f is not None]
        if not found or sum(len(f) for f in found) < p.min_points:
            return None
        pts = np.concatenate(found).astype(np.float32)
        # the initial guess: where the rotation alone puts each point in the base frame
        xn, yn = cam.normalise(pts[:, 0].astype(np.float64) + x0, pts[:, 1].astype(np.float64) + y0)
        b = stack_columns(xn, yn, np.ones_like(xn)) @ R_c.T
        gx, gy = cam.to_px(b[:, 0] / b[:, 2], b[:, 1] / b[:, 2])
        guess = stack_columns(gx - x0, gy - y0).astype(np.float32)
        win = (p.lk_window_px, p.lk_window_px)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)
        p0, st, _ = cv2.calcOpticalFlowPyrLK(cur, prev, pts, guess, winSize=win, maxLevel=p.lk_levels,
                                             criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, pts.copy(), winSize=win, maxLevel=p.lk_levels,
                                                criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        h, w = cur.shape
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.hypot(*(back - pts).T) <= p.fb_max_px)
        ok &= (p0[:, 0] >= 0) & (p0[:, 0] <= w - 1) & (p0[:, 1] >= 0) & (p0[:, 1] <= h - 1)
        if ok.sum() < p.min_points:
            return None
        x1, y1 = pts[ok, 0].astype(np.float64) + x0, pts[ok, 1].astype(np.float64) + y0
        fld = FlowField(p0[ok, 0].astype(np.float64) + x0, p0[ok, 1].astype(np.float64) + y0, x1, y1,
                        np.ones(int(ok.sum())), t0_ns, t1_ns)
        fld.tensor = structure_tensor(gray, x1, y1, self.depth.pc.tensor_half_px)
        return fld


class LoomingWatch:
    """The main process's part: which frames a run compares, and the tracker of what it finds
    (robot-frame tracks like the people detector's, ids from ID_BASE)."""

    def __init__(self, params: LoomingParams, cam_mount_m: tuple[float, float], tracker: TrackerParams | None = None):
        self.p = params
        self.mount = cam_mount_m
        self.tracker_params = dataclasses.replace(tracker or TrackerParams(), min_speed_mps=params.min_walker_speed_mps,
                                                  max_misses=params.max_misses)
        self.reset()

    def reset(self) -> None:
        self._frames: collections.deque = collections.deque()     # (t_ns, gray), oldest first
        self.tracker = MultiTracker(self.tracker_params)
        self._last_ns: int | None = None          # the tracker's time
        self._since = 0
        self.groups: list[LoomingGroup] = []
        self.tracks: list[Track] = []             # confirmed, robot frame at _last_ns

    def push(self, t_ns: int, gray: np.ndarray) -> None:
        """Every frame: keep the ones a run may compare with."""
        self._frames.append((t_ns, gray))
        while len(self._frames) > 2 and (t_ns - self._frames[1][0]) / 1e9 >= self.p.baseline_s:
            self._frames.popleft()

    def due(self, t_ns: int, ego) -> tuple | None:
        """On a people-detector run: (base, t0_ns, motion) when this run should compare frames,
        None when not its turn; (None, t0_ns, motion) when its turn but the robot stands or
        turns (the test needs forward motion: the run finds nothing)."""
        p = self.p
        if not self._frames:           # (the stage makes a watch only when the test is enabled)
            return None
        self._since += 1
        if self._since < p.run_every:
            return None
        self._since = 0
        t0, base = self._frames[0]
        dt = (t_ns - t0) / 1e9
        if dt < 0.75 * p.baseline_s:
            return None
        dx, dy, dyaw = ego.motion_between(t0, t_ns)
        if dx / dt < p.min_speed_mps or abs(dyaw) > p.max_yaw_rad:
            return (None, t0, (dx, dy, dyaw))
        return (base, t0, (dx, dy, dyaw))

    def accept(self, groups: list[LoomingGroup] | None, t_ns: int, ego, v_robot_mps: float) -> list[Track]:
        """The groups of the run at t_ns (None: no run, [] a run that found none)."""
        p = self.p
        if self._last_ns is not None and t_ns > self._last_ns:
            dt = (t_ns - self._last_ns) / 1e9
            dx, dy, dyaw = ego.motion_between(self._last_ns, t_ns)
            self.tracker.predict(dt, math.copysign(math.hypot(dx, dy), dx) / dt, dyaw / dt)
        self._last_ns = t_ns
        if groups is None:
            return self.tracks
        self.groups = groups
        cx, cy = self.mount
        meas = []
        for g in groups:
            speed = g.closing_mps - v_robot_mps          # its own, toward the robot
            if speed > p.max_speed_mps:
                continue
            c, s = math.cos(g.bearing_rad), math.sin(g.bearing_rad)
            r = g.range_m
            sr, sb = math.hypot(p.range_sigma_rel * r, (g.range_max_m - g.range_min_m) / 2), p.bearing_sigma_rad * r
            R = np.array([[c, -s], [s, c]])
            cov = R @ np.diag([sr * sr, sb * sb]) @ R.T
            # its radial velocity over the ground, outward +; sigma: the range bound's share
            meas.append(Measurement((cx + r * c, cy + r * s), cov, -1, -speed,
                                    max(p.radial_sigma_mps, p.range_sigma_rel * g.closing_mps), (cx, cy)))
        tracks = self.tracker.update(meas)
        self.tracks = [dataclasses.replace(t, id=ID_BASE + t.id) for t in tracks
                       if t.confirmed and math.hypot(*t.velocity_mps) <= p.max_speed_mps]
        return self.tracks
