"""Free roving (seed 000 section 3.2): the safety histogram in seven sections, each an
avoidance angle; the section with the largest sum of depth is the safest. Strengthened
with the swept clearance of the footprint along each section (is it passable at all), a
goal heading (the way the user asked to go) and temporal filtering with hysteresis."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def seen_free_m(free_points: np.ndarray, heading_rad: float, half_width_m: float, front_m: float) -> float:
    """How far ahead of the front the floor was seen free along a straight path at heading_rad."""
    if len(free_points) == 0:
        return 0.0
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    along = free_points[:, 0] * c + free_points[:, 1] * s
    lat = -free_points[:, 0] * s + free_points[:, 1] * c
    on = (np.abs(lat) < half_width_m) & (along > 0)
    return float(along[on].max() - front_m) if on.any() else 0.0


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
    clearance_m: float            # to the first obstacle along it (what blocks)
    safe: bool
    full: bool                    # the full histogram computation ran (pre-check said danger)
    section: int | None
    sums_m: np.ndarray | None = None
    seen_m: float | None = None   # how far its floor was seen free (what the speed may use)

    @property
    def speed_clearance_m(self) -> float:
        return self.clearance_m if self.seen_m is None else min(self.clearance_m, self.seen_m)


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
        """Free distance ahead of the front along a heading, up to the first obstacle."""
        return clearance_m(points, heading_rel_rad, self.half_width_m, self.front_m, self.gc.lookahead_m)

    def seen(self, free_points: np.ndarray | None, heading_rel_rad: float) -> float | None:
        """How far along a heading the floor was seen free (plus free_beyond_m): the robot
        walks no faster than that lets it stop, and creeps where nothing was seen. A bare wall
        gives no vectors, but it hides the floor behind it. None: no floor evidence kept."""
        if free_points is None:
            return None
        if len(free_points) == 0:
            return self.gc.unknown_clearance_m
        return seen_free_m(free_points, heading_rel_rad, self.half_width_m, self.front_m) + self.gc.free_beyond_m

    def safe_clearance_m(self) -> float:
        return self.gc.stop_distance_m + 0.25

    def choose(self, percept, goal_rel_rad: float, prev_rel_rad: float, v_mps: float) -> Choice:
        gc = self.gc
        pts = percept.memory_points
        free = getattr(percept, "free_points", None)
        seen_ahead = getattr(percept, "view_vectors", None)
        if seen_ahead is not None and seen_ahead < gc.blind_min_vectors:
            # nothing to see ahead (a bare wall fills the view, or the lens is covered): unknown
            # is not free. Blocked straight on; the robot turns to look.
            self._current = None
            return Choice(prev_rel_rad, 0.0, False, True, None)
        # danger pre-check (seed 000 section 3.2): is the way we are going clear for a few seconds?
        clear_prev = self.clearance(pts, prev_rel_rad)
        seen_prev = self.seen(free, prev_rel_rad)
        reach = clear_prev if seen_prev is None else min(clear_prev, seen_prev)
        ttc = reach / max(v_mps, 0.3)
        near_goal = abs(prev_rel_rad - goal_rel_rad) < math.radians(5)
        if reach >= gc.lookahead_m and ttc >= percept.pc.danger_ttc_s and near_goal:
            self._current = None
            return Choice(prev_rel_rad, clear_prev, True, False, None, None, seen_prev)
        hist = percept.histogram()
        angles, sums = hist.sections(gc.sections)
        cols = hist.column_angle_rad.size / gc.sections
        depth_score = sums / (cols * hist.max_range_m)
        if self._filtered is None or self._filtered.shape != depth_score.shape:
            self._filtered = depth_score.copy()
        else:
            self._filtered += gc.score_alpha * (depth_score - self._filtered)
        clear = np.array([self.clearance(pts, a) for a in angles])
        seen = [self.seen(free, a) for a in angles]
        seen_arr = np.array([gc.lookahead_m if x is None else x for x in seen])
        safe = clear >= self.safe_clearance_m()
        off_goal = np.abs((angles - goal_rel_rad + math.pi) % (2 * math.pi) - math.pi)
        # a way nobody saw free scores as if blocked where its floor was last seen (it stays
        # allowed: safety is the obstacle clearance)
        score_clear = np.minimum(clear, seen_arr)
        total = 0.5 * self._filtered + 0.5 * np.minimum(score_clear, gc.lookahead_m) / gc.lookahead_m - gc.goal_weight * off_goal
        if not safe.any():
            # nothing comfortably clear: the most open way (the goal breaks ties), which the
            # robot creeps along if there is room at all, or turns toward on the spot
            self._current = None
            best = int(np.argmax(np.minimum(clear, gc.lookahead_m) + 0.2 * np.minimum(score_clear, gc.lookahead_m)
                                 - 0.05 * off_goal))
            return Choice(float(angles[best]), float(clear[best]), False, True, best, sums, seen[best])
        cand = np.where(safe, total, -np.inf)
        best = int(np.argmax(cand))
        cur = self._current
        if cur is not None and safe[cur] and cand[best] < cand[cur] + gc.switch_margin:
            best = cur
        self._current = best
        return Choice(float(angles[best]), float(clear[best]), True, True, best, sums, seen[best])
