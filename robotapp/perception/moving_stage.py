"""The moving-object stage of the robot: MovingObjectDetector (moving.py) on the camera's
frames with the robot's own egomotion, at a bounded cost per tick.

Per new frame (GuideRobot.decide calls `process`):
- every `run_every`-th frame the detector runs (dense flow over `frame_stride` runs, the
  seed 004 gate, blobs, the Kalman tracker); on the frames between, the confirmed tracks are
  carried to the frame's time (constant velocity, the robot's motion since the last run
  removed), so every frame has tracks in its own robot frame at no cost;
- the egomotion between runs comes from perception's odometry/gyro filter (motion_between on
  the frames' capture times), never from the world;
- a gap in the frames (a dropped camera, a pause) longer than `max_gap_s` resets the
  detector: flow and tracks across a gap are not trusted;
- a confirmed track that stops being reported (it walked out of the view, or its feet and
  then its body left the image as it came near) is predicted at constant velocity with a
  growing covariance for at most `predict_unseen_s` (`unseen`): guidance gives way to where
  the person may be, not only to what the camera sees now;
- the depth: the right image of a stereo pair when the camera has one (SGBM), else the
  monocular ground plane with the ground-contact bound (see moving.py);
- with `worker` the detector runs in a child process (worker.py): a run submitted on its
  frame is taken on the next frame, and its tracks are carried from the run's frame like the
  tracks between runs. A worker that fails (`error`, for the robot's supervisor) is dropped
  with what it tracked, and a new one starts after a doubling backoff;
- with the perception's `[perception.looming]` on, a detector run also runs the looming test
  (looming.py: someone walking head-on, from ~7 m, which the detector's gate cannot tell from
  a static thing that far) on that frame and the one `baseline_s` before, in the same worker;
  its tracker is here, and its confirmed tracks join the detector's where the detector has
  none on that person.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from robotapp.perception.camera import CameraModel
from robotapp.perception.looming import LoomingFlow, LoomingGroup, LoomingWatch
from robotapp.perception.moving import Egomotion, MovingObjectDetector, MovingParams, MovingResult
from robotapp.perception.tracking import Track
from robotapp.perception.worker import RestartingWorker, WorkerError

ROLE = "people_detector"           # the role its worker's errors carry (the supervisor's name for it)

__all__ = ["MovingStage", "PeopleWatch", "carry_tracks", "predict_unseen"]


class PeopleWatch:
    """What runs on a detector run (in the worker when there is one): the people detector and,
    when the robot has one, the looming test's flow (looming.py) on the frames it is given."""

    def __init__(self, camera_info, camera_settings, params: MovingParams, perception=None):
        self.detector = MovingObjectDetector(camera_info, camera_settings, params)
        self.looming = (LoomingFlow(CameraModel.from_settings(camera_settings), perception, perception.looming)
                        if perception is not None and perception.looming.enabled else None)

    def reset(self) -> None:
        self.detector.reset()

    def update(self, gray0, gray, ego: Egomotion, right_gray=None, looming=None
               ) -> tuple[MovingResult, list[LoomingGroup] | None]:
        """looming: (base gray, its t_ns, this frame's t_ns, (dx, dy, dyaw) between) or None."""
        result = self.detector.update(gray0, gray, ego, right_gray=right_gray)
        groups = None
        if looming is not None and self.looming is not None:
            base, t0_ns, t1_ns, motion = looming
            groups = self.looming.run(base, gray, t0_ns, t1_ns, motion)
        return result, groups


def predict_unseen(track: Track, dt_s: float, dx_m: float, dy_m: float, dyaw_rad: float,
                   accel_sigma_mps2: float) -> Track:
    """A track last seen dt_s ago, carried at constant velocity into the robot frame now (the
    robot's motion since removed), its position covariance grown by its velocity's uncertainty
    and a white acceleration over that time: where the person may be while out of view."""
    out = carry_tracks([track], dt_s, dx_m, dy_m, dyaw_rad)[0]
    c, s = math.cos(dyaw_rad), math.sin(dyaw_rad)
    Rt = np.array([[c, s], [-s, c]])
    grow = track.position_cov_m2 + track.velocity_cov_m2 * dt_s * dt_s + np.eye(2) * (accel_sigma_mps2 * dt_s * dt_s / 2) ** 2
    return dataclasses.replace(out, position_cov_m2=Rt @ grow @ Rt.T, velocity_cov_m2=Rt @ track.velocity_cov_m2 @ Rt.T
                               + np.eye(2) * (accel_sigma_mps2 * dt_s) ** 2, predicted_s=max(dt_s, 1e-3), blob_index=-1)


def carry_tracks(tracks: list[Track], dt_s: float, dx_m: float, dy_m: float, dyaw_rad: float) -> list[Track]:
    """Tracks (robot frame at their time) dt_s later, in the robot frame after the robot moved
    by (dx, dy, dyaw) (expressed in the earlier robot frame): p' = R^T (p + v dt - t), v' = R^T v."""
    c, s = math.cos(dyaw_rad), math.sin(dyaw_rad)
    out = []
    for tr in tracks:
        px = tr.position_m[0] + tr.velocity_mps[0] * dt_s - dx_m
        py = tr.position_m[1] + tr.velocity_mps[1] * dt_s - dy_m
        vx, vy = tr.velocity_mps
        out.append(dataclasses.replace(tr, position_m=(c * px + s * py, -s * px + c * py),
                                       velocity_mps=(c * vx + s * vy, -s * vx + c * vy)))
    return out


class MovingStage:
    """One per robot. `process(frame, ego)` -> the confirmed tracks seen at that frame (what is
    reported and scored); `tracks` adds the unseen ones predicted for guidance (predicted_s > 0)."""

    def __init__(self, camera_info, camera_settings, params: MovingParams | None = None, perception=None):
        """perception: the perception parameters, for the looming test ([perception.looming]);
        None: no looming test."""
        self.p = params or MovingParams()
        self.detector: PeopleWatch | None = None
        self.worker: RestartingWorker | None = None
        args = (camera_info, camera_settings, self.p, perception)
        if self.p.worker and self.p.enabled:
            self.worker = RestartingWorker(ROLE, PeopleWatch, args, self.p.worker_timeout_s)
        else:
            self.detector = PeopleWatch(*args)
        lp = perception.looming if perception is not None else None
        self.looming = (LoomingWatch(lp, (camera_settings.mount_x_m, camera_settings.mount_y_m))
                        if lp is not None and lp.enabled and self.p.enabled else None)
        self._looming_run: tuple[int, float] | None = None        # (t_ns, v_mps) of the run that compared frames
        self.stereo = bool(getattr(camera_info, "stereo", False)) and camera_info.baseline_m > 0
        self._last_run: tuple[int, np.ndarray] | None = None     # (t_ns, gray) of the last detector run
        self._last_t_ns: int | None = None
        self._since_run = 0
        self._last_report_ns: dict[int, int] = {}
        self._confirmed: list[Track] = []                         # at _confirmed_t_ns
        self._confirmed_t_ns: int | None = None
        self.result: MovingResult | None = None                   # the last run's result
        self.result_t_ns: int | None = None                       # ... its frame's time
        self.seen: list[Track] = []                               # reported: confirmed, at the last frame's time
        self.tracks: list[Track] = []                             # for guidance: seen + unseen (predicted_s > 0)
        # confirmed tracks no longer reported (they left the view, or the detector lost them):
        # id -> (the track when last reported, its time); predicted for guidance for a bounded time
        self._lost: dict[int, tuple[Track, int]] = {}
        self.unseen: list[Track] = []                             # those, predicted to the last frame's time
        self.ran = False                                          # whether the last process() ran the detector
        self.runs = 0

    def reset(self) -> None:
        self._reset_detector()
        if self.looming is not None:
            self.looming.reset()
        self._looming_run = None
        self._last_run = None
        self._last_t_ns = None
        self._confirmed = []
        self._confirmed_t_ns = None
        self.seen = []
        self.tracks = []
        self._lost = {}
        self.unseen = []

    @property
    def error(self) -> WorkerError | None:
        """The worker's failure, until a new worker runs (None inline)."""
        return None if self.worker is None else self.worker.error

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()

    def _reset_detector(self) -> None:
        if self.detector is not None:
            self.detector.reset()
        elif self.worker.worker is not None and not self.worker.reset():
            self._forget()

    def _forget(self) -> None:
        """The worker failed: what it tracked is gone with it."""
        self._confirmed, self._confirmed_t_ns = [], None
        self.result, self.result_t_ns = None, None
        self._last_run = None
        self.seen, self.tracks, self.unseen, self._lost = [], [], [], {}

    def _accept(self, out: tuple[MovingResult, list[LoomingGroup] | None], t_ns: int, ego) -> None:
        p = self.p
        result, groups = out
        self.result, self.result_t_ns = result, t_ns
        # what is reported: confirmed, not coasting for long, at a walker's speed
        confirmed = [tr for tr in result.confirmed
                     if tr.misses <= p.report_max_misses and tr.speed_mps <= p.report_max_speed_mps
                     and tr.range_m <= p.report_max_range_m]
        if self.looming is not None:
            run, self._looming_run = self._looming_run, None
            mine = run is not None and run[0] == t_ns        # this run was the looming test's turn
            found = self.looming.accept((groups or []) if mine else None, t_ns, ego, run[1] if mine else 0.0)
            # one person, one track: the detector's where it has one (it sees them whole)
            merge = self.looming.p.detector_merge_m
            confirmed += [tr for tr in found if tr.misses <= p.report_max_misses and all(
                math.dist(tr.position_m, d.position_m) > merge for d in confirmed)]
        self._confirmed = confirmed
        self._confirmed_t_ns = t_ns

    def movers(self, t_ns: int, max_age_s: float = 0.2) -> MovingResult | None:
        """The last run's result if it is of a frame at most max_age_s before t_ns: which
        pixels moved (perception's phantom test, movers.py)."""
        if self.result is None or self.result_t_ns is None or not 0 <= (t_ns - self.result_t_ns) / 1e9 <= max_age_s:
            return None
        return self.result

    def _predict_lost(self, t_ns: int, ego, before: list[Track]) -> None:
        """Remember the tracks reported before this frame that are not reported now, and
        predict every remembered one to t_ns (at most predict_unseen_s after its last report)."""
        p = self.p
        now_ids = {tr.id for tr in self.seen}
        for tr in before:
            if tr.id not in now_ids:
                self._lost[tr.id] = (tr, self._last_report_ns.get(tr.id, t_ns))
        for tr in self.seen:
            self._lost.pop(tr.id, None)
            self._last_report_ns[tr.id] = t_ns
        self._last_report_ns = {i: t for i, t in self._last_report_ns.items() if i in now_ids}
        out = []
        for tid, (tr, t0) in list(self._lost.items()):
            dt = (t_ns - t0) / 1e9
            if dt > p.predict_unseen_s:
                del self._lost[tid]
                continue
            dx, dy, dyaw = ego.motion_between(t0, t_ns)
            out.append(predict_unseen(tr, dt, dx, dy, dyaw, p.unseen_accel_sigma_mps2))
        self.unseen = out
        self.tracks = self.seen + out

    def _carried(self, t_ns: int, ego) -> list[Track]:
        """The confirmed tracks, carried from their run's time to t_ns."""
        if self._confirmed_t_ns is None:
            return []
        t0 = self._confirmed_t_ns
        dx, dy, dyaw = ego.motion_between(t0, t_ns)
        return carry_tracks(self._confirmed, max((t_ns - t0) / 1e9, 1e-6), dx, dy, dyaw)

    def process(self, frame, ego) -> list[Track]:
        """frame: hal Frame; ego: perception's Egomotion (motion_between(t0_ns, t1_ns))."""
        p = self.p
        self.ran = False
        if not p.enabled:
            return []
        t = frame.t_ns
        if self.worker is not None:
            if not self.worker.poll(t):        # failed, and no new one yet: nothing is known
                self._forget()
                return self.seen
            if self.worker.pending:            # the run of the frame before
                ok, result = self.worker.take()
                if not ok:
                    self._forget()
                    return self.seen
                self._accept(result, self._last_run[0], ego)
        if self._last_t_ns is not None and (t - self._last_t_ns) / 1e9 > p.max_gap_s:
            self.reset()
        self._last_t_ns = t
        if self.looming is not None:
            self.looming.push(t, frame.gray)
        if self._last_run is None:
            self._last_run = (t, frame.gray)
            self._since_run = 0
            self._reset_detector()
            self.seen, self.tracks = [], []
            return self.seen
        self._since_run += 1
        t0, gray0 = self._last_run
        before = self.seen
        if self._since_run < p.run_every:
            self.seen = self._carried(t, ego)
            self._predict_lost(t, ego, before)
            return self.seen
        dx, dy, dyaw = ego.motion_between(t0, t)
        dt = max((t - t0) / 1e9, 1e-6)
        v = math.copysign(math.hypot(dx, dy), dx) / dt
        right = frame.right_gray if self.stereo else None
        ego_run = Egomotion(v, dyaw / dt, dt)
        self._last_run = (t, frame.gray)
        self._since_run = 0
        self.ran = True
        self.runs += 1
        looming = None
        if self.looming is not None:
            due = self.looming.due(t, ego)
            if due is not None:
                base, t0, motion = due
                self._looming_run = (t, motion[0] / max((t - t0) / 1e9, 1e-6))
                if base is not None:                  # None: its turn, but the robot stands or turns
                    looming = (base, t0, t, motion)
        if self.worker is not None:
            if not self.worker.submit(gray0, frame.gray, ego_run, right_gray=right, looming=looming):
                self._forget()
                return self.seen
            self.seen = self._carried(t, ego)
        else:
            self._accept(self.detector.update(gray0, frame.gray, ego_run, right_gray=right, looming=looming), t, ego)
            self.seen = list(self._confirmed)
        self._predict_lost(t, ego, before)
        return self.seen
