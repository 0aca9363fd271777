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
from robotapp.perception.depth import DepthResult, DepthStage, FoeEstimate, structure_tensor
from robotapp.perception.egomotion import Egomotion
from robotapp.perception.maps import (ObstacleMemory, SafetyHistogram, floor_in_view, obstacle_map, safety_histogram,
                                      to_odom)
from robotapp.perception.movers import phantom_movers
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
    free_points: np.ndarray | None = None   # (F,2) robot frame: floor seen free (remembered); None: not measured
    view_vectors: int | None = None     # flow vectors in the middle half of the image (None: not measured)
    short_vectors: int = 0              # the last this many vectors span one frame (FlowField.short)
    view_bearing_rad: np.ndarray | None = None  # bearing of every flow vector (left positive): where the view has texture
    settled_points: np.ndarray | None = None    # (S,2) robot frame: the memory's settled cells, once asked for
    settled_fn: object = None                   # ... made by this on demand (rarely needed: not on every frame)
    cell_points: np.ndarray | None = None       # (C,2) robot frame: every remembered cell, confirmed or not, once asked for
    cells_fn: object = None                     # ... made by this on demand (creeping, with creep_every_cell)

    @property
    def n_vectors(self) -> int:
        return int(self.x.size)

    def settled(self) -> np.ndarray:
        """The remembered obstacles seen long enough to stay put (walls, contacts; not people
        walking past). Unmeasured: all of memory_points."""
        if self.settled_points is None:
            self.settled_points = self.settled_fn() if self.settled_fn is not None else self.memory_points
        return self.settled_points

    def all_cells(self) -> np.ndarray:
        """Every remembered obstacle cell, the ones seen in one frame only too (a bare wall's
        few vectors rarely land in one cell twice). Unmeasured: memory_points."""
        if self.cell_points is None:
            self.cell_points = self.cells_fn() if self.cells_fn is not None else self.memory_points
        return self.cell_points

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
        self.memory = ObstacleMemory(pc.memory_points, pc.memory_s, pc.memory_in_view_s, pc.confirm_cell_m,
                                     pc.confirm_frames, pc.settled_frames, pc.memory_travel_mps)
        # where the floor was seen: free space up to there (a bare wall shows no vectors, but
        # it hides the floor behind it)
        self.free = ObstacleMemory(pc.memory_points, pc.free_memory_s, pc.memory_in_view_s, pc.confirm_cell_m, 1)
        self.last: Percept | None = None

    def _in_view(self, xy_robot_m: np.ndarray) -> np.ndarray:
        return floor_in_view(self.cam, xy_robot_m)

    @classmethod
    def from_config(cls, config) -> "Perception":
        return cls(config.settings("camera"), config.settings("drive"), config.perception, config.guide.flow_method)

    def update_motion(self, snap) -> None:
        """Every tick: odometry and the complementary filter see every new sample."""
        self.ego.update(snap.encoders, snap.gyro)

    def pose_now(self, t_ns: int) -> tuple[float, float, float]:
        return self.ego.pose_at(t_ns)

    def process(self, frame: Frame, timings: dict | None = None, movers=None) -> Percept:
        """movers: the people detector's last MovingResult, or None (movers.py)."""
        pc, cam = self.pc, self.cam
        tm: dict = {} if timings is None else timings
        watch = Stopwatch(tm)
        gray = frame.gray
        if gray.shape != (cam.height, cam.width):
            raise ValueError(f"frame {gray.shape[1]}x{gray.shape[0]} does not match the camera model "
                             f"{cam.width}x{cam.height}")
        fld = self.tracker.track(gray, frame.t_ns, self._max_span(frame.t_ns))
        watch.lap("flow_ms")
        pose = self.ego.pose_at(frame.t_ns)
        if fld is None or fld.size == 0:
            self.memory.expire(frame.t_ns, pose, cam.hfov_rad / 2, pc.max_range_m, False, float(cam.mount_m[0]),
                               "out_of_view", self._in_view)
            mem = self.memory.points_robot(pose)
            ang, prox = obstacle_map(mem, np.zeros(0), math.radians(pc.histogram_span_deg), math.radians(pc.om_bin_deg),
                                     math.radians(pc.om_margin_deg), pc.om_kp_m2, pc.om_unknown)
            p = Percept(frame.seq, frame.t_ns, self.flow_method, _empty(), _empty(), _empty(), _empty(),
                        np.zeros((0, 3)), _empty(), None, 0.0, False, np.zeros((0, 2)), mem, ang, prox, tm, pc)
            p.view_vectors = 0
            p.view_bearing_rad = np.zeros(0)
            self.free.expire(frame.t_ns, pose, cam.hfov_rad / 2, pc.max_range_m, False, float(cam.mount_m[0]), "all",
                             self._in_view)
            self._remembered(p, pose)
            self.last = p
            return p
        fld.tensor = structure_tensor(gray, fld.x1, fld.y1, pc.tensor_half_px)
        watch.lap("tensor_ms")
        dx, dy, dyaw = self.ego.motion_between(fld.t0_ns, fld.t1_ns)
        dt = max((fld.t1_ns - fld.t0_ns) / 1e9, 1e-6)
        speed = math.hypot(dx, dy) / dt
        forward = dx > 0
        R_c, T_c = cam.relative_motion(dx, dy, dyaw)
        trust = forward and speed >= pc.min_depth_speed_mps
        res = self.depth.run(fld, R_c, T_c, trust, watch)
        short = fld.short
        if short is not None and short.size:          # one-frame vectors after the rest
            short.tensor = structure_tensor(gray, short.x1, short.y1, pc.tensor_half_px)
            sR_c, sT_c = cam.relative_motion(*self.ego.motion_between(short.t0_ns, short.t1_ns))
            res = res.joined(self.depth.run_short(res, short, sR_c, sT_c, T_c, trust))
            fld = fld.joined(short)
            watch.lap("short_ms")
        if pc.mover_veto and movers is not None:
            # obstacle vectors that are phantoms of what moves (movers.py) are no obstacles
            ob = np.nonzero(res.obstacle)[0]
            res.obstacle[ob] = ~phantom_movers(movers, res.x1_px[ob], res.y1_px[ob], res.depth_m[ob],
                                               pc.mover_dilate_px, pc.mover_depth_ratio)
        obst = res.xy_robot_m[res.obstacle]
        if trust:
            self.memory.add(to_odom(obst, pose), frame.t_ns, height_m=res.height_m[res.obstacle])
            # floor_at_ray: a floor point is where its ray meets the floor, exactly; its flow
            # depth, with little flow, can be several times too far and put floor seen free
            # behind a wall (open-space-person, seed 2: 1.7 m beyond the hall's wall)
            at = res.floor_xy_m if pc.floor_at_ray else res.xy_robot_m
            floor = at[res.floor & res.valid & np.isfinite(at[:, 0])]
            self.free.add(to_odom(floor, pose), frame.t_ns)
            if pc.see_through:
                self.memory.see_through(floor, pose, cam.mount_m, pc.see_through_margin_m,
                                        pc.see_through_depth_ratio)
        # without fresh depth nothing replaces the memories: the floor keeps, and so does what is out of view
        self.free.expire(frame.t_ns, pose, cam.hfov_rad / 2, pc.max_range_m, trust, float(cam.mount_m[0]),
                         "none" if trust else "all", self._in_view)
        self.memory.expire(frame.t_ns, pose, cam.hfov_rad / 2, pc.max_range_m, trust, float(cam.mount_m[0]),
                           "none" if trust else "out_of_view", self._in_view)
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
        p.short_vectors = 0 if short is None else short.size
        p.view_vectors = int(np.count_nonzero(np.abs(fld.x1 - cam.width / 2) < cam.width / 4))
        ux1, _ = cam.undistort_px(fld.x1, fld.y1)
        p.view_bearing_rad = np.arctan2(cam.cx - ux1, cam.fx)     # from the camera; its pitch barely changes it
        self._remembered(p, pose)
        self.last = p
        return p

    def _remembered(self, p: Percept, pose: tuple[float, float, float]) -> None:
        """The floor seen free now, and the obstacle memory's settled cells and all its cells
        on demand, in the robot frame at `pose`."""
        p.free_points = self.free.points_robot(pose)
        p.settled_fn = lambda: self.memory.points_robot(pose, settled=True)
        p.cells_fn = lambda: self.memory.points_robot(pose, confirmed=False)

    def _max_span(self, t_ns: int) -> int:
        """Frames a two-frame vector may span so that the rotation it carries stays within the
        flow core's reach (the yaw rate from egomotion, the frame interval from the last frame)."""
        last = self.last
        dt = (t_ns - last.t_ns) / 1e9 if last is not None and t_ns > last.t_ns else 1 / 30
        rot_px = abs(self.ego.yaw_rate_rps) * dt * self.cam.fx
        return max(1, int(self.pc.seed_max_rotation_px / max(rot_px, 1e-6)))

    def remember_contact(self, xy_robot: np.ndarray, t_ns: int) -> None:
        """Where the body touched something (a bump, a stalled wheel): an obstacle for certain,
        even one the camera cannot see (a bare wall, glass), so that the next move is planned
        around it (robot-frame points at the tick's pose)."""
        self.memory.add(to_odom(np.asarray(xy_robot, float).reshape(-1, 2), self.ego.pose_at(t_ns)), t_ns, certain=True)

    def reset_memory(self) -> None:
        self.memory.clear()
        self.free.clear()
