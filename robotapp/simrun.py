"""Runs the real app on the sim board and scores it against the world's truth.

The only robotapp module that reads the world (hal.extras["world"]); the robot itself never
does. What it reads from the robot, all optional (null in the report while absent):
- robot.last_percept.frame_seq, .depth_points ((N, 3) x_px, y_px, z_m in that camera frame),
  .x, .y, .u, .v (flow vectors, px), .flow_backend, .tracks (each with position_m (x, y), the
  object's centre on the floor in the robot frame of that frame, and optionally confirmed; see
  "moving-object scoring" below), .ground_speed_mps, .safety_histogram, .heading_rad;
- robot.events (dicts with t_s and kind), robot.mode, robot.command, robot.last_snapshot.
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hal.board import build_hal
from hal.sim.render import PERSON_ID0
from hal.sim.scenario import Fault
from hal.sim.world import DRIVE_DEAD_FAULTS
from robotapp.app import App
from robotapp.config import load_board

# fault kind -> supervisor cause codes (prefixes) that count as detecting it
FAULT_CAUSES = {
    "camera-freeze": ("camera-",), "camera-stall": ("camera-",), "camera-disconnect": ("camera-",),
    "camera-garbage": ("camera-",),
    "encoder-stuck": ("drive-", "encoder-", "wheel-stall", "gyro-disagrees", "gyro-noisy"),
    "encoder-glitch": ("drive-", "encoder-"), "drive-disconnect": ("drive-",),
    "gyro-stuck": ("gyro-",), "gyro-noise": ("gyro-",), "gyro-disconnect": ("gyro-",),
    "grip-release": ("grip-",), "cane-disconnect": ("cane-",),
    "slip": ("slip", "wheel-", "ground-"), "battery-low": ("battery-",), "loop-stall": ("loop-",),
    "i2c-error": ("gyro-", "cane-", "haptic-", "battery-"), "serial-garbage": ("drive-", "gps-"),
    "servo-timeout": ("drive-",), "heartbeat-loss": ("drive-",), "asr-crash": ("speech_in-",),
    "tts-fail": ("speech_out-",),
}
DEPTH_RANGE_M = (0.5, 4.0)
# a frame whose scored depths are, in the median, this far off (signed, relative) is a bad
# frame: the whole frame too near or too far. Scored on frames with this many depths at least
BAD_FRAME_ERROR, BAD_FRAME_MIN_POINTS = 0.15, 5
# ground speed is scored where the true speed exceeds this: below seed 003's slowest (2.5 mm/s),
# so its grid counts, while a robot at rest (a relative error of nothing) does not
GROUND_SPEED_MIN_MPS = 0.002
PERSON_MIN_PIXELS = 60          # a person smaller than this in the image is not expected to be detected


@dataclass
class SimOptions:
    board: str = "boards/sim.toml"
    scenario: str | None = None
    duration_s: float | None = None
    seed: int | None = None
    out_dir: str | None = None
    realtime: bool = False
    video: bool = False
    faults: tuple[Fault, ...] = ()
    progress: bool = True
    speech: str | None = None     # "text" or "recogniser": overrides the board's [speech_in] recognise


# ---------------------------------------------------------------- bounded accumulators
# A sim may run for hours (the soak): per-tick scores are folded into fixed-size state, so
# the scorecard's memory does not grow with the run.
DEPTH_EXACT_SAMPLES = 100_000   # depth errors kept exactly; beyond, a uniform reservoir of this size


class SampleMedian:
    """The median of a stream of floats: exact while at most `capacity` have come, then the
    median of a uniform random sample of that size (Vitter's algorithm R, seeded: the same
    stream gives the same answer). `n` counts every value."""

    def __init__(self, capacity: int = DEPTH_EXACT_SAMPLES, seed: int = 0):
        self._buf = np.empty(capacity, np.float64)
        self._rng = np.random.default_rng(seed)
        self.n = 0
        self.batches = 0

    def add(self, values) -> None:
        v = np.asarray(values, np.float64).ravel()
        self.batches += 1
        cap = len(self._buf)
        fill = min(len(v), max(0, cap - self.n))
        self._buf[self.n:self.n + fill] = v[:fill]
        rest = v[fill:]
        if len(rest):
            # item i of the stream (0-based) replaces slot r ~ U[0, i] when r < cap
            idx = np.arange(self.n + fill, self.n + len(v))
            r = (self._rng.random(len(rest)) * (idx + 1)).astype(np.int64)
            keep = r < cap
            # a slot drawn twice in one batch ends with the later value, as in the sequential algorithm
            slots, vals = r[keep][::-1], rest[keep][::-1]
            uniq, last = np.unique(slots, return_index=True)
            self._buf[uniq] = vals[last]
        self.n += len(v)

    def median(self) -> float | None:
        k = min(self.n, len(self._buf))
        return float(np.median(self._buf[:k])) if k else None


class CountMedian:
    """The exact median of a stream of small non-negative integers (counts), kept as a histogram."""

    def __init__(self):
        self._hist: dict[int, int] = {}
        self.n = 0

    def add(self, value: int) -> None:
        self._hist[int(value)] = self._hist.get(int(value), 0) + 1
        self.n += 1

    def median(self) -> float | None:
        if not self.n:
            return None
        lo_rank, hi_rank = (self.n - 1) // 2, self.n // 2    # the two middle ranks (equal when n is odd)
        lo = hi = None
        seen = 0
        for value in sorted(self._hist):
            seen += self._hist[value]
            if lo is None and seen > lo_rank:
                lo = value
            if seen > hi_rank:
                hi = value
                break
        return (lo + hi) / 2


class RunningMean:
    """Mean of a stream of floats with a compensated (Neumaier) sum: no drift over long runs."""

    def __init__(self):
        self.n = 0
        self._sum = 0.0
        self._carry = 0.0

    def add(self, value: float) -> None:
        t = self._sum + value
        if abs(self._sum) >= abs(value):
            self._carry += (self._sum - t) + value
        else:
            self._carry += (value - t) + self._sum
        self._sum = t
        self.n += 1

    def mean(self) -> float | None:
        return (self._sum + self._carry) / self.n if self.n else None


class AppendCounter:
    """Counts the entries ever appended to a bounded deque that another module owns (the
    robot's and the world's events), by looking at its tail after each tick, so the report can
    say how many its cap dropped. Entries must be distinct objects (the events are new dicts)."""

    def __init__(self, items):
        self.items = items
        self.total = len(items)
        self._last = items[-1] if items else None

    def update(self) -> None:
        items = self.items
        if not items or items[-1] is self._last:
            return
        new = 0
        for item in reversed(items):
            if item is self._last:
                break
            new += 1
        self.total += new
        self._last = items[-1]

    @property
    def dropped(self) -> int:
        return self.total - len(self.items)


@dataclass
class _Scores:
    depth_rel: SampleMedian = field(default_factory=SampleMedian)
    depth_frames: int = 0                 # frames with at least BAD_FRAME_MIN_POINTS scored depths...
    depth_bad_frames: int = 0             # ... whose median signed error is beyond BAD_FRAME_ERROR
    flow_points: CountMedian = field(default_factory=CountMedian)
    flow_backend: Any = None
    moving: "MovingScore" = field(default_factory=lambda: MovingScore())
    person_clearance_m: float = math.inf
    gs_err: RunningMean = field(default_factory=RunningMean)


def _finite(v):
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, dict):
        return {str(k): _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, np.ndarray):
        return _finite(v.tolist())
    return v


def person_boxes(truth) -> dict[int, tuple[int, int, int, int]]:
    """Visible people in a frame: object id -> pixel bbox (x0, y0, x1, y1)."""
    obj = truth.object_id
    ys, xs = np.nonzero(obj >= PERSON_ID0)
    out = {}
    if not len(ys):
        return out
    ids = obj[ys, xs]
    for pid in np.unique(ids):
        m = ids == pid
        if m.sum() >= PERSON_MIN_PIXELS:
            out[int(pid)] = (int(xs[m].min()), int(ys[m].min()), int(xs[m].max()), int(ys[m].max()))
    return out


# ---------------------------------------------------------------- moving-object scoring
# Issue 6 / seed 004's counting. Per camera frame, the robot's confirmed tracks (their
# position_m: the object's centre on the floor, robot frame of that frame) are matched to the
# people present at the frame's capture time (true centre in the robot frame of that
# instant) by the Hungarian method on Euclidean floor distance; a pair farther apart than
# MOVING_GATE_M is no match.
# - precision = matched confirmed tracks / all confirmed tracks, summed over frames (a track
#   matched to any person, at any range, moving or standing, is a true positive);
# - a person *counts* at a frame when it moves faster than MOVING_MIN_SPEED_MPS, its centre
#   is within MOVING_RANGE_M of the robot (the wheel axle's centre) and it is in view: its
#   centre ahead of the camera inside the horizontal field of view and at least
#   PERSON_MIN_PIXELS of it visible (not hidden behind something);
# - recall = people that counted at some frame and were matched at least once at a frame
#   where they counted / people that counted at some frame;
# - frame_recall = counted (person, frame) pairs that were matched / all counted pairs;
#   false_negatives = counted pairs that were not matched.
MOVING_GATE_M = 0.8
MOVING_RANGE_M = 5.0
MOVING_MIN_SPEED_MPS = 0.2
MOVING_SPEED_DT_S = 0.05        # a person's speed: central difference of its path over +-this


@dataclass(frozen=True)
class PersonTruth:
    pid: int
    position_m: tuple[float, float]     # robot frame at the frame's capture time
    counted: bool                       # moving, within range, in view: counts for recall


def _track_position(track) -> tuple[float, float] | None:
    get = (lambda k: track.get(k)) if isinstance(track, dict) else (lambda k: getattr(track, k, None))
    confirmed = get("confirmed")
    if confirmed is not None and not confirmed:
        return None
    pos = get("position_m")
    return None if pos is None else (float(pos[0]), float(pos[1]))


def match_tracks(track_xy, person_xy, gate_m: float = MOVING_GATE_M) -> list[tuple[int, int]]:
    """Hungarian assignment of tracks to people on floor distance; pairs within gate_m."""
    from scipy.optimize import linear_sum_assignment
    a = np.asarray(track_xy, float).reshape(-1, 2)
    b = np.asarray(person_xy, float).reshape(-1, 2)
    if not len(a) or not len(b):
        return []
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    cost = np.where(d <= gate_m, d, 1e6)
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(rows, cols) if d[i, j] <= gate_m]


def people_truth(world, truth, cam) -> list[PersonTruth]:
    """Every person present at the frame's capture time (truth.t_ns), in the robot frame of
    that instant (truth.pose), and whether it counts for recall (moving, within range, in
    view of the camera `cam`: CameraSettings)."""
    half_fov = math.atan2(cam.width / 2, cam.fx_px)
    x, y, yaw = truth.pose
    c, s = math.cos(yaw), math.sin(yaw)
    dt_ns = int(MOVING_SPEED_DT_S * 1e9)
    now = world.person_positions(truth.t_ns)
    before = world.person_positions(truth.t_ns - dt_ns)
    after = world.person_positions(truth.t_ns + dt_ns)
    obj = truth.object_id
    ids, counts = np.unique(obj[obj >= PERSON_ID0], return_counts=True)
    pixels = {int(i): int(n) for i, n in zip(ids, counts)}
    out = []
    for pid, pos in now.items():
        dx, dy = float(pos[0]) - x, float(pos[1]) - y
        xr, yr = c * dx + s * dy, -s * dx + c * dy
        a, b = before.get(pid), after.get(pid)
        span = (a is not None) + (b is not None)
        a = pos if a is None else a
        b = pos if b is None else b
        speed = float(np.hypot(*(np.asarray(b, float) - np.asarray(a, float)))) / (span * MOVING_SPEED_DT_S) if span else 0.0
        bearing = math.atan2(yr - cam.mount_y_m, xr - cam.mount_x_m)
        in_view = (xr > cam.mount_x_m and abs(bearing) <= half_fov
                   and pixels.get(int(pid), 0) >= PERSON_MIN_PIXELS)
        counted = speed > MOVING_MIN_SPEED_MPS and math.hypot(xr, yr) <= MOVING_RANGE_M and in_view
        out.append(PersonTruth(int(pid), (xr, yr), counted))
    return out


@dataclass
class MovingScore:
    """Accumulates the moving-object scores frame by frame (see the definitions above)."""
    gate_m: float = MOVING_GATE_M
    frames: int = 0
    tp: int = 0
    fp: int = 0
    pairs: int = 0
    pairs_matched: int = 0
    counted_people: set = field(default_factory=set)
    detected_people: set = field(default_factory=set)

    def add_frame(self, tracks, people: list[PersonTruth]) -> list[tuple[int, int]]:
        """tracks: the robot's tracks of one frame (unconfirmed ones are ignored); returns
        the matched (track index among the confirmed ones, person index) pairs."""
        self.frames += 1
        xy = [q for q in (_track_position(t) for t in tracks) if q is not None]
        pairs = match_tracks(xy, [p.position_m for p in people], self.gate_m)
        matched = {j for _, j in pairs}
        self.tp += len(pairs)
        self.fp += len(xy) - len(pairs)
        for j, person in enumerate(people):
            if not person.counted:
                continue
            self.counted_people.add(person.pid)
            self.pairs += 1
            if j in matched:
                self.pairs_matched += 1
                self.detected_people.add(person.pid)
        return pairs

    def report(self) -> dict:
        if not self.frames:
            return {"true_positives": None, "false_positives": None, "false_negatives": None,
                    "precision": None, "recall": None, "frame_recall": None,
                    "people_counted": None, "people_detected": None, "pairs_counted": None, "gate_m": self.gate_m}
        n_c = len(self.counted_people)
        return {"true_positives": self.tp, "false_positives": self.fp, "false_negatives": self.pairs - self.pairs_matched,
                "precision": self.tp / (self.tp + self.fp) if self.tp + self.fp else None,
                "recall": len(self.detected_people) / n_c if n_c else None,
                "frame_recall": self.pairs_matched / self.pairs if self.pairs else None,
                "people_counted": n_c, "people_detected": len(self.detected_people),
                "pairs_counted": self.pairs, "gate_m": self.gate_m}


class SimRun:
    def __init__(self, opts: SimOptions):
        self.opts = opts
        self.config = load_board(opts.board)
        options = {"scenario": opts.scenario, "seed": opts.seed, "realtime": opts.realtime, "faults": tuple(opts.faults),
                   "speech": opts.speech}
        self.hal = build_hal(self.config.devices, self.config.path, options=options)
        self.world = self.hal.extras.get("world")
        if self.world is None:
            self.hal.close()
            from hal.errors import ConfigError
            raise ConfigError(self.config.path, "clock.driver", "robotapp sim needs the sim clock (driver = \"sim\")")
        sc = self.world.sc
        self.duration_s = opts.duration_s if opts.duration_s is not None else sc.duration_s
        self.out = Path(opts.out_dir or f"sim-out/{sc.name}")
        self.app = App(self.hal, self.config, measure_jitter=opts.realtime)
        # the scorecard watches the robot after each tick: its cost is the sim's, not the tick's
        self.app.after_tick.append(self._after_tick)
        self.scores = _Scores()
        self._last_percept_seq = None
        self._last_video_seq = None
        self._video = None
        self._wall0 = time.perf_counter()
        self._last_gs_t_ns: int | None = None
        self._next_progress = 0.0
        self.loop_report = None
        self._event_counts = {"robot": AppendCounter(self.app.robot.events), "sim": AppendCounter(self.world.events)}

    # ------------------------------------------------------------------ per tick
    def _after_tick(self, robot) -> None:
        w = self.world
        p = getattr(robot, "last_percept", None)
        if p is not None and getattr(p, "frame_seq", None) != self._last_percept_seq:
            self._last_percept_seq = getattr(p, "frame_seq", None)
            self._score_percept(p)
        self._score_ground_speed(robot)
        self._person_clearance()
        for counter in self._event_counts.values():
            counter.update()
        if self.opts.video:
            self._video_frame(robot)
        if self.opts.progress:
            self._progress(robot)
        if w.t_s >= self.duration_s:
            self.app.stop.set("duration")

    def _score_percept(self, p) -> None:
        s, w = self.scores, self.world
        s.flow_backend = getattr(p, "flow_backend", s.flow_backend)
        xs = getattr(p, "x", None)
        if xs is not None:
            s.flow_points.add(len(xs))
        truth = w.truth("camera", p.frame_seq) if p.frame_seq is not None else None
        pts = getattr(p, "depth_points", None)
        if pts is not None and truth is not None and len(pts):
            pts = np.asarray(pts, np.float64).reshape(-1, 3)
            H, W = truth.depth_m.shape
            xi = np.clip(np.round(pts[:, 0]).astype(int), 0, W - 1)
            yi = np.clip(np.round(pts[:, 1]).astype(int), 0, H - 1)
            zt = truth.depth_m[yi, xi].astype(np.float64)
            static = truth.object_id[yi, xi] < PERSON_ID0
            ok = static & (zt >= DEPTH_RANGE_M[0]) & (zt <= DEPTH_RANGE_M[1]) & np.isfinite(pts[:, 2])
            rel = (pts[ok, 2] - zt[ok]) / zt[ok]
            s.depth_rel.add(np.abs(rel))
            if rel.size >= BAD_FRAME_MIN_POINTS:
                # a whole frame too near or too far: what a wrong egomotion or rotation does
                s.depth_frames += 1
                s.depth_bad_frames += abs(float(np.median(rel))) > BAD_FRAME_ERROR
        tracks = getattr(p, "tracks", None)
        if tracks is not None and truth is not None:
            s.moving.add_frame(tracks, self._people_truth(truth))

    def _score_ground_speed(self, robot) -> None:
        """Each new estimate of the robot's forward speed over the ground against the truth at
        the time the estimate stands for (its capture time less the filter's stated lag): a
        causal filter lags, and scoring it against the instantaneous speed would measure the lag."""
        gs = getattr(robot, "ground_speed", None)
        if gs is None or gs.t_ns == self._last_gs_t_ns:
            return
        self._last_gs_t_ns = gs.t_ns
        row = self.world.state_at(gs.t_ns - int(gs.latency_s * 1e9))
        v_true = float(row[8])
        if abs(v_true) > GROUND_SPEED_MIN_MPS:
            self.scores.gs_err.add(abs(gs.speed_mps - v_true) / abs(v_true))

    def _progress(self, robot) -> None:
        wall = time.perf_counter() - self._wall0
        if wall < self._next_progress:
            return
        self._next_progress = wall + 0.5
        w = self.world
        speed = w.t_s / wall if wall > 0 else 0.0
        end = "\r" if sys.stderr.isatty() else "\n"
        print(f"sim {w.t_s:6.1f}/{self.duration_s:g} s  x{speed:4.1f} real time  mode {robot.mode.value:8s}  "
              f"distance {w.distance_m:5.1f} m  collisions {len(w.collisions)}", end=end, file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ video
    def _video_frame(self, robot) -> None:
        import cv2
        snap = robot.last_snapshot
        if snap is None or snap.frame is None or snap.frame.seq == self._last_video_seq:
            return
        self._last_video_seq = snap.frame.seq
        img = cv2.cvtColor(snap.frame.gray, cv2.COLOR_GRAY2BGR)
        scale = 2
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        H, W = img.shape[:2]
        p = getattr(robot, "last_percept", None)
        if p is not None and all(getattr(p, k, None) is not None for k in ("x", "y", "u", "v")):
            for x, y, u, v in zip(*(np.asarray(getattr(p, k), float) for k in ("x", "y", "u", "v"))):
                a = (int(x * scale), int(y * scale))
                b = (int((x + 3 * u) * scale), int((y + 3 * v) * scale))
                cv2.arrowedLine(img, a, b, (0, 255, 0), 1, tipLength=0.3)
        hist = getattr(p, "safety_histogram", None) if p is not None else None
        if hist is not None and len(hist):
            hist = np.asarray(hist, float)
            top = max(float(hist.max()), 1e-9)
            bw = W / len(hist)
            for i, hv in enumerate(hist):
                hh = int(60 * hv / top)
                cv2.rectangle(img, (int(i * bw), H - hh), (int((i + 1) * bw) - 1, H), (255, 160, 0), -1)
        heading = getattr(p, "heading_rad", None) if p is not None else None
        cmd = robot.command
        if heading is None and (cmd.v_mps or cmd.omega_rps):
            heading = math.atan2(cmd.omega_rps * 0.5, max(cmd.v_mps, 0.05))
        if heading is not None:
            base = (W // 2, H - 10)
            tip = (int(base[0] - 80 * math.sin(heading)), int(base[1] - 80 * math.cos(heading)))
            cv2.arrowedLine(img, base, tip, (0, 0, 255), 3, tipLength=0.25)
        cv2.putText(img, f"t {self.world.t_s:5.1f} s  {robot.mode.value}  v {cmd.v_mps:.2f} m/s",
                    (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 255, 255), 1, cv2.LINE_AA)
        if self._video is None:
            self.out.mkdir(parents=True, exist_ok=True)
            fps = self.hal.camera.info.fps
            self._video = cv2.VideoWriter(str(self.out / "camera.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
        self._video.write(img)

    # ------------------------------------------------------------------ run and report
    def run(self) -> dict:
        restore = self.app.stop.install_signal_handlers() if self.opts.progress else (lambda: None)
        try:
            self.loop_report = self.app.run(None, close_hal=False)
        finally:
            restore()
            if self._video is not None:
                self._video.release()
            if self.opts.progress:
                print(file=sys.stderr)
        report = self.report()
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "report.json").write_text(json.dumps(_finite(report), indent=2) + "\n")
        draw_trajectory(self.world, self.out / "trajectory.png")
        for exc in self.hal.close():
            print(f"closing a device failed: {exc}", file=sys.stderr)
        return report

    def report(self) -> dict:
        w, s, robot = self.world, self.scores, self.app.robot
        for counter in self._event_counts.values():
            counter.update()         # what came after the last tick (the stop's own events)
        lr = self.loop_report
        sim_time = w.t_s
        offset = (robot.start_ns - w.t0_ns) / 1e9
        robot_events = [dict(e, t_s=round(e["t_s"] + offset, 4)) for e in robot.events]
        events = sorted(robot_events + list(w.events), key=lambda e: e["t_s"])
        st = w.stats
        return {
            "scenario": w.sc.name, "seed": w.seed, "board": self.config.path,
            "sim_time_s": round(sim_time, 3), "wall_time_s": round(time.perf_counter() - self._wall0, 3),
            "outcome": {
                "collisions": len(w.collisions),
                "min_clearance_m": round(w.min_clearance_m, 4) if math.isfinite(w.min_clearance_m) else None,
                "success": (w.reached_success_s is not None) if w.sc.success is not None else None,
                "distance_m": round(w.distance_m, 3),
                "mean_speed_mps": round(w.distance_m / sim_time, 4) if sim_time > 0 else None,
                "success_s": w.reached_success_s,
                "user_min_clearance_m": round(w.user_min_clearance_m, 4) if math.isfinite(w.user_min_clearance_m) else None,
                "collision_list": list(w.collisions),
            },
            "loop": {
                "rate_hz": lr.rate_hz if lr else None, "ticks": lr.ticks if lr else None,
                "overruns": lr.overruns if lr else None,
                "tick_ms_median": lr.tick_ms_median if lr else None, "tick_ms_p99": lr.tick_ms_p99 if lr else None,
                "jitter_ms_p99": lr.jitter_ms_p99 if (lr and self.opts.realtime) else None,
                # the loop thread's CPU time per tick: tick_ms less the time it waited for a core
                "tick_ms_cpu_median": lr.tick_ms_cpu_median if lr else None,
                "tick_ms_cpu_p99": lr.tick_ms_cpu_p99 if lr else None,
            },
            "perception": {
                "flow_backend": s.flow_backend,
                "flow_points_median": s.flow_points.median(),
                "depth_rel_error_median": s.depth_rel.median(),
                "depth_samples": s.depth_rel.n if s.depth_rel.batches else None,
                "depth_bad_frame_share": round(s.depth_bad_frames / s.depth_frames, 4) if s.depth_frames else None,
                "depth_frames": s.depth_frames,
            },
            "moving": self._moving(),
            "ground_speed": {
                "mean_abs_rel_error": s.gs_err.mean(),
                "samples": s.gs_err.n or None,
            },
            "user": {
                "speed_mps_mean": round(st["user_distance_m"] / st["time_s"], 4) if st["time_s"] else None,
                "cane_upper_s": round(st["upper_s"], 3), "cane_lower_s": round(st["lower_s"], 3),
                "grip_released_s": round(st["released_s"], 3),
            },
            "faults": self._faults(events),
            "speech": speech_report(getattr(self.hal.speech_in, "phrase_log", lambda: None)(), events,
                                    getattr(self.hal.drive, "commands", ()), w.t0_ns),
            "events": events,
            # entries the robot's and the world's bounded event queues dropped (oldest first)
            "events_dropped": {k: c.dropped for k, c in self._event_counts.items()},
        }

    def _moving(self) -> dict:
        out = self.scores.moving.report()
        c = self.scores.person_clearance_m
        out["min_person_clearance_m"] = round(c, 4) if math.isfinite(c) else None
        return out

    def _person_clearance(self) -> None:
        """The smallest distance between the robot's footprint and any person, per tick."""
        from hal.sim import geometry
        w = self.world
        cs, rs = w._people_now()[:2]
        if not len(cs):
            return
        c, s_ = math.cos(w.yaw), math.sin(w.yaw)
        off = w.footprint_offset_m
        d, _ = geometry.rect_clearance(w.x + c * off, w.y + s_ * off, w.yaw, w.drive.footprint_length_m / 2,
                                       w.drive.footprint_width_m / 2, np.zeros((0, 2)), np.zeros((0, 2)), cs, rs)
        self.scores.person_clearance_m = min(self.scores.person_clearance_m, float(d))

    def _people_truth(self, truth) -> list["PersonTruth"]:
        return people_truth(self.world, truth, self.config.settings("camera"))

    def _faults(self, events: list[dict]) -> list[dict]:
        w = self.world
        safety = [e for e in events if e.get("kind") == "safety" and e.get("source") != "sim"]
        drive = getattr(self.hal.drive, "commands", None)
        zero_times = [(t - w.t0_ns) / 1e9 for t, cmd in drive if cmd == (0.0, 0.0)] if drive is not None else []
        out = []
        for f in w.faults:
            injected = (f.start_ns - w.t0_ns) / 1e9
            if injected > w.t_s:
                continue
            prefixes = FAULT_CAUSES.get(f.kind, ())
            detected = None
            prev: set = set()
            for e in safety:
                causes = set(e.get("causes", []))
                if e["t_s"] >= injected and any(c.startswith(prefixes) for c in causes - prev):
                    detected = e["t_s"]
                    break
                prev = causes
            # event times are rounded to 0.1 ms: compare within that
            stopped = next((t for t in zero_times if detected is not None and t >= detected - 1e-4), None)
            if f.kind in DRIVE_DEAD_FAULTS and detected is not None:
                # No command reaches a dead motor bus: the controller's watchdog holds the wheels
                # at zero from the injection on (hal/sim/world.py), so they are stopped at detection.
                stopped = detected if stopped is None else min(stopped, detected)
            out.append({"kind": f.kind, "injected_s": round(injected, 4),
                        "duration_s": round((f.end_ns - f.start_ns) / 1e9, 4),
                        "detected_s": detected, "stopped_s": round(stopped, 4) if stopped is not None else None})
        return out


def summary(report: dict) -> str:
    o, l, u = report["outcome"], report["loop"], report["user"]
    lines = [f"scenario {report['scenario']} (seed {report['seed']}): {report['sim_time_s']:.1f} s simulated "
             f"in {report['wall_time_s']:.1f} s",
             f"  outcome: {o['collisions']} collisions, min clearance {o['min_clearance_m']} m, "
             f"success {o['success']}, distance {o['distance_m']:.2f} m, mean speed {o['mean_speed_mps']} m/s",
             f"  loop: {l['ticks']} ticks at {l['rate_hz']:g} Hz, {l['overruns']} overruns, tick p50 "
             f"{l['tick_ms_median'] or 0:.2f} ms, p99 {l['tick_ms_p99'] or 0:.2f} ms (cpu p50 "
             f"{l.get('tick_ms_cpu_median') or 0:.2f} ms, p99 {l.get('tick_ms_cpu_p99') or 0:.2f} ms)",
             f"  perception: depth error median {report['perception']['depth_rel_error_median']}, "
             f"bad frames {report['perception']['depth_bad_frame_share']}, "
             f"flow points median {report['perception']['flow_points_median']}",
             f"  user: {u['speed_mps_mean']} m/s, cane upper {u['cane_upper_s']} s, lower {u['cane_lower_s']} s, "
             f"released {u['grip_released_s']} s"]
    for f in report["faults"]:
        lines.append(f"  fault {f['kind']} at {f['injected_s']} s: detected {f['detected_s']}, stopped {f['stopped_s']}")
    said = [e["text"] for e in report["events"] if e.get("kind") == "say"]
    if said:
        lines.append("  said: " + "; ".join(said[:6]) + (" ..." if len(said) > 6 else ""))
    return "\n".join(lines)


def run_sim(opts: SimOptions) -> dict:
    return SimRun(opts).run()


# ---------------------------------------------------------------- trajectory.png

def draw_trajectory(world, path: Path, px_per_m: float | None = None) -> None:
    """Top view: floor regions, walls, boxes, cylinders, people's paths, the robot's and the
    user's paths, collisions, the success region, a legend and a scale bar."""
    import cv2
    g = world.geom
    xmin, ymin, xmax, ymax = g.bounds
    xmin, ymin, xmax, ymax = xmin + 2.0, ymin + 2.0, xmax - 2.0, ymax - 2.0   # bounds carry a 3 m margin
    span = max(xmax - xmin, ymax - ymin, 1.0)
    ppm = px_per_m or max(20.0, min(120.0, 900.0 / span))
    margin, legend_w = 30, 190
    Wpx = int((xmax - xmin) * ppm) + 2 * margin + legend_w
    Hpx = int((ymax - ymin) * ppm) + 2 * margin + 30
    img = np.full((Hpx, Wpx, 3), 255, np.uint8)

    def P(x, y):
        return int(round(margin + (x - xmin) * ppm)), int(round(Hpx - margin - 30 - (y - ymin) * ppm))

    floor_col = {"carpet": (205, 215, 230), "tiles": (235, 235, 225), "wood": (170, 200, 225), "asphalt": (190, 190, 190),
                 "concrete": (220, 220, 220), "grass": (190, 230, 190), "sand": (180, 225, 240), "gravel": (200, 200, 210),
                 "mixed": (190, 215, 230)}
    img[:] = floor_col.get(g.floor_textures[0], (245, 245, 245))
    for r in world.sc.floor.regions:
        cv2.rectangle(img, P(r.min_xy[0], r.max_xy[1]), P(r.max_xy[0], r.min_xy[1]), floor_col.get(r.texture, (240, 240, 240)), -1)
    if world.sc.success is not None:
        sc = world.sc.success
        if sc.center is not None:
            cv2.circle(img, P(*sc.center), int(sc.radius_m * ppm), (120, 200, 120), 2)
        else:
            cv2.rectangle(img, P(sc.min_xy[0], sc.max_xy[1]), P(sc.max_xy[0], sc.min_xy[1]), (120, 200, 120), 2)
    for a, e, zb in zip(g.p0, g.edge, g.zb):
        colour, thick = ((150, 150, 150), 1) if zb > 0.5 else ((40, 40, 40), 3)   # lintels thin
        cv2.line(img, P(*a), P(*(a + e)), colour, thick)
    for c, r in zip(g.cyl_center, g.cyl_radius):
        cv2.circle(img, P(*c), max(2, int(r * ppm)), (60, 60, 60), -1)
    # people
    by_pid: dict[int, list] = {}
    for t, pid, x, y in world.log_people:
        by_pid.setdefault(pid, []).append(P(x, y))
    for pts in by_pid.values():
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, (0, 140, 255), 1)
        cv2.circle(img, pts[-1], 3, (0, 140, 255), -1)
    user = [P(x, y) for _, x, y, *_ in world.log_user]
    if len(user) > 1:
        cv2.polylines(img, [np.array(user, np.int32)], False, (0, 160, 0), 2)
    rob = [P(x, y) for _, x, y, _, _ in world.log_robot]
    if len(rob) > 1:
        cv2.polylines(img, [np.array(rob, np.int32)], False, (200, 60, 0), 2)
    sx, sy = world.sc.robot.start
    yaw0 = math.radians(world.sc.robot.yaw_deg)
    cv2.arrowedLine(img, P(sx, sy), P(sx + 0.6 * math.cos(yaw0), sy + 0.6 * math.sin(yaw0)), (200, 60, 0), 2, tipLength=0.3)
    # the robot's footprint at the end
    d = world.drive
    c, s = math.cos(world.yaw), math.sin(world.yaw)
    corners = [(world.x + c * x - s * y, world.y + s * x + c * y) for x, y in
               ((d.footprint_length_m / 2, d.footprint_width_m / 2), (-d.footprint_length_m / 2, d.footprint_width_m / 2),
                (-d.footprint_length_m / 2, -d.footprint_width_m / 2), (d.footprint_length_m / 2, -d.footprint_width_m / 2))]
    cv2.polylines(img, [np.array([P(*q) for q in corners], np.int32)], True, (200, 60, 0), 2)
    for col in world.collisions:
        x, y = P(col["x"], col["y"])
        cv2.drawMarker(img, (x, y), (0, 0, 230), cv2.MARKER_TILTED_CROSS, 16, 3)
    # scale bar and legend
    bar_m = 1.0 if span < 15 else 5.0
    x0, y0 = margin, Hpx - 18
    cv2.line(img, (x0, y0), (x0 + int(bar_m * ppm), y0), (0, 0, 0), 3)
    cv2.putText(img, f"{bar_m:g} m", (x0 + int(bar_m * ppm) + 6, y0 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    lx = Wpx - legend_w + 10
    items = [((200, 60, 0), "robot"), ((0, 160, 0), "user"), ((0, 140, 255), "people"), ((40, 40, 40), "walls, objects"),
             ((120, 200, 120), "success region"), ((0, 0, 230), "collision")]
    cv2.rectangle(img, (lx - 6, margin - 6), (Wpx - 8, margin + 22 * len(items) + 30), (255, 255, 255), -1)
    cv2.putText(img, world.sc.name, (lx, margin + 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (colour, text) in enumerate(items):
        y = margin + 30 + 22 * i
        cv2.line(img, (lx, y), (lx + 24, y), colour, 3)
        cv2.putText(img, text, (lx + 32, y + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


# ---------------------------------------------------------------- speech (issues 4 and 8)
def speech_report(log: dict | None, events: list[dict], drive_commands, t0_ns: int) -> dict | None:
    """What the simulated user said against what the robot made of it (hal/sim/speech.py's
    phrase_log and the report's events; sim seconds). Per phrase: what the recogniser heard,
    the robot's command, and end_to_command_ms, from the true end of speech to the tick that
    handled the command. A phrase is recognised when one of its results became the phrase's
    own command. For "stop": zero_speed_s, the first zero drive command at or after the
    tick that heard it, and ticks_late, the ticks between the two (0: that tick). Whether that
    tick was the first after the result was ready is handled_s against recognised_s."""
    from robotapp.interaction.commands import parse_command
    if log is None:
        return None
    heard = [e for e in events if e.get("kind") == "heard" and e.get("source") != "sim"]
    drive = [((t - t0_ns) / 1e9, cmd == (0.0, 0.0), cmd) for t, cmd in drive_commands]
    rows, latencies = [], []
    for p in log["phrases"]:
        want = parse_command(p["text"], 1.0, 0.0)
        want = want.name if want else None
        row = {"text": p["text"], "repeat": p["repeat"], "start_s": p["start_s"], "end_s": p["end_s"],
               "first_start_s": p["first_start_s"],
               "expected": want, "heard": [h["text"] for h in p["heard"]], "command": None,
               "confidence": None, "recognised_s": None, "handled_s": None, "end_to_command_ms": None}
        for h in p["heard"]:
            ev = next((e for e in heard if abs(e["t_s"] - h["polled_s"]) < 2e-4 and e["text"] == h["text"]), None)
            if ev is not None and ev["command"] is not None and ev["command"] == want:
                row.update(command=want, confidence=h["confidence"], recognised_s=h["recognised_s"],
                           handled_s=ev["t_s"], end_to_command_ms=round((ev["t_s"] - p["end_s"]) * 1000, 1))
                latencies.append(row["end_to_command_ms"])
                break
        if want == "stop" and row["handled_s"] is not None:
            # from the tick that heard it: recognised_s is rounded to 0.1 ms, so a tick up to
            # 0.15 ms before the result was ready would count as late; ticks are 33 ms apart
            heard_at = row["handled_s"] - 1e-4
            zero = next((t for t, z, _ in drive if t >= heard_at and z), None)
            before = [cmd for t, _, cmd in drive if t < heard_at]
            row.update(zero_speed_s=round(zero, 4) if zero is not None else None,
                       ticks_late=None if zero is None else sum(heard_at <= t < zero - 1e-4 for t, _, _ in drive),
                       wheel_rps_before=list(before[-1]) if before else None,
                       end_to_zero_ms=None if zero is None else round((zero - p["end_s"]) * 1000, 1))
        rows.append(row)
    scripted = [r for r in rows if r["repeat"] == 0]
    # a scripted phrase counts as recognised when it or one of its repeats became its command
    done = {r["first_start_s"] for r in rows if r["command"] is not None}
    return {
        "path": log["path"],
        "phrases_scripted": len(scripted),
        "recognised_first_time": sum(r["command"] is not None for r in scripted),
        "recognised_with_repeats": sum(r["start_s"] in done for r in scripted),
        "repeats": len(rows) - len(scripted),
        "end_to_command_ms_median": float(np.median(latencies)) if latencies else None,
        "end_to_command_ms_max": max(latencies) if latencies else None,
        "unmatched": log["unmatched"],
        "phrases": rows,
    }
