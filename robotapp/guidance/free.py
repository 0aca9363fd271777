"""Free roving (seed 000 section 3.2): the safety histogram in seven sections, each an
avoidance angle; the section with the largest sum of depth is the safest. Strengthened
with the swept clearance of the footprint along each section (is it passable at all), a
goal heading (the way the user asked to go) and temporal filtering with hysteresis."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def seen_free_many_m(free_points: np.ndarray, headings_rad: np.ndarray, half_width_m: float, front_m: float,
                     gap_m: float = np.inf, blind_m: float = 0.0, strips: int = 1,
                     edge_m: tuple[float, float] | None = None) -> np.ndarray:
    """How far ahead of the front the floor was seen free along a straight path at each of
    headings_rad, all at once (an array like headings_rad).
    The path is cut into `strips` lanes side by side; each lane is free to its farthest floor
    point, and the least lane wins: a bare wall across the path at a slant hides the floor
    behind it in one lane before the other. The path also ends at the first stretch longer
    than gap_m with no floor seen anywhere across it (the first blind_m beyond the front,
    under the camera's view, excepted): a wall with floor remembered beyond it (seen earlier
    through a door, from another place) leaves such a band. The gaps are taken across the
    whole width, not per lane: a lane is about one memory cell wide, and floor texture
    sparse enough to leave two cells empty in a row is common where nothing stands.
    edge_m = (inner, outer): two more lanes, the strips inner..outer off the path's centre
    line on each side (just beyond the body's edges), each free no farther than its farthest
    floor point too. A bare wall alongside, nearer than outer, leaves no floor there (it hides
    what is behind it, and a lane across the whole width still has floor on its inner part).
    A lane with no floor seen makes its heading 0: that side is unknown."""
    headings = np.asarray(headings_rad, np.float64)
    if len(free_points) == 0 or headings.size == 0:
        return np.zeros(headings.shape)
    h = headings.ravel()
    if h.size > 4:
        # a point that no heading has ahead of the front changes none of the answers below:
        # drop those first (half the floor memory lies behind or beside the robot). The most
        # a point lies ahead over headings in [lo, hi] is r cos(its bearing's distance from
        # that interval); a margin keeps any point the exact arithmetic might put ahead
        lo, hi = float(h.min()), float(h.max())
        bearing = np.arctan2(free_points[:, 1], free_points[:, 0])
        off = np.abs(bearing - np.clip(bearing, lo, hi))
        most = np.where(off < math.pi / 2, np.hypot(free_points[:, 0], free_points[:, 1]) * np.cos(off), 0.0)
        free_points = free_points[most - front_m > -1e-6]
        if len(free_points) == 0:
            return np.zeros(headings.shape)
    # math.cos, not np.cos: numpy's SIMD cos may differ from it in the last bit
    c = np.array([math.cos(a) for a in h])[:, None]
    s = np.array([math.sin(a) for a in h])[:, None]
    x, y = free_points[None, :, 0], free_points[None, :, 1]
    along = x * c + y * s - front_m                         # (headings, points)
    lat = -x * s + y * c
    ahead = along > 0
    on = (np.abs(lat) < half_width_m) & ahead
    lane = np.minimum(((lat + half_width_m) / (2 * half_width_m) * strips).astype(int), strips - 1)
    # the least of the lanes' farthest floor points; -inf where a lane saw none
    least = np.full(h.shape, np.inf)
    for k in range(strips):
        least = np.minimum(least, np.where(on & (lane == k), along, -np.inf).max(axis=1))
    if edge_m is not None:
        inner, outer = edge_m
        for side in (1.0, -1.0):
            beside = ahead & (side * lat >= inner) & (side * lat < outer)
            least = np.minimum(least, np.where(beside, along, -np.inf).max(axis=1))
    # the first gap: the path's floor points in order (off-path ones sort last, as inf)
    a = np.sort(np.where(on, along, np.inf), axis=1)
    edges = np.concatenate([np.minimum(blind_m, a[:, :1]), a], axis=1)
    with np.errstate(invalid="ignore"):                     # inf - inf past the path's last point
        gap = np.diff(edges, axis=1) > gap_m
    gap &= np.arange(a.shape[1])[None, :] < on.sum(axis=1)[:, None]
    first = gap.argmax(axis=1)
    cut = np.where(gap[np.arange(h.size), first], edges[np.arange(h.size), first], np.inf)
    return np.where(least == -np.inf, 0.0, np.minimum(least, cut)).reshape(headings.shape)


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


def clearances_m(points: np.ndarray, headings_rad: np.ndarray, half_width_m: float, front_m: float,
                 lookahead_m: float) -> np.ndarray:
    """clearance_m for many headings at once."""
    if len(points) == 0:
        return np.full(headings_rad.shape, lookahead_m)
    c, s = np.cos(headings_rad)[:, None], np.sin(headings_rad)[:, None]
    along = points[None, :, 0] * c + points[None, :, 1] * s
    lat = -points[None, :, 0] * s + points[None, :, 1] * c
    ahead = np.where((np.abs(lat) < half_width_m) & (along > 0), along, np.inf)
    return np.minimum(lookahead_m, ahead.min(axis=1) - front_m)


def heading_grid(lo_rad: float, hi_rad: float, step_rad: float) -> np.ndarray:
    """Headings from lo to hi (both included) no more than step apart; when the span holds
    straight on, the grid is laid out from it, so straight on is among them."""
    if lo_rad < 0 < hi_rad:
        right = -np.arange(0.0, -lo_rad - 1e-9, step_rad)[::-1]
        left = np.arange(step_rad, hi_rad - 1e-9, step_rad)
        return np.concatenate([[lo_rad], right[right > lo_rad + 1e-9], left, [hi_rad]])
    n = max(2, int(math.ceil((hi_rad - lo_rad) / step_rad - 1e-9)) + 1)
    return np.linspace(lo_rad, hi_rad, n)


def _section(sec_angles: np.ndarray, angle: float) -> int:
    return int(np.argmin(np.abs(sec_angles - angle)))


@dataclass
class Choice:
    heading_rel_rad: float        # chosen avoidance angle, robot frame
    clearance_m: float            # to the first obstacle along it (what blocks)
    safe: bool
    full: bool                    # the full histogram computation ran (pre-check said danger)
    section: int | None
    sums_m: np.ndarray | None = None
    seen_m: float | None = None   # how far its floor was seen free (what the speed may use)
    tight: bool = False           # passable only with the small margin beside the body: slowly

    @property
    def speed_clearance_m(self) -> float:
        return self.clearance_m if self.seen_m is None else min(self.clearance_m, self.seen_m)


class FreeRoving:
    def __init__(self, gc, half_width_m: float, front_m: float, tight_half_width_m: float | None = None,
                 body_half_width_m: float | None = None):
        self.gc = gc
        self.half_width_m = half_width_m
        self.tight_half_width_m = half_width_m if tight_half_width_m is None else min(half_width_m, tight_half_width_m)
        # the floor just beyond the body's edges, as wide as the clearance margin, must be seen free too
        shift = gc.free_edge_shift_m
        self.edge_m = None if body_half_width_m is None else (body_half_width_m + shift,
                                                               body_half_width_m + gc.clearance_margin_m + shift)
        self.front_m = front_m
        self._filtered: np.ndarray | None = None
        self._current: float | None = None      # the avoidance angle chosen last (robot frame)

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
        many = self.seen_many(free_points, np.array([heading_rel_rad]))
        return None if many is None else float(many[0])

    def seen_many(self, free_points: np.ndarray | None, headings_rad: np.ndarray) -> np.ndarray | None:
        """seen for many headings at once."""
        if free_points is None:
            return None
        gc = self.gc
        if len(free_points) == 0:
            return np.full(headings_rad.shape, gc.unknown_clearance_m)
        return seen_free_many_m(free_points, headings_rad, self.tight_half_width_m, self.front_m, gc.free_gap_m,
                                gc.free_blind_m, gc.free_lanes, self.edge_m) + gc.free_beyond_m

    def looked(self, percept, headings_rad: np.ndarray) -> np.ndarray:
        """Which headings the camera sees texture along (flow vectors within half a heading
        step plus the footprint's angular half width at 1 m): there, moving slowly teaches
        depth. Without bearings (not measured), every heading counts as looked along."""
        b = getattr(percept, "view_bearing_rad", None)
        if b is None:
            return np.ones(headings_rad.shape, bool)
        if len(b) == 0:
            return np.zeros(headings_rad.shape, bool)
        half = math.atan(self.tight_half_width_m) + math.radians(self.gc.heading_step_deg) / 2
        near = np.abs(np.asarray(b)[None, :] - headings_rad[:, None]) < half
        return near.sum(axis=1) >= self.gc.look_min_vectors

    def open_m(self, percept, heading_rel_rad: float) -> float:
        """How far the robot may go along a heading: to the first obstacle, and no further
        than its floor was seen free."""
        clear = self.clearance(percept.memory_points, heading_rel_rad)
        seen = self.seen(getattr(percept, "free_points", None), heading_rel_rad)
        return clear if seen is None else min(clear, seen)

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
        sec_angles, sums = hist.sections(gc.sections)
        cols = hist.column_angle_rad.size / gc.sections
        depth_score = sums / (cols * hist.max_range_m)
        if self._filtered is None or self._filtered.shape != depth_score.shape:
            self._filtered = depth_score.copy()
        else:
            self._filtered += gc.score_alpha * (depth_score - self._filtered)
        # the sections score the ways (seed 000); the avoidance angle itself is searched on a
        # finer grid: a doorway or a gap between two crates is passable along a few degrees only
        angles = heading_grid(float(sec_angles[0]), float(sec_angles[-1]), math.radians(gc.heading_step_deg))
        score = np.interp(angles, sec_angles, self._filtered)
        clear = clearances_m(pts, angles, self.half_width_m, self.front_m, gc.lookahead_m)
        tight = clearances_m(pts, angles, self.tight_half_width_m, self.front_m, gc.lookahead_m)
        seen = self.seen_many(free, angles)
        seen_arr = np.full(angles.shape, gc.lookahead_m) if seen is None else seen
        # a way is safe when nothing was seen in it and its floor was seen free: a bare wall
        # gives no vectors, and unknown is not free
        floor_ok = seen_arr >= self.safe_clearance_m()
        wide_ok = (clear >= self.safe_clearance_m()) & floor_ok
        tight_ok = (tight >= self.safe_clearance_m()) & floor_ok    # passable with the small margin, slowly
        off_goal = np.abs((angles - goal_rel_rad + math.pi) % (2 * math.pi) - math.pi)

        # the fine grid offers many near-equal ways where the view is open: any change of
        # heading costs a little (the same for a small and a large one), so noise in the scores
        # does not make the robot weave, and a real avoidance is not put off
        off_now = np.abs((angles - prev_rel_rad + math.pi) % (2 * math.pi) - math.pi)
        steer = gc.steer_cost * np.minimum(1.0, off_now / (2 * math.radians(gc.heading_step_deg)))

        def total(c: np.ndarray, handicap: float) -> np.ndarray:
            # a way nobody saw free scores as if blocked where its floor was last seen (it is
            # not safe either: safe needs the floor seen free)
            reach = np.minimum(np.minimum(c, seen_arr), gc.lookahead_m) / gc.lookahead_m
            return (0.5 * score + 0.5 * reach - gc.goal_weight * off_goal - steer - handicap)

        wide_total = np.where(wide_ok, total(clear, 0.0), -np.inf)
        tight_total = np.where(tight_ok, total(tight, gc.tight_penalty), -np.inf)
        tight_only = tight_total > wide_total          # a way the small margin makes much longer, or the only one
        safe = wide_ok | tight_ok
        use_clear = np.where(tight_only, tight, clear)
        best_total = np.maximum(wide_total, tight_total)
        if not safe.any():
            # nothing comfortably clear: the most open way (the goal breaks ties), which the
            # robot creeps along if there is room at all, or turns toward on the spot. Creeping
            # is how it learns (flow needs motion to see), but only toward texture it sees
            # (a bare wall is no texture) or floor it saw free.
            self._current = None
            # creep_every_cell: the cells seen once count too, as the body's sweep then counts
            # them: else the creep aims at a way the sweep vetoes (doorway seed 0 with
            # rot_refine off: toward a painted wall, for 20 s)
            cells = getattr(percept, "all_cells", None)
            if gc.creep_every_cell and cells is not None:
                every = cells()
                clear = clearances_m(every, angles, self.half_width_m, self.front_m, gc.lookahead_m)
                tight = clearances_m(every, angles, self.tight_half_width_m, self.front_m, gc.lookahead_m)
            looked = self.looked(percept, angles) | (seen_arr > gc.free_beyond_m + 1e-9)
            # the wide margin where it leaves room to creep: the small one is for a doorway
            roomy = np.where(looked, clear, 0.0)
            wide_room = roomy >= gc.stop_distance_m + gc.creep_room_m + gc.unblock_room_m
            only_tight = not wide_room.any()
            open_ = np.where(looked, tight, 0.0) if only_tight else np.where(wide_room, roomy, -np.inf)
            best = int(np.argmax(np.minimum(open_, gc.lookahead_m) + 0.2 * np.minimum(np.minimum(open_, seen_arr), gc.lookahead_m)
                                 - 0.05 * off_goal))
            return Choice(float(angles[best]), float(open_[best]), False, True, _section(sec_angles, angles[best]),
                          sums, None if seen is None else float(seen[best]), only_tight)
        cand = best_total
        best = int(np.argmax(cand))
        if self._current is not None:
            cur = int(np.argmin(np.abs(angles - self._current)))
            if safe[cur] and cand[best] < cand[cur] + gc.switch_margin:
                best = cur
        self._current = float(angles[best])
        return Choice(float(angles[best]), float(use_clear[best]), True, True, _section(sec_angles, angles[best]),
                      sums, None if seen is None else float(seen[best]), bool(tight_only[best]))
