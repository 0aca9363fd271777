"""Multi-object tracking in the robot frame: one constant-velocity Kalman filter per object,
assignment by the Hungarian method on the Mahalanobis cost of the innovation (seed 004 II.D).

State of a track: [x, y, vx, vy], position of the object in the robot frame of the current
frame (x forward, y left, m) and its velocity over the ground expressed in those axes (m/s).
Between frames the robot moves (egomotion), so the prediction carries the state into the new
robot frame: p' = Rz(-dtheta) (p + v dt - t_robot), v' = Rz(-dtheta) v. The egomotion's own
uncertainty enters the process noise.

Confirmation (II.D's three frames, and independent motion): a track must also move over the
ground, by either of two tests. The filter's velocity against zero (min_speed_mps,
speed_gate_chi2) is quick for a brisk walker, but with a process noise that must follow a
person who stops or turns within a step its sigma stays ~0.25 m/s: a person strolling at
0.6 m/s never passes it. So the track also keeps its recent detections, carried into the
current robot frame like the state (a static point's motion), and tests its displacement
since the oldest of them (history_s back) against a static object's spread (the two
positions' covariances and static_wander_m) after taking history_min_speed_mps off it: it
must move faster than that, significantly. A slow walker passes it within about a second; a
static thing flagged at its edges, or whose detections creep as the robot nears it, does not.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from hal.schema import setting


@dataclass(frozen=True)
class TrackerParams:
    accel_sigma_mps2: float = setting(1.5, gt=0, doc="white-acceleration noise of the constant-velocity model")
    initial_speed_sigma_mps: float = setting(1.5, gt=0, doc="prior on a new track's speed (people walk at ~1.4 m/s)")
    gate_chi2: float = setting(13.8, gt=0, doc="association gate on the innovation d^2 (2 dof; 13.8 is alpha = 0.001)")
    confirm_hits: int = setting(3, ge=1, doc="detections before a track is confirmed (seed 004: three frames)")
    min_speed_mps: float = setting(0.3, ge=0, doc="a track is confirmed only once it moves over the ground this fast")
    speed_gate_chi2: float = setting(4.6, ge=0, doc="... and its velocity differs from zero by this d^2 (2 dof); or it passes the history test")
    tentative_max_misses: int = setting(1, ge=0, doc="misses that drop a track not yet confirmed")
    max_misses: int = setting(24, ge=0, doc="consecutive misses (runs) that drop a confirmed track (0.8 s of the people detector's runs, every frame)")
    max_position_sigma_m: float = setting(1.5, gt=0, doc="drop a coasting track whose position is this uncertain")
    history_s: float = setting(1.5, gt=0, doc="the history test looks back this far over the track's detections")
    history_min_speed_mps: float = setting(0.2, ge=0, doc="... and confirms a track that moved from there significantly faster than this on average")
    history_gate_chi2: float = setting(4.6, ge=0, doc="... significantly: the displacement beyond that speed's has this d^2 (2 dof, alpha = 0.1)")
    static_wander_m: float = setting(0.1, ge=0, doc="... against a static thing's detections wandering this much (sigma per axis, m: its flagged edges and contact change as the robot nears it)")


@dataclass(frozen=True)
class Measurement:
    """A blob's position in the robot frame with its covariance (2x2, m^2), and optionally its
    radial velocity over the ground (along the bearing from bearing_origin_m, outward positive,
    m/s) with its sigma: the monocular column test measures a head-on walker's that way."""
    position_m: tuple[float, float]
    cov_m2: np.ndarray
    blob_index: int = -1
    radial_mps: float | None = None
    radial_sigma_mps: float = 0.0
    bearing_origin_m: tuple[float, float] = (0.0, 0.0)

    def radial_row(self) -> np.ndarray:
        """The unit bearing (ex, ey) the radial velocity is measured along."""
        d = np.asarray(self.position_m, float) - np.asarray(self.bearing_origin_m, float)
        n = float(np.hypot(*d))
        return d / n if n > 1e-6 else np.array([1.0, 0.0])


@dataclass(frozen=True)
class Track:
    """A tracked moving object, robot frame (x forward, y left) of the frame it was updated on.

    id            stable integer per object, never reused within a tracker
    confirmed     True once it has `confirm_hits` detections (seed 004's three-frame rule) and
                  it moves over the ground (either test of the module's doc); stays True
                  while the track lives; only confirmed tracks are reported as moving objects
    position_m    (x, y) of the object's centre on the floor, m
    velocity_mps  (vx, vy) of the object over the ground, expressed in robot axes, m/s
                  (not relative to the robot: a standing person reads ~0 while the robot drives)
    position_cov_m2, velocity_cov_m2: 2x2 covariances from the filter
    hits, misses  detections so far; consecutive frames without one (coasting when > 0)
    age_frames    frames since the track started
    blob_index    index into MovingResult.blobs of this frame's detection, -1 when coasting
    bbox_px       image box (x0, y0, x1, y1), px of the input image, of its latest blob
    predicted_s   0 for a track of the detector; > 0 for one that left the view (or stopped being
                  seen) that long ago, predicted at constant velocity with a growing covariance,
                  for guidance only (MovingStage.unseen)
    """
    id: int
    confirmed: bool
    position_m: tuple[float, float]
    velocity_mps: tuple[float, float]
    position_cov_m2: np.ndarray
    velocity_cov_m2: np.ndarray
    hits: int
    misses: int
    age_frames: int
    blob_index: int = -1
    bbox_px: tuple[int, int, int, int] | None = None   # image box of its last blob (x0, y0, x1, y1)
    predicted_s: float = 0.0      # > 0: not seen for this long, carried at constant velocity (moving_stage)

    @property
    def range_m(self) -> float:
        return math.hypot(*self.position_m)

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.velocity_mps)


@dataclass
class _Filter:
    id: int
    x: np.ndarray          # [x, y, vx, vy]
    P: np.ndarray          # 4x4
    hits: int = 1
    misses: int = 0
    age: int = 1
    confirmed: bool = False
    blob_index: int = -1
    age_s: float = 0.0
    # recent detections [age_s when made, position, covariance], carried into the current frame
    history: list = field(default_factory=list)


def egomotion_transform(v_mps: float, omega_rps: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): the new robot frame's rotation and origin in the old one (arc motion)."""
    dth = omega_rps * dt_s
    ds = v_mps * dt_s
    t = np.array([ds * math.cos(dth / 2), ds * math.sin(dth / 2)])
    c, s = math.cos(dth), math.sin(dth)
    return np.array([[c, -s], [s, c]]), t


@dataclass
class MultiTracker:
    params: TrackerParams = field(default_factory=TrackerParams)
    _tracks: list[_Filter] = field(default_factory=list)
    _next_id: int = 1

    def predict(self, dt_s: float, v_mps: float = 0.0, omega_rps: float = 0.0,
                v_sigma_mps: float = 0.0, omega_sigma_rps: float = 0.0) -> None:
        """Carry every track over dt_s into the robot frame after the robot moved."""
        R, t = egomotion_transform(v_mps, omega_rps, dt_s)
        Rt = R.T
        F = np.zeros((4, 4))
        F[:2, :2] = Rt
        F[:2, 2:] = Rt * dt_s
        F[2:, 2:] = Rt
        q = self.params.accel_sigma_mps2 ** 2
        G = np.array([[dt_s ** 2 / 2, 0], [0, dt_s ** 2 / 2], [dt_s, 0], [0, dt_s]])
        Q = G @ G.T * q
        ego_var = np.diag([v_sigma_mps ** 2, omega_sigma_rps ** 2])
        for tr in self._tracks:
            p_rel = tr.x[:2] + tr.x[2:] * dt_s - t
            Qe = np.zeros((4, 4))
            Qe[:2, :2] = _ego_cov(Rt, p_rel, dt_s, ego_var)
            tr.x = np.concatenate([Rt @ p_rel, Rt @ tr.x[2:]])
            tr.P = F @ tr.P @ F.T + Rt4(Rt) @ Q @ Rt4(Rt).T + Qe
            tr.age += 1
            tr.age_s += dt_s
            for h in tr.history:          # a static point: moved by the robot's motion only
                rel = h[1] - t
                h[1] = Rt @ rel
                h[2] = Rt @ h[2] @ Rt.T + _ego_cov(Rt, rel, dt_s, ego_var)

    def update(self, measurements: list[Measurement]) -> list[Track]:
        """Assign measurements to tracks (Hungarian on Mahalanobis cost), update, spawn, prune."""
        p = self.params
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        n_t, n_m = len(self._tracks), len(measurements)
        assigned: dict[int, int] = {}
        if n_t and n_m:
            cost = np.full((n_t, n_m), 1e6)
            for i, tr in enumerate(self._tracks):
                S0 = tr.P[:2, :2]
                for j, m in enumerate(measurements):
                    S = S0 + m.cov_m2
                    r = np.asarray(m.position_m) - tr.x[:2]
                    d2 = float(r @ np.linalg.solve(S, r))
                    if d2 <= p.gate_chi2:
                        # log-det term: prefers the tighter of two tracks at equal d^2
                        cost[i, j] = d2 + math.log(max(np.linalg.det(S), 1e-12))
            rows, cols = linear_sum_assignment(cost)
            for i, j in zip(rows, cols):
                if cost[i, j] < 1e5:
                    assigned[i] = j
        for i, tr in enumerate(self._tracks):
            if i in assigned:
                m = measurements[assigned[i]]
                Hm, z, Rm = H, np.asarray(m.position_m, float), m.cov_m2
                if m.radial_mps is not None:
                    # the radial velocity too: one more row, along the bearing
                    Hm = np.vstack([H, np.concatenate([[0.0, 0.0], m.radial_row()])])
                    z = np.append(z, m.radial_mps)
                    Rm = np.zeros((3, 3))
                    Rm[:2, :2] = m.cov_m2
                    Rm[2, 2] = m.radial_sigma_mps ** 2
                S = Hm @ tr.P @ Hm.T + Rm
                K = tr.P @ Hm.T @ np.linalg.inv(S)
                tr.x = tr.x + K @ (z - Hm @ tr.x)
                tr.P = (np.eye(4) - K @ Hm) @ tr.P
                tr.P = (tr.P + tr.P.T) / 2
                tr.hits += 1
                tr.misses = 0
                tr.blob_index = m.blob_index
                self._remember(tr, m)
                # temporal consistency (II.D) and independent motion: what the flow flagged must
                # also move over the ground; a static thing flagged at its occlusion edges does not
                if not tr.confirmed and tr.hits >= p.confirm_hits and self._moves(tr):
                    tr.confirmed = True
            else:
                tr.misses += 1
                tr.blob_index = -1
        used = set(assigned.values())
        for j, m in enumerate(measurements):
            if j in used:
                continue
            P = np.zeros((4, 4))
            P[:2, :2] = m.cov_m2
            P[2, 2] = P[3, 3] = p.initial_speed_sigma_mps ** 2
            x0 = np.array([*m.position_m, 0.0, 0.0])
            if m.radial_mps is not None:
                # the measured radial velocity updates the prior's (zero, initial_speed_sigma)
                h = np.concatenate([[0.0, 0.0], m.radial_row()])
                k = P @ h / (h @ P @ h + m.radial_sigma_mps ** 2)
                x0 = x0 + k * m.radial_mps
                P = P - np.outer(k, h @ P)
            tr = _Filter(self._next_id, x0, P, confirmed=False, blob_index=m.blob_index)
            self._remember(tr, m)
            self._tracks.append(tr)
            self._next_id += 1
        keep = []
        for tr in self._tracks:
            limit = p.max_misses if tr.confirmed else p.tentative_max_misses
            sigma = math.sqrt(max(tr.P[0, 0], tr.P[1, 1]))
            if tr.misses <= limit and sigma <= p.max_position_sigma_m:
                keep.append(tr)
        self._tracks = keep
        return self.tracks()

    def _remember(self, tr: _Filter, m: Measurement) -> None:
        tr.history.append([tr.age_s, np.asarray(m.position_m, float), np.asarray(m.cov_m2, float)])
        # keep the newest detection at least history_s old (the reference) and those after it
        while len(tr.history) > 1 and tr.age_s - tr.history[1][0] >= self.params.history_s:
            tr.history.pop(0)

    def _moves(self, tr: _Filter) -> bool:
        p = self.params
        v = tr.x[2:]
        if math.hypot(*v) >= p.min_speed_mps and float(v @ np.linalg.solve(tr.P[2:, 2:], v)) >= p.speed_gate_chi2:
            return True
        return self._displaced(tr)

    def _displaced(self, tr: _Filter) -> bool:
        """The history test: the track's position now against its oldest remembered detection
        (a static point carried through the robot's motion), beyond a walker's least speed."""
        p = self.params
        age_s, ref, ref_cov = tr.history[0]
        dt = tr.age_s - age_s
        if dt <= 0:
            return False
        d = tr.x[:2] - ref
        n = math.hypot(*d)
        if n <= p.history_min_speed_mps * dt:
            return False
        d = d * (1.0 - p.history_min_speed_mps * dt / n)      # the displacement beyond the least speed's
        C = tr.P[:2, :2] + ref_cov + np.eye(2) * (2.0 * p.static_wander_m ** 2)
        return float(d @ np.linalg.solve(C, d)) >= p.history_gate_chi2

    def tracks(self) -> list[Track]:
        return [Track(id=tr.id, confirmed=tr.confirmed, position_m=(float(tr.x[0]), float(tr.x[1])),
                      velocity_mps=(float(tr.x[2]), float(tr.x[3])), position_cov_m2=tr.P[:2, :2].copy(),
                      velocity_cov_m2=tr.P[2:, 2:].copy(), hits=tr.hits, misses=tr.misses,
                      age_frames=tr.age, blob_index=tr.blob_index)
                for tr in self._tracks]

    def reset(self) -> None:
        self._tracks = []


def _ego_cov(Rt: np.ndarray, p_rel: np.ndarray, dt_s: float, ego_var: np.ndarray) -> np.ndarray:
    """Covariance the egomotion's uncertainty (ego_var: speed, yaw rate variances) adds to a
    relative position p_rel carried into the new frame: translation along x, and the rotation
    about z acting on the lever arm."""
    J = np.zeros((2, 2))
    J[:, 0] = -Rt @ np.array([dt_s, 0.0])
    J[:, 1] = Rt @ np.array([p_rel[1], -p_rel[0]]) * dt_s
    return J @ ego_var @ J.T


def Rt4(Rt: np.ndarray) -> np.ndarray:
    """Block-diagonal 4x4 of a 2x2 rotation (position and velocity rotate alike)."""
    M = np.zeros((4, 4))
    M[:2, :2] = Rt
    M[2:, 2:] = Rt
    return M
