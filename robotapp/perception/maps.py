"""What perception remembers and how it draws it: the obstacle memory (odometry frame), the
safety distribution histogram (seed 000 section 3.1) and the obstacle map (seed 001 section 3).

All points here are in the robot frame of the newest frame unless named *_odom: x forward,
y left, metres."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robotapp.perception.arrays import stack_columns


def floor_in_view(cam, xy_robot_m: np.ndarray, margin: float = 0.05) -> np.ndarray:
    """Which robot-frame floor points the camera sees (pinhole projection, the image shrunk
    by `margin` of its size on every side so that lens distortion at the edges cannot make a
    point count as seen that is not). An obstacle whose foot is out of view may still show
    its top, but then it is kept rather than forgotten: the safe side."""
    P_r = np.zeros((len(xy_robot_m), 3))
    P_r[:, :2] = xy_robot_m
    P_c = (P_r - cam.mount_m) @ cam.R_rc
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cam.fx * P_c[:, 0] / P_c[:, 2] + cam.cx
        v = cam.fy * P_c[:, 1] / P_c[:, 2] + cam.cy
    mx, my = margin * cam.width, margin * cam.height
    return (P_c[:, 2] > 1e-6) & (u >= mx) & (u < cam.width - mx) & (v >= my) & (v < cam.height - my)


class ObstacleMemory:
    """Obstacle evidence in the odometry frame, in cells of `cell_m` (bounded: at most
    `capacity` cells, the oldest replaced first). Each cell keeps where its points lie, how
    many frames saw it and when last. Cells out of view are kept for `memory_s` (the robot
    passes beside what it saw; with `travel_mps`, while fresh depth comes, that is counted in
    the way travelled, `travel_mps` metres a second, never faster than the clock); in view
    only for `memory_in_view_s` while fresh depth arrives (what moved away is forgotten).
    Temporal filtering: a cell counts as an obstacle once `min_frames` frames saw it; a
    mismatched vector rarely lands in the same place twice, a real surface does frame after
    frame; one seen `settled_frames` times (or touched) is taken for something that stays there
    (a person walking past fills a cell for a few frames)."""

    def __init__(self, capacity: int, memory_s: float, in_view_s: float, cell_m: float = 0.15,
                 min_frames: int = 2, settled_frames: int | None = None, travel_mps: float = 0.0):
        self.capacity = capacity
        self.travel_mps = travel_mps
        self._last_xy: tuple[float, float] | None = None
        self.memory_ns = int(memory_s * 1e9)
        self.in_view_ns = int(in_view_s * 1e9)
        self.cell_m = cell_m
        self.min_frames = min_frames
        self.settled_frames = max(min_frames, settled_frames if settled_frames is not None else min_frames)
        self.xy = np.full((capacity, 2), np.nan)
        self.t_ns = np.zeros(capacity, np.int64)
        self.frames = np.zeros(capacity, np.int32)
        self.key = np.zeros(capacity, np.int64)
        self.top_m = np.full(capacity, np.inf)     # the highest point seen in the cell (inf: not known, a contact)
        self._slot: dict[int, int] = {}
        self._i = 0
        self._last_expire_ns: int | None = None
        # the live cells (x finite), kept as they change: the per-frame calls touch these
        # few hundred, not all `capacity` slots
        self._alive = bytearray(capacity)
        self._live = np.zeros(0, np.intp)          # their slots, ascending (the order a scan finds them)
        self._robot: tuple | None = None           # (pose, robot-frame points of _live) from expire

    def clear(self) -> None:
        self.xy[:] = np.nan
        self.frames[:] = 0
        self._slot.clear()
        self._alive = bytearray(self.capacity)
        self._live = np.zeros(0, np.intp)
        self._robot = None

    def _keys(self, xy: np.ndarray) -> np.ndarray:
        ij = np.floor(xy / self.cell_m).astype(np.int64)
        return ((ij[:, 0] & 0xFFFFFFF) << 28) | (ij[:, 1] & 0xFFFFFFF)

    def add(self, xy_odom: np.ndarray, t_ns: int, certain: bool = False, height_m: np.ndarray | None = None) -> None:
        """Evidence of this frame; `certain` (a contact, not a view) counts as settled at once.
        height_m: each point's height over the floor (None: not known)."""
        if len(xy_odom):
            ok = np.isfinite(xy_odom).all(axis=1)
            xy_odom = xy_odom[ok]
            if height_m is not None:
                height_m = np.asarray(height_m, float)[ok]
        if len(xy_odom) == 0:
            return
        keys = self._keys(xy_odom)
        ukeys, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
        if height_m is None:                 # the floor memory, a contact: no heights, no per-cell maximum
            top = np.full(ukeys.size, np.inf)
        else:
            top = np.full(ukeys.size, -np.inf)
            np.maximum.at(top, inv, np.where(np.isnan(height_m), np.inf, height_m))
        # the per-cell sums in point order, as np.add.at adds them (the same bits), by bincount
        mean = stack_columns(np.bincount(inv, xy_odom[:, 0], ukeys.size), np.bincount(inv, xy_odom[:, 1], ukeys.size))
        mean /= cnt[:, None]
        self._robot = None
        alive = self._alive
        born: list[int] = []              # slots that come alive
        odd = False                       # a non-finite x written: its slot counts as dead
        # a few dozen cells a frame: Python floats, not 2-element arrays (the same operations)
        for k, (mx, my), tz in zip(ukeys.tolist(), mean.tolist(), top.tolist()):
            j = self._slot.get(k)
            if j is not None and alive[j]:
                x, y = self.xy[j].tolist()
                x = x + 0.3 * (mx - x)
                self.xy[j] = (x, y + 0.3 * (my - y))
                self.frames[j] = max(self.frames[j] + 1, self.settled_frames if certain else 0)
                self.t_ns[j] = t_ns
                self.top_m[j] = max(self.top_m[j], tz)
            else:
                j = self._i
                self._i = (self._i + 1) % self.capacity
                if alive[j]:
                    self._slot.pop(int(self.key[j]), None)
                else:
                    born.append(j)
                x = mx
                self.xy[j] = (mx, my)
                self.frames[j] = self.settled_frames if certain else 1
                self.t_ns[j] = t_ns
                self.top_m[j] = tz
                self.key[j] = k
                self._slot[k] = j
            if math.isfinite(x):
                alive[j] = 1
            else:
                alive[j] = 0
                odd = True
        if odd:
            self._live = np.flatnonzero(np.frombuffer(alive, np.uint8))
        elif born:
            # the born slots were dead, so not in _live: no duplicates
            self._live = np.sort(np.concatenate((self._live, born)))

    def expire(self, now_ns: int, pose: tuple[float, float, float], half_fov_rad: float,
               view_range_m: float, fresh: bool, cam_x_m: float, hold: str = "none",
               view_fn=None) -> None:
        """Forget what is too old. Without fresh depth (the robot stands or turns on the spot)
        nothing can replace what it remembers, so `hold` stops the ageing of the cells out of
        view ("out_of_view": what the robot passed is still there when it moves on) or of all
        ("all": the floor does not move away); in view, people may. `view_fn` (robot-frame
        points -> mask) narrows 'in view' to where the camera really looks: the floor just
        ahead is below the image and cannot be renewed there, so it must not age as if seen."""
        idx = self._live
        last, self._last_expire_ns = self._last_expire_ns, now_ns
        last_xy, self._last_xy = self._last_xy, (pose[0], pose[1])
        self._robot = None
        if idx.size == 0:
            return
        r = to_robot(self.xy[idx], pose)
        bearing = np.arctan2(r[:, 1], r[:, 0] - cam_x_m)
        in_view = (np.abs(bearing) < half_fov_rad * 0.9) & (r[:, 0] - cam_x_m > 0.3) & \
                  (np.hypot(r[:, 0], r[:, 1]) < view_range_m)
        if view_fn is not None:
            in_view &= view_fn(r)
        if last is not None and now_ns > last:
            if hold != "none":
                keep = idx if hold == "all" else idx[~in_view]
                self.t_ns[keep] += now_ns - last
            elif self.travel_mps > 0 and last_xy is not None:
                # out of view, it ages by the way travelled, not by the clock (odometry drifts
                # with distance; a thing passed at creep speed is still beside the body)
                aged_ns = min(now_ns - last, int(math.dist(last_xy, self._last_xy) / self.travel_mps * 1e9))
                self.t_ns[idx[~in_view]] += now_ns - last - aged_ns
        age = now_ns - self.t_ns[idx]
        dead = age > self.memory_ns
        if fresh:
            dead |= in_view & (age > self.in_view_ns)
        if dead.any():
            self._remove(idx[dead])
            kept = ~dead
            idx, r = idx[kept], r[kept]
        # points_robot at this pose takes these rows (to_robot works row by row: the same bits)
        self._robot = (pose, r)

    def _remove(self, gone: np.ndarray) -> None:
        """Forget these slots (a subset of _live, in its order)."""
        for k in self.key[gone].tolist():
            self._slot.pop(k, None)
        self.xy[gone] = np.nan
        self.frames[gone] = 0
        alive = self._alive
        for j in gone.tolist():
            alive[j] = 0
        self._live = self._live[np.isin(self._live, gone, invert=True)]
        self._robot = None

    def see_through(self, floor_robot_m: np.ndarray, pose: tuple[float, float, float], cam_m: np.ndarray,
                    margin_m: float, depth_ratio: float = 2.0) -> int:
        """Free-space evidence against what is remembered: a floor point seen this frame beyond a
        cell, along the same line of sight, whose ray passes over the cell lower than the highest
        point seen there (by margin_m) could not have been seen if that thing stood there; but
        the floor must lie beyond depth_ratio times the cell's range (a real thing's depth, from
        flow, can be half its true range: crate-gap's crates, 1.06 m off, read 0.55 m, and the
        floor truly seen in front of them would have erased them) and within a quarter cell
        of its line of sight (floor seen past a thing's edge, through a gap). Such
        a cell loses one frame of its count (and is forgotten at 0): a phantom of one or two
        frames' mismatched flow goes within a frame or two of being looked through; a low
        thing the ray passes over is not touched, nor a settled cell (a wall seen for long, a
        contact), nor one whose height is not known. Returns the cells forgotten."""
        idx = self._live
        if idx.size == 0 or len(floor_robot_m) == 0:
            return 0
        young = self.frames[idx] < self.settled_frames
        young &= np.isfinite(self.top_m[idx])
        if not young.any():
            return 0
        cand = idx[young]
        r = to_robot(self.xy[cand], pose)
        cx, cy, cam_h = float(cam_m[0]), float(cam_m[1]), float(cam_m[2])
        d = np.hypot(r[:, 0] - cx, r[:, 1] - cy)
        b = np.arctan2(r[:, 1] - cy, r[:, 0] - cx)
        fd = np.hypot(floor_robot_m[:, 0] - cx, floor_robot_m[:, 1] - cy)
        fb = np.arctan2(floor_robot_m[:, 1] - cy, floor_robot_m[:, 0] - cx)
        order = np.argsort(fb, kind="stable")
        fb, fd = fb[order], fd[order]
        # the floor hidden by a thing of height top at range d lies from its foot out to where
        # the ray over its top meets the floor (for ever if it is as tall as the camera)
        top = self.top_m[cand] - margin_m
        with np.errstate(divide="ignore"):
            shadow = np.where(top >= cam_h, np.inf, d / np.maximum(1.0 - top / cam_h, 1e-9))
        start = depth_ratio * d + self.cell_m
        near = (shadow > start) & (start < fd.max())
        # the floor points along each cell's line of sight (bearings within the image, no
        # wrap-around): pairs by the sorted bearings
        half = np.arctan2(self.cell_m / 4, np.maximum(d, 1e-6))
        lo = np.searchsorted(fb, b - half, "right")
        hi = np.searchsorted(fb, b + half, "left")
        n = np.where(near, np.maximum(hi - lo, 0), 0)
        if n.sum() == 0:
            return 0
        cell = np.repeat(np.arange(cand.size), n)
        k = np.arange(cell.size) - np.repeat(np.cumsum(n) - n, n) + np.repeat(lo, n)
        inside = (fd[k] > start[cell]) & (fd[k] < shadow[cell])
        hidden = np.zeros(cand.size, bool)
        hidden[cell[inside]] = True
        hit = cand[hidden]
        if hit.size == 0:
            return 0
        self.frames[hit] -= 1
        gone = hit[self.frames[hit] <= 0]
        if gone.size:
            self._remove(gone)
        return int(gone.size)

    def points_robot(self, pose: tuple[float, float, float], confirmed: bool = True,
                     settled: bool = False) -> np.ndarray:
        """The remembered obstacle cells (robot frame); only the confirmed ones unless asked,
        only the settled ones if asked."""
        live = self._live
        sel = None
        if settled:
            sel = self.frames[live] >= self.settled_frames
        elif confirmed:
            sel = self.frames[live] >= self.min_frames
        cached = self._robot
        if cached is not None and cached[0] is pose:
            r = cached[1]
            return r.copy() if sel is None else r[sel]
        return to_robot(self.xy[live] if sel is None else self.xy[live[sel]], pose)


def to_odom(xy_robot: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    x, y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    return stack_columns(x + c * xy_robot[:, 0] - s * xy_robot[:, 1], y + s * xy_robot[:, 0] + c * xy_robot[:, 1])


def to_robot(xy_odom: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    x, y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    dx, dy = xy_odom[:, 0] - x, xy_odom[:, 1] - y
    return stack_columns(c * dx + s * dy, -s * dx + c * dy)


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
        # np.histogram2d(r, col, bins=(depth_edges, arange(columns + 1))) by its own rule
        # (searchsorted, right side; no r reaches the last edge) without its generic overhead
        row = np.searchsorted(depth_edges, r, side="right") - 1
        counts = np.bincount(row * columns + col, minlength=depth_bins * columns)
        counts = counts.reshape(depth_bins, columns).astype(np.int32)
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
