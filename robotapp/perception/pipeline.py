"""Perception: one pass per new frame, flow -> derotation -> FOE -> TTC and depth -> floor ->
obstacle memory -> obstacle map; the safety histogram on demand (guidance asks for it only
when its danger pre-check says so, seed 000 section 3.2)."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from hal.interfaces import Frame
from hal.settings import CameraSettings, DriveSettings
from robotapp.perception.camera import CameraModel
from robotapp.perception.depth import DepthResult, DepthStage, FoeEstimate
from robotapp.perception.egomotion import Egomotion
from robotapp.perception.maps import (ObstacleMemory, SafetyHistogram, obstacle_map, safety_histogram,
                                      to_odom)
from robotapp.perception.stopwatch import Stopwatch
from robotapp.perception.trackers import make_tracker

log = logging.getLogger("robotapp.perception")


@dataclass(eq=False)
class Percept:
    """What perception made of one frame. The sim scores `depth_points` ((N,3): x_px, y_px in
    frame `frame_seq`, Z in m along the optical axis) and draws x, y, u, v."""
    frame_seq: int
    t_ns: int
    flow_method: str
    x: np.ndarray                      # float32 px, base frame
    y: np.ndarray
    u: np.ndarray                      # float32 px over the vector's span of frames
    v: np.ndarray
    depth_points: np.ndarray           # (N,3)
    ttc_s: np.ndarray                  # per vector (nan where undefined)
    foe: FoeEstimate | None
    speed_mps: float                   # robot speed over the flow interval (encoders)
    depth_trusted: bool                # above the speed floor
    obstacle_points: np.ndarray        # (M,2) robot frame, seen in this frame
    memory_points: np.ndarray          # (K,2) robot frame, everything remembered (incl. this frame)
    om_angle_rad: np.ndarray
    om_prox: np.ndarray
    timings_ms: dict = field(default_factory=dict)
    pc: object = None
    result: DepthResult | None = None
    _hist: SafetyHistogram | None = None

    @property
    def n_vectors(self) -> int:
        return int(self.x.size)

    def histogram(self) -> SafetyHistogram:
        if self._hist is None:
            watch = Stopwatch(self.timings_ms)
            pc = self.pc
            self._hist = safety_histogram(self.memory_points, pc.histogram_columns, math.radians(pc.histogram_span_deg),
                                          pc.max_range_m, pc.histogram_depth_bins, pc.column_min_points)
            watch.lap("histogram_ms")
        return self._hist


def _empty(n: int = 0) -> np.ndarray:
    return np.zeros(n, np.float32)


class Perception:
    def __init__(self, cam_settings: CameraSettings, drive: DriveSettings, pc, flow_method: str,
                 cam: CameraModel | None = None):
        self.pc = pc
        self.cam = cam or CameraModel.from_settings(cam_settings)
        self.ego = Egomotion(drive, pc.cf_kp_per_s, pc.cf_ki_per_s2)
        self.tracker = make_tracker(flow_method, pc)
        self.flow_method = self.tracker.name
        self.depth = DepthStage(self.cam, pc)
        self.memory = ObstacleMemory(pc.memory_points, pc.memory_s, pc.memory_in_view_s)
        self.last: Percept | None = None

    @classmethod
    def from_config(cls, config) -> "Perception":
        return cls(config.settings("camera"), config.settings("drive"), config.perception, config.guide.flow_method)

    def update_motion(self, snap) -> None:
        """Every tick: odometry and the complementary filter see every new sample."""
        self.ego.update(snap.encoders, snap.gyro)

    def pose_now(self, t_ns: int) -> tuple[float, float, float]:
        return self.ego.pose_at(t_ns)

    def process(self, frame: Frame, timings: dict | None = None) -> Percept:
        pc, cam = self.pc, self.cam
        tm: dict = {} if timings is None else timings
        watch = Stopwatch(tm)
        gray = frame.gray
        if gray.shape != (cam.height, cam.width):
            raise ValueError(f"frame {gray.shape[1]}x{gray.shape[0]} does not match the camera model "
                             f"{cam.width}x{cam.height}")
        fld = self.tracker.track(gray, frame.t_ns)
        watch.lap("flow_ms")
        pose = self.ego.pose_at(frame.t_ns)
        if fld is None or fld.size == 0:
            self.memory.expire(frame.t_ns, pose, cam.hfov_rad / 2, pc.max_range_m, False, float(cam.mount_m[0]))
            mem = self.memory.points_robot(pose)
            ang, prox = obstacle_map(mem, np.zeros(0), math.radians(pc.histogram_span_deg), math.radians(pc.om_bin_deg),
                                     math.radians(pc.om_margin_deg), pc.om_kp_m2, pc.om_unknown)
            p = Percept(frame.seq, frame.t_ns, self.flow_method, _empty(), _empty(), _empty(), _empty(),
                        np.zeros((0, 3)), _empty(), None, 0.0, False, np.zeros((0, 2)), mem, ang, prox, tm, pc)
            self.last = p
            return p
        dx, dy, dyaw = self.ego.motion_between(fld.t0_ns, fld.t1_ns)
        dt = max((fld.t1_ns - fld.t0_ns) / 1e9, 1e-6)
        speed = math.hypot(dx, dy) / dt
        forward = dx > 0
        R_c, T_c = cam.relative_motion(dx, dy, dyaw)
        trust = forward and speed >= pc.min_depth_speed_mps
        res = self.depth.run(fld, R_c, T_c, trust, watch)
        obst = res.xy_robot_m[res.obstacle]
        if trust:
            self.memory.add(to_odom(obst, pose), frame.t_ns)
        self.memory.expire(frame.t_ns, pose, cam.hfov_rad / 2, pc.max_range_m, trust, float(cam.mount_m[0]))
        mem = self.memory.points_robot(pose)
        seen = res.valid
        known = np.arctan2(res.xy_robot_m[seen, 1], res.xy_robot_m[seen, 0]) if trust else np.zeros(0)
        ang, prox = obstacle_map(mem, known, math.radians(pc.histogram_span_deg), math.radians(pc.om_bin_deg),
                                 math.radians(pc.om_margin_deg), pc.om_kp_m2, pc.om_unknown)
        watch.lap("map_ms")
        v = res.valid
        depth_points = np.stack([res.x1_px[v], res.y1_px[v], res.depth_m[v]], axis=1)
        p = Percept(frame.seq, frame.t_ns, self.flow_method,
                    fld.x0.astype(np.float32), fld.y0.astype(np.float32),
                    (fld.x1 - fld.x0).astype(np.float32), (fld.y1 - fld.y0).astype(np.float32),
                    depth_points, res.ttc_s, res.foe, speed, trust, obst, mem, ang, prox, tm, pc, res)
        self.last = p
        return p

    def reset_memory(self) -> None:
        self.memory.clear()
