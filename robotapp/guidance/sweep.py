"""The body's sweep: does a motion (v, omega) held for a short horizon bring the robot's
footprint onto a remembered obstacle? The heading choice looks ahead along straight paths
only; a turn also swings the body's corners sideways and back, where the camera no longer
sees but the obstacle memory still knows (a crate passed on the right, a door jamb)."""
from __future__ import annotations

import math

import numpy as np


class BodySweep:
    def __init__(self, length_m: float, width_m: float, offset_m: float, margin_m: float, horizon_s: float,
                 min_turn_rad: float = 0.35, steps: int = 8, max_omega_rps: float = math.inf):
        self.half_length_m = length_m / 2
        self.half_width_m = width_m / 2
        self.offset_m = offset_m          # footprint centre ahead of the axle
        self.margin_m = margin_m
        self.horizon_s = horizon_s
        self.min_turn_rad = min_turn_rad      # a slow turn is checked this far round: it goes on turning
        self.steps = steps
        self.max_omega_rps = max_omega_rps    # the drive's turn limit: no fallback turns harder

    def _inside(self, points: np.ndarray, x, y, c, s, grow_m: float) -> np.ndarray:
        """Which points the footprint (grown by grow_m) covers at the pose (x, y) with heading
        cosine c and sine s: floats (one pose, a mask of the points) or (P, 1) arrays (P
        poses, P masks)."""
        cx, cy = x + c * self.offset_m, y + s * self.offset_m
        dx, dy = points[:, 0] - cx, points[:, 1] - cy
        along = c * dx + s * dy
        lat = -s * dx + c * dy
        return (np.abs(along) < self.half_length_m + grow_m) & (np.abs(lat) < self.half_width_m + grow_m)

    def _poses(self, v_mps: float, omega_rps: float, horizon_s: float) -> tuple[np.ndarray, ...]:
        """The arc's `steps` poses after now, as (steps, 1) columns x, y, cos(yaw), sin(yaw)
        (math's cos and sin: numpy's may differ in the last bit, and the decisions must not)."""
        poses = []
        for k in range(1, self.steps + 1):
            t = horizon_s * k / self.steps
            yaw = omega_rps * t
            if abs(omega_rps) > 1e-6:
                r = v_mps / omega_rps
                x, y = r * math.sin(yaw), r * (1 - math.cos(yaw))
            else:
                x, y = v_mps * t, 0.0
            poses.append((x, y, math.cos(yaw), math.sin(yaw)))
        return tuple(np.array(col)[:, None] for col in zip(*poses))

    def contact_points(self, v_mps: float, omega_rps: float, spacing_m: float = 0.05) -> np.ndarray:
        """Where the body touches what it ran into, moving at (v, omega): robot-frame points
        just beyond the leading edge (the front walking forward, the back backing), or, for
        a turn on the spot, beyond the two corners that lead the swing. Just beyond the
        margin: a point under the grown footprint is taken for noise by hits()."""
        gap_m = self.margin_m + 0.005
        front, back = self.offset_m + self.half_length_m, self.offset_m - self.half_length_m
        w = self.half_width_m
        if abs(v_mps) < 0.05 and abs(omega_rps) > 0.1:
            points = []
            for x, y in ((front, w), (back, -w)):              # the corners that lead a left turn
                x, y = (x, y) if omega_rps > 0 else (x, -y)
                r = math.hypot(x, y)
                tx, ty = -y * math.copysign(1.0, omega_rps) / r, x * math.copysign(1.0, omega_rps) / r
                points.append((x + gap_m * tx, y + gap_m * ty))
            return np.array(points)
        edge = front + gap_m if v_mps >= 0 else back - gap_m
        ys = np.linspace(-w, w, max(2, int(round(2 * w / spacing_m)) + 1))
        return np.stack([np.full(ys.shape, edge), ys], axis=1)

    def horizon(self, omega_rps: float) -> float:
        """How far ahead a motion is checked: a slow turn goes on turning, so it is checked
        at least min_turn_rad round (within four horizons)."""
        if abs(omega_rps) > 1e-6:
            return min(max(self.horizon_s, self.min_turn_rad / abs(omega_rps)), 4 * self.horizon_s)
        return self.horizon_s

    def hits(self, points: np.ndarray, v_mps: float, omega_rps: float, horizon_s: float | None = None) -> bool:
        """True when the footprint (grown by the margin) would cover an obstacle point at some
        pose of the arc within the horizon (by default the motion's own). Points already
        under the grown footprint now are left out: they are noise or a contact the robot
        cannot undo by not moving, and must not freeze it."""
        if len(points) == 0 or (v_mps == 0.0 and omega_rps == 0.0):
            return False
        horizon = self.horizon(omega_rps) if horizon_s is None else horizon_s
        reach = self.half_length_m + self.offset_m + abs(v_mps) * horizon + self.margin_m + self.half_width_m
        near = points[np.hypot(points[:, 0], points[:, 1]) < reach]
        if len(near) == 0:
            return False
        near = near[~self._inside(near, 0.0, 0.0, 1.0, 0.0, self.margin_m)]
        if len(near) == 0:
            return False
        return bool(self._inside(near, *self._poses(v_mps, omega_rps, horizon), self.margin_m).any())

    def limit(self, points: np.ndarray, v_mps: float, omega_rps: float) -> tuple[float, float, bool]:
        """The commanded motion if its sweep is clear; else the same motion with less turn
        (down to none), else, walking, with more turn the same way (a wall the robot converges
        on at speed is met by the front corner whatever it does but turn away harder:
        side-door, 44.3 s), else none. Returns (v, omega, limited). Every fallback is checked
        at least as far ahead as the commanded motion was: a shorter look for the straight walk
        would favour it, and walk the robot into the wall the turn was avoiding."""
        if not self.hits(points, v_mps, omega_rps):
            return v_mps, omega_rps, False
        horizon = self.horizon(omega_rps)
        harder: tuple[float, ...] = ()
        if v_mps > 0.0 and omega_rps != 0.0 and math.isfinite(self.max_omega_rps):
            top = self.max_omega_rps / abs(omega_rps)
            harder = tuple(k for k in (2.0, 4.0) if k < top) + ((top,) if top > 1.0 else ())
        for k in (0.5, 0.25, 0.0) + harder:
            if not self.hits(points, v_mps, omega_rps * k, max(horizon, self.horizon(omega_rps * k))):
                return v_mps, omega_rps * k, True
        if omega_rps != 0.0 and not self.hits(points, 0.0, omega_rps):
            return 0.0, omega_rps, True           # the way ahead is taken; turning on the spot is clear
        return 0.0, 0.0, True
