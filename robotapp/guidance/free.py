"""Free roving (seed 000 section 3.2): the safety histogram in seven sections, each an
avoidance angle; the section with the largest sum of depth is the safest. Strengthened
with the swept clearance of the footprint along each section (is it passable at all), a
goal heading (the way the user asked to go) and temporal filtering with hysteresis."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def clearance_m(points: np.ndarray, heading_rad: float, half_width_m: float, front_m: float,
                lookahead_m: float) -> float:
    """Free distance ahead of the robot's front along a straight path at heading_rad
    (robot frame), for a footprint of the given half width."""
    if len(points) == 0:
        return lookahead_m
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    along = points[:, 0] * c + points[:, 1] * s
    lat = -points[:, 0] * s + points[:, 1] * c
    hit = (np.abs(lat) < half_width_m) & (along > 0)
    if not hit.any():
        return lookahead_m
    return float(min(lookahead_m, along[hit].min() - front_m))


@dataclass
class Choice:
    heading_rel_rad: float        # chosen avoidance angle, robot frame
    clearance_m: float
    safe: bool
    full: bool                    # the full histogram computation ran (pre-check said danger)
    section: int | None
    sums_m: np.ndarray | None = None


class FreeRoving:
    def __init__(self, gc, half_width_m: float, front_m: float):
        self.gc = gc
        self.half_width_m = half_width_m
        self.front_m = front_m
        self._filtered: np.ndarray | None = None
        self._current: int | None = None

    def reset(self) -> None:
        self._filtered = None
        self._current = None

    def clearance(self, points: np.ndarray, heading_rel_rad: float) -> float:
        return clearance_m(points, heading_rel_rad, self.half_width_m, self.front_m, self.gc.lookahead_m)

    def safe_clearance_m(self) -> float:
        return self.gc.stop_distance_m + 0.25

    def choose(self, percept, goal_rel_rad: float, prev_rel_rad: float, v_mps: float) -> Choice:
        gc = self.gc
        pts = percept.memory_points
        # danger pre-check (seed 000 section 3.2): is the way we are going clear for a few seconds?
        clear_prev = self.clearance(pts, prev_rel_rad)
        ttc = clear_prev / max(v_mps, 0.3)
        near_goal = abs(prev_rel_rad - goal_rel_rad) < math.radians(5)
        if clear_prev >= gc.lookahead_m and ttc >= percept.pc.danger_ttc_s and near_goal:
            self._current = None
            return Choice(prev_rel_rad, clear_prev, True, False, None)
        hist = percept.histogram()
        angles, sums = hist.sections(gc.sections)
        cols = hist.column_angle_rad.size / gc.sections
        depth_score = sums / (cols * hist.max_range_m)
        if self._filtered is None or self._filtered.shape != depth_score.shape:
            self._filtered = depth_score.copy()
        else:
            self._filtered += gc.score_alpha * (depth_score - self._filtered)
        clear = np.array([self.clearance(pts, a) for a in angles])
        safe = clear >= self.safe_clearance_m()
        off_goal = np.abs((angles - goal_rel_rad + math.pi) % (2 * math.pi) - math.pi)
        total = 0.5 * self._filtered + 0.5 * np.minimum(clear, gc.lookahead_m) / gc.lookahead_m - gc.goal_weight * off_goal
        if not safe.any():
            self._current = None
            return Choice(prev_rel_rad, float(clear.max()), False, True, None, sums)
        cand = np.where(safe, total, -np.inf)
        best = int(np.argmax(cand))
        cur = self._current
        if cur is not None and safe[cur] and cand[best] < cand[cur] + gc.switch_margin:
            best = cur
        self._current = best
        return Choice(float(angles[best]), float(clear[best]), True, True, best, sums)
