"""Flow vectors on something that moves on its own are no static obstacle (seed 004's point).

The depth stage reads every vector as the static world's: time to contact from the flow's
radial part. Someone crossing far ahead near the focus of expansion breaks that: on the
vertical edge of their outline only the flow across the edge is measured, and their sideways
motion there reads exactly as the radial flow of a pole a few tens of cm away (time to
contact = the edge's distance to the FOE over its sideways flow). Measured in `crossing`: a
person 10 m off, walking across at 1.5 m/s, made obstacle points 0.3-0.5 m in front of the
robot, frame after frame, and the robot said "no safe way" and stood.

The people detector's last run (moving.py: the seed 004 gate on dense flow) knows which
pixels move and, per image column, where the floor contact is: a thing seen above the contact
can be no nearer than that (its ground-contact bound). A vector on a moving pixel above its
column's contact, whose flow depth is `ratio` times nearer than that bound, is such a phantom:
a static thing standing there would hide the contact. Phantoms are not made obstacles. What
stays an obstacle: everything on pixels the detector saw static, everything at or below a
contact (someone near, whose feet are in view), and everything the bound allows (a person at
their own range), so a person stepping in front of the robot still stops it without their
track. Where the detector's dense floor test fails near the bottom of the view (often while
driving), the contact is the view's bottom, the bound is the nearest floor in view, and
phantoms farther than half of that stay obstacles: measured in `crossing`, the test removes
most of them, not all.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["phantom_movers"]


def phantom_movers(result, x_px: np.ndarray, y_px: np.ndarray, depth_m: np.ndarray,
                   dilate_px: int, ratio: float) -> np.ndarray:
    """Which vectors (x_px, y_px: full-resolution pixels; depth_m: flow depth along the optical
    axis) are phantoms (see the module's doc). result: the people detector's MovingResult
    (mask and per-column bounds at `result.scale`); dilate_px: the mask grows by this many of
    its own pixels (it is a frame or two old, and an outline's vectors straddle it)."""
    n = x_px.size
    if result is None or result.near_rho is None or result.contact_row is None or n == 0:
        return np.zeros(n, bool)
    mask = result.mask.astype(np.uint8)
    if dilate_px > 0:
        mask = cv2.dilate(mask, np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8))
    h, w = mask.shape
    with np.errstate(invalid="ignore"):
        xs = np.clip(np.nan_to_num(x_px * result.scale).astype(np.int64), 0, w - 1)
        ys = np.clip(np.nan_to_num(y_px * result.scale).astype(np.int64), 0, h - 1)
    row, rho = result.contact_row[xs], result.near_rho[xs]
    with np.errstate(invalid="ignore"):
        nearer = np.isfinite(depth_m) & (depth_m > 0) & (rho > 0) & (depth_m * ratio * rho < 1.0)
    return (mask[ys, xs] > 0) & (row >= 0) & (ys <= row) & nearer
