"""What perception remembers and how it draws it: the obstacle memory (odometry frame), the
safety distribution histogram (seed 000 section 3.1) and the obstacle map (seed 001 section 3).

All points here are in the robot frame of the newest frame unless named *_odom: x forward,
y left, metres."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class ObstacleMemory:
    """A bounded ring of obstacle points in the odometry frame. Points out of view are kept
    for `memory_s` (the robot passes beside what it saw); points in view only for
    `memory_in_view_s` while fresh depth arrives (what moved away is forgotten)."""

    def __init__(self, capacity: int, memory_s: float, in_view_s: float):
        self.xy = np.full((capacity, 2), np.nan)
        self.t_ns = np.zeros(capacity, np.int64)
        self.capacity = capacity
        self.memory_ns = int(memory_s * 1e9)
        self.in_view_ns = int(in_view_s * 1e9)
        self._i = 0

    def clear(self) -> None:
        self.xy[:] = np.nan

    def add(self, xy_odom: np.ndarray, t_ns: int) -> None:
        n = len(xy_odom)
        if n == 0:
            return
        if n > self.capacity:
            xy_odom = xy_odom[-self.capacity:]
            n = self.capacity
        idx = (self._i + np.arange(n)) % self.capacity
        self.xy[idx] = xy_odom
        self.t_ns[idx] = t_ns
        self._i = (self._i + n) % self.capacity

    def expire(self, now_ns: int, pose: tuple[float, float, float], half_fov_rad: float,
               view_range_m: float, fresh: bool, cam_x_m: float) -> None:
        alive = np.isfinite(self.xy[:, 0])
        age = now_ns - self.t_ns
        dead = alive & (age > self.memory_ns)
        if fresh:
            r = to_robot(self.xy, pose)
            bearing = np.arctan2(r[:, 1], r[:, 0] - cam_x_m)
            in_view = (np.abs(bearing) < half_fov_rad * 0.9) & (r[:, 0] - cam_x_m > 0.3) & \
                      (np.hypot(r[:, 0], r[:, 1]) < view_range_m)
            dead |= alive & in_view & (age > self.in_view_ns)
        self.xy[dead] = np.nan

    def points_robot(self, pose: tuple[float, float, float]) -> np.ndarray:
        alive = np.isfinite(self.xy[:, 0])
        return to_robot(self.xy[alive], pose)


def to_odom(xy_robot: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    x, y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    return np.stack([x + c * xy_robot[:, 0] - s * xy_robot[:, 1], y + s * xy_robot[:, 0] + c * xy_robot[:, 1]], axis=1)


def to_robot(xy_odom: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    x, y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    dx, dy = xy_odom[:, 0] - x, xy_odom[:, 1] - y
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)


@dataclass(eq=False)
class SafetyHistogram:
    """Obstacle points mapped to the ZX plane in front of the robot: `counts` is the
    (depth bin x column) histogram of seed 000 fig. 7, `column_range_m` the free range of each
    angular column (the k-th nearest obstacle, or max range where none)."""
    column_angle_rad: np.ndarray   # centre of each column, CCW positive (left)
    column_range_m: np.ndarray
    counts: np.ndarray
    depth_edges_m: np.ndarray
    max_range_m: float

    def sections(self, n_sections: int) -> tuple[np.ndarray, np.ndarray]:
        """Seed 000 section 3.2: (angle of each section, sum of its columns' depth)."""
        cols = np.array_split(np.arange(self.column_angle_rad.size), n_sections)
        angles = np.array([self.column_angle_rad[c].mean() for c in cols])
        sums = np.array([self.column_range_m[c].sum() for c in cols])
        return angles, sums


def safety_histogram(points: np.ndarray, columns: int, span_rad: float, max_range_m: float,
                     depth_bins: int, min_points: int) -> SafetyHistogram:
    edges = np.linspace(-span_rad / 2, span_rad / 2, columns + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    rng = np.full(columns, max_range_m)
    depth_edges = np.linspace(0, max_range_m, depth_bins + 1)
    counts = np.zeros((depth_bins, columns), np.int32)
    if len(points):
        ang = np.arctan2(points[:, 1], points[:, 0])
        r = np.hypot(points[:, 0], points[:, 1])
        inside = (np.abs(ang) < span_rad / 2) & (points[:, 0] > 0) & (r < max_range_m)
        ang, r = ang[inside], r[inside]
        col = np.clip(((ang + span_rad / 2) / span_rad * columns).astype(int), 0, columns - 1)
        counts, _, _ = np.histogram2d(r, col, bins=(depth_edges, np.arange(columns + 1)))
        counts = counts.astype(np.int32)
        # k-th nearest per column: a lone bad vector does not close a column
        order = np.lexsort((r, col))
        c_sorted, r_sorted = col[order], r[order]
        first = np.searchsorted(c_sorted, c_sorted, side="left")
        rank = np.arange(c_sorted.size) - first
        pick = rank == (min_points - 1)
        rng[c_sorted[pick]] = r_sorted[pick]
    # columns are ordered right to left by angle (negative = right)
    return SafetyHistogram(centres, rng, counts, depth_edges, max_range_m)


def obstacle_map(points: np.ndarray, known_bearings: np.ndarray, span_rad: float, bin_rad: float,
                 margin_rad: float, kp_m2: float, unknown: float) -> tuple[np.ndarray, np.ndarray]:
    """Seed 001 eq. 9: prox = Kp / r^2 (clipped to 1) per angular bin, each point widened by
    the +-margin, the nearest obstacle winning; `unknown` where no vector looked. Returns
    (bin centres, prox)."""
    nb = max(1, int(round(span_rad / bin_rad)))
    centres = -span_rad / 2 + (np.arange(nb) + 0.5) * span_rad / nb
    prox = np.full(nb, unknown)
    if known_bearings.size:
        kb = np.clip(((known_bearings + span_rad / 2) / span_rad * nb).astype(int), 0, nb - 1)
        prox[np.unique(kb)] = 0.0
    if len(points):
        ang = np.arctan2(points[:, 1], points[:, 0])
        r2 = np.maximum(points[:, 0] ** 2 + points[:, 1] ** 2, 1e-6)
        ok = points[:, 0] > 0
        p = np.minimum(1.0, kp_m2 / r2[ok])
        b = np.floor((ang[ok] + span_rad / 2) / span_rad * nb).astype(int)
        m = int(math.ceil(margin_rad / (span_rad / nb)))
        idx = (b[:, None] + np.arange(-m, m + 1)[None, :]).ravel()
        val = np.repeat(p, 2 * m + 1)
        keep = (idx >= 0) & (idx < nb)
        obs = np.full(nb, -1.0)
        np.maximum.at(obs, idx[keep], val[keep])
        prox = np.where(obs >= 0, np.maximum(obs, np.where(prox == unknown, 0.0, prox)), prox)
    return centres, prox
