"""The flow sources perception can use, chosen by `[guide] flow_method`. Each turns the newest
frame into matched points (x0, y0) in an earlier frame -> (x1, y1) in this one, with a
weight, so one depth stage serves all three:

  seed     the fixed-point core of seed 000 (robotapp.flow), imported when first used
  corners  seed 001: good features to track, normalised cross-correlation in a search
           window, tracks kept over frames and vectors taken over 1 to 5 of them
  lk       seed 002: FAST, grid-FAST or ORB keypoints, pyramidal Lucas-Kanade with the
           forward-backward check and the edge-margin filter, replenished to a target count
"""
from __future__ import annotations

import collections
import logging
from dataclasses import dataclass

import numpy as np

from robotapp.perception.arrays import stack_columns

log = logging.getLogger("robotapp.perception")


@dataclass(eq=False)
class FlowField:
    x0: np.ndarray          # float64 px in the base frame
    y0: np.ndarray
    x1: np.ndarray          # float64 px in the newest frame
    y1: np.ndarray
    weight: np.ndarray      # float64 >= 0, relative confidence
    t0_ns: int              # capture time of the base frame
    t1_ns: int
    tensor: np.ndarray | None = None   # (n,3) Mxx, Mxy, Myy: local structure tensor, trace 1 (aperture)
    short: "FlowField | None" = None   # one-frame vectors where this (longer) field has none (seed)

    @property
    def size(self) -> int:
        return int(self.x0.size)

    def subset(self, keep: np.ndarray) -> "FlowField":
        """The vectors `keep` selects (a mask or indices), with this field's times."""
        cols = (getattr(self, k)[keep] for k in ("x0", "y0", "x1", "y1", "weight"))
        return FlowField(*cols, self.t0_ns, self.t1_ns, None if self.tensor is None else self.tensor[keep])

    def joined(self, other: "FlowField") -> "FlowField":
        """This field's vectors and then another's, with this one's times (the points say
        where they are; each field's own times are for its depth)."""
        cols = (np.concatenate([getattr(self, k), getattr(other, k)]) for k in ("x0", "y0", "x1", "y1", "weight"))
        return FlowField(*cols, self.t0_ns, self.t1_ns)

    @classmethod
    def empty(cls, t0_ns: int = 0, t1_ns: int = 0) -> "FlowField":
        z = np.zeros(0)
        return cls(z, z, z, z, z, t0_ns, t1_ns)


def _median(a: np.ndarray) -> float:
    """np.median of a non-empty 1-d array without nan, by its definition (the middle value,
    or the mean of the middle two): the same value without np.median's generic machinery,
    a large share of the tracker's own time."""
    s = np.sort(a)
    m = s.size // 2
    return float(s[m] if s.size % 2 else (s[m - 1] + s[m]) / 2)


class SeedTracker:
    """The flow core of issue 3. Imported lazily: perception must load without it.

    The core matches two frames; the robot moves about 3 cm between two frames at 1 m/s and
    the depth error grows as the baseline shrinks (seed 001 section 8), so the base frame is
    `track_frames` frames back, fewer while the robot turns fast (the pyramid's reach bounds
    the displacement; `max_span` from the caller's predicted rotation)."""

    name = "seed"

    def __init__(self, pc):
        from robotapp.flow import FlowCore, FlowParams   # noqa: deferred on purpose
        self.core = FlowCore(FlowParams(search_radius=pc.seed_search_radius, patch_radius=pc.seed_patch_radius,
                                        levels=pc.seed_levels, min_gradient=pc.seed_min_gradient,
                                        max_points=pc.max_points), backend="auto")
        self.backend = getattr(self.core, "backend", "auto")
        self.span = pc.track_frames
        self.fb_max_px = pc.fb_max_px if pc.seed_fb_check else None
        self.short_gap_px = pc.seed_short_gap_px if pc.seed_short_gap_px > 0 else None
        self._frames: collections.deque = collections.deque(maxlen=self.span + 1)   # (gray, t_ns)

    def reset(self) -> None:
        self._frames.clear()

    def track(self, gray: np.ndarray, t_ns: int, max_span: int | None = None) -> FlowField | None:
        self._frames.append((gray, t_ns))
        if len(self._frames) < 2:
            return None
        span = min(self.span, len(self._frames) - 1, max(1, max_span) if max_span is not None else self.span)
        prev = self._frames[-1 - span]
        fld = self._match(prev, gray, t_ns)
        if span > 1 and self.short_gap_px is not None:
            fld.short = self._short(fld, gray, t_ns)
            if not fld.size:               # nothing held over the span (the view filled by a near thing)
                return fld.short
        return fld

    def _match(self, prev: tuple, gray: np.ndarray, t_ns: int) -> FlowField:
        """The core's own points of `prev` matched into `gray`, forward-backward checked."""
        f = self.core.compute(prev[0], gray, points=None)
        x = np.asarray(f.x, np.float64)
        y = np.asarray(f.y, np.float64)
        q = np.asarray(f.quality, np.float64)
        ok = q > 0
        x1 = x + np.asarray(f.u, np.float64)
        y1 = y + np.asarray(f.v, np.float64)
        if self.fb_max_px is not None and ok.any():
            ok[ok] = self._returns(gray, prev[0], x[ok], y[ok], x1[ok], y1[ok])
        q_ok = q[ok]
        scale = _median(q_ok) if q_ok.size else 1.0
        return FlowField(x[ok], y[ok], x1[ok], y1[ok], np.minimum(q_ok / max(scale, 1.0), 3.0), prev[1], t_ns)

    def _returns(self, gray: np.ndarray, prev: np.ndarray, x: np.ndarray, y: np.ndarray, x1: np.ndarray,
                 y1: np.ndarray) -> np.ndarray:
        """The forward-backward check (as seed 002 does for LK): the matched points tracked
        back; True where a match returns to where it started. The core takes integer points,
        so the round trip is compared after the rounding shift."""
        h, w = gray.shape
        pts = stack_columns(np.clip(np.round(x1), 0, w - 1), np.clip(np.round(y1), 0, h - 1)).astype(np.int32)
        b = self.core.compute(gray, prev, points=pts)
        bu, bv = np.full(len(pts), np.nan), np.full(len(pts), np.nan)
        if len(b.x):                       # match the returned vectors to the points asked for
            bkey = np.asarray(b.y, np.int64) * w + np.asarray(b.x, np.int64)
            order = np.argsort(bkey)
            pkey = pts[:, 1].astype(np.int64) * w + pts[:, 0]
            bkey_sorted = bkey[order]
            j = np.clip(np.searchsorted(bkey_sorted, pkey), 0, len(order) - 1)
            hit = bkey_sorted[j] == pkey
            bu[hit] = np.asarray(b.u, np.float64)[order][j[hit]]
            bv[hit] = np.asarray(b.v, np.float64)[order][j[hit]]
        with np.errstate(invalid="ignore"):
            return np.hypot(x1 + bu - x, y1 + bv - y) <= self.fb_max_px   # nan (none came back): False

    def _short(self, fld: FlowField, gray: np.ndarray, t_ns: int) -> FlowField:
        """One-frame vectors where the long span has none. A thing close ahead moves beyond
        the pyramid's reach over the long span (a person 0.9 m ahead at 1 m/s: 22-25 px over
        3 frames, the core reaches 21 px) and its matches fail the round trip; over one frame
        they hold (crossing, seed 0: median error 0.33 px). Kept only in grid cells of the
        newest frame with no long-span vector: elsewhere the long baseline is the better depth."""
        s = self._match(self._frames[-2], gray, t_ns)
        if not s.size:
            return s
        g = self.short_gap_px
        h, w = gray.shape
        gw = w // g + 1

        def cell(f: FlowField) -> np.ndarray:
            row, col = np.clip(f.y1, 0, h - 1) // g, np.clip(f.x1, 0, w - 1) // g
            return row.astype(np.int64) * gw + col.astype(np.int64)
        taken = np.zeros((h // g + 1) * gw, bool)
        taken[cell(fld)] = True
        free = ~taken[cell(s)]
        return s.subset(free)


def _grid_fast(gray: np.ndarray, mask: np.ndarray, want: int, threshold: int, grid: int) -> np.ndarray:
    """FAST corners spread over a grid x grid layout: the strongest few per cell."""
    import cv2
    fast = cv2.FastFeatureDetector_create(threshold=threshold, nonmaxSuppression=True)
    kps = fast.detect(gray, mask)
    if not kps:
        return np.zeros((0, 2), np.float32)
    pts = np.array([k.pt for k in kps], np.float32)
    resp = np.array([k.response for k in kps], np.float32)
    h, w = gray.shape
    cell = (np.minimum((pts[:, 1] * grid / h).astype(int), grid - 1) * grid
            + np.minimum((pts[:, 0] * grid / w).astype(int), grid - 1))
    per_cell = max(1, want // (grid * grid))
    order = np.lexsort((-resp, cell))
    cells_sorted = cell[order]
    first = np.searchsorted(cells_sorted, cells_sorted, side="left")
    rank = np.arange(order.size) - first
    return pts[order[rank < per_cell]]


class LKTracker:
    """Seed 002's tracker. Tracks are chained frame to frame; like the corner tracker a
    vector spans `track_frames` frames, because depth error falls with the baseline."""

    name = "lk"

    def __init__(self, pc):
        self.pc = pc
        self.span = pc.track_frames
        self._frames: collections.deque = collections.deque(maxlen=self.span + 1)   # (gray, t_ns)
        self._tracks = np.zeros((0, self.span + 1, 2), np.float32)
        self._age = np.zeros(0, np.int64)

    def reset(self) -> None:
        self._frames.clear()
        self._tracks = np.zeros((0, self.span + 1, 2), np.float32)
        self._age = np.zeros(0, np.int64)

    def _detect(self, gray: np.ndarray, want: int) -> np.ndarray:
        import cv2
        pc = self.pc
        h, w = gray.shape
        mask = np.zeros_like(gray)
        m = pc.edge_margin_px
        mask[m:h - m, m:w - m] = 255
        for x, y in self._tracks[:, -1].astype(int):     # keep new keypoints apart from tracked ones
            cv2.circle(mask, (int(x), int(y)), pc.min_spacing_px, 0, -1)
        if want <= 0:
            return np.zeros((0, 2), np.float32)
        if pc.lk_detector == "orb":
            orb = cv2.ORB_create(nfeatures=want, fastThreshold=pc.fast_threshold, edgeThreshold=max(8, m))
            kps = orb.detect(gray, mask)
            return np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
        if pc.lk_detector == "fast":
            fast = cv2.FastFeatureDetector_create(threshold=pc.fast_threshold, nonmaxSuppression=True)
            kps = sorted(fast.detect(gray, mask), key=lambda k: -k.response)[:want]
            return np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
        return _grid_fast(gray, mask, want, pc.fast_threshold, pc.grid_cells)

    def _add(self, pts: np.ndarray) -> None:
        self._tracks = np.concatenate([self._tracks, np.repeat(pts[:, None, :].astype(np.float32), self.span + 1, axis=1)])
        self._age = np.concatenate([self._age, np.zeros(len(pts), np.int64)])

    def track(self, gray: np.ndarray, t_ns: int, max_span: int | None = None) -> FlowField | None:
        import cv2
        pc = self.pc
        self._frames.append((gray, t_ns))
        if len(self._frames) == 1:
            self._add(self._detect(gray, pc.max_points))
            return None
        prev = self._frames[-2][0]
        if len(self._tracks) < pc.max_points * pc.replenish_fraction:
            # replenish in the previous frame so the new points are tracked from this frame on
            self._add(self._detect(prev, pc.max_points - len(self._tracks)))
        if len(self._tracks) == 0:
            return FlowField.empty(self._frames[-2][1], t_ns)
        p0 = np.ascontiguousarray(self._tracks[:, -1]).reshape(-1, 1, 2)
        lk = dict(winSize=(pc.lk_window_px, pc.lk_window_px), maxLevel=pc.lk_levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, gray, p0, None, **lk)
        pb, st2, _ = cv2.calcOpticalFlowPyrLK(gray, prev, p1, None, **lk)
        p0, p1, pb = p0.reshape(-1, 2), p1.reshape(-1, 2), pb.reshape(-1, 2)
        fb = np.linalg.norm(p0 - pb, axis=1)
        h, w = gray.shape
        m = pc.edge_margin_px
        inside = (p1[:, 0] >= m) & (p1[:, 0] < w - m) & (p1[:, 1] >= m) & (p1[:, 1] < h - m)
        small = np.linalg.norm(p1 - p0, axis=1) <= pc.max_displacement_px
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < pc.fb_max_px) & inside & small
        self._tracks = np.concatenate([self._tracks[ok, 1:], p1[ok, None, :]], axis=1)
        self._age = self._age[ok] + 1
        span = min(self.span, len(self._frames) - 1)
        full = self._age >= span
        q = self._tracks[full, -1 - span].astype(np.float64)
        r = self._tracks[full, -1].astype(np.float64)
        w_fb = 1.0 / (1.0 + (fb[ok][full] / max(pc.fb_max_px, 1e-6)) ** 2)
        return FlowField(q[:, 0].copy(), q[:, 1].copy(), r[:, 0].copy(), r[:, 1].copy(), w_fb,
                         self._frames[-1 - span][1], t_ns)


class CornerTracker:
    """Seed 001: corners, NCC template matching in a search window around the predicted
    position, tracks chained frame to frame; a vector spans `track_frames` frames."""

    name = "corners"

    def __init__(self, pc):
        self.pc = pc
        self.span = pc.track_frames
        self._frames: collections.deque = collections.deque(maxlen=self.span + 1)   # (gray, t_ns)
        self._tracks = np.zeros((0, self.span + 1, 2), np.float64)   # positions, newest last
        self._age = np.zeros(0, np.int64)

    def reset(self) -> None:
        self._frames.clear()
        self._tracks = np.zeros((0, self.span + 1, 2))
        self._age = np.zeros(0, np.int64)

    def _detect(self, gray: np.ndarray, want: int) -> np.ndarray:
        import cv2
        pc = self.pc
        h, w = gray.shape
        mask = np.zeros_like(gray)
        m = pc.edge_margin_px + pc.search_px + pc.template_px
        mask[m:h - m, m:w - m] = 255
        for x, y in self._tracks[:, -1].astype(int):
            cv2.circle(mask, (int(x), int(y)), pc.min_spacing_px, 0, -1)
        c = cv2.goodFeaturesToTrack(gray, maxCorners=want, qualityLevel=pc.corner_quality,
                                    minDistance=pc.min_spacing_px, mask=mask, blockSize=5)
        return np.zeros((0, 2)) if c is None else c.reshape(-1, 2).astype(np.float64)

    def _match(self, prev: np.ndarray, curr: np.ndarray, pts: np.ndarray, pred: np.ndarray):
        import cv2
        pc = self.pc
        t, s = pc.template_px, pc.search_px
        h, w = curr.shape
        out = np.full((len(pts), 2), np.nan)
        score = np.zeros(len(pts))
        for i, ((x, y), (px, py)) in enumerate(zip(pts, pred)):
            xi, yi = int(round(x)), int(round(y))
            cx, cy = int(round(px)), int(round(py))
            if not (t <= xi < w - t and t <= yi < h - t and t + s <= cx < w - t - s and t + s <= cy < h - t - s):
                continue
            tpl = prev[yi - t:yi + t + 1, xi - t:xi + t + 1]
            win = curr[cy - t - s:cy + t + s + 1, cx - t - s:cx + t + s + 1]
            r = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
            _, best, _, (bx, by) = cv2.minMaxLoc(r)
            if best < pc.ncc_min:
                continue
            # parabolic sub-pixel peak on the correlation surface, where the peak is inside
            dx = dy = 0.0
            if 0 < bx < r.shape[1] - 1:
                a, b, c = r[by, bx - 1], r[by, bx], r[by, bx + 1]
                den = a - 2 * b + c
                dx = 0.5 * (a - c) / den if den < 0 else 0.0
            if 0 < by < r.shape[0] - 1:
                a, b, c = r[by - 1, bx], r[by, bx], r[by + 1, bx]
                den = a - 2 * b + c
                dy = 0.5 * (a - c) / den if den < 0 else 0.0
            out[i] = (cx - s + bx + dx + (x - xi), cy - s + by + dy + (y - yi))
            score[i] = best
        return out, score

    def track(self, gray: np.ndarray, t_ns: int, max_span: int | None = None) -> FlowField | None:
        pc = self.pc
        self._frames.append((gray, t_ns))
        if len(self._frames) == 1:
            pts = self._detect(gray, pc.max_points)
            self._tracks = np.repeat(pts[:, None, :], self.span + 1, axis=1)
            self._age = np.zeros(len(pts), np.int64)
            return None
        prev = self._frames[-2][0]
        last = self._tracks[:, -1]
        # constant-velocity prediction keeps the search window small for chained tracks
        vel = np.where((self._age >= 1)[:, None], last - self._tracks[:, -2], 0.0)
        new, score = self._match(prev, gray, last, last + vel)
        ok = np.isfinite(new[:, 0])
        tracks = np.concatenate([self._tracks[ok, 1:], new[ok, None, :]], axis=1)
        age = self._age[ok] + 1
        score = score[ok]
        self._tracks, self._age = tracks, age
        span = min(self.span, len(self._frames) - 1)
        full = age >= span
        base_t = self._frames[-1 - span][1]
        p0 = tracks[full, -1 - span]
        p1 = tracks[full, -1]
        field = FlowField(p0[:, 0].copy(), p0[:, 1].copy(), p1[:, 0].copy(), p1[:, 1].copy(),
                          np.clip((score[full] - pc.ncc_min) / (1 - pc.ncc_min + 1e-9), 0.05, 1.0), base_t, t_ns)
        if len(self._tracks) < pc.max_points * pc.replenish_fraction:
            add = self._detect(gray, pc.max_points - len(self._tracks))
            self._tracks = np.concatenate([self._tracks, np.repeat(add[:, None, :], self.span + 1, axis=1)])
            self._age = np.concatenate([self._age, np.zeros(len(add), np.int64)])
        return field


def make_tracker(method: str, pc):
    """The tracker named by the board; `seed` falls back to `lk` (logged) while the flow core
    is not installed, so the robot still guides."""
    if method == "seed":
        try:
            return SeedTracker(pc)
        except ImportError as exc:
            log.warning("flow method seed unavailable (%s); using lk", exc)
            return LKTracker(pc)
    if method == "corners":
        return CornerTracker(pc)
    if method == "lk":
        return LKTracker(pc)
    raise ValueError(f"unknown flow method {method!r}")
