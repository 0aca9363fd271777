"""Corridor mode (seed 002 section 4.2): the image in a grid of m rows x n columns, the time
to transit of every tracked point binned into it, points above the TTT threshold ignored;
the outer columns balanced with eq. 14 (uniform flow) or eq. 15 (divergent flow), and the
middle column watched for a wall ahead, which seed 002 could not handle."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class CorridorSignal:
    ttt_left_s: float
    ttt_right_s: float
    ttt_middle_s: float
    control: float            # eq. 14/15, 1/s; positive: the left is nearer, steer right
    divergent: bool
    wall_ahead: bool


def grid_ttt(x_px: np.ndarray, y_px: np.ndarray, ttt_s: np.ndarray, width: int, height: int,
             rows: int, cols: int, threshold_s: float) -> np.ndarray:
    """Mean TTT per grid cell (nan where the cell has no point under the threshold)."""
    ok = np.isfinite(ttt_s) & (ttt_s > 0) & (ttt_s <= threshold_s)
    c = np.clip((x_px[ok] * cols / width).astype(int), 0, cols - 1)
    r = np.clip((y_px[ok] * rows / height).astype(int), 0, rows - 1)
    cell = r * cols + c
    s = np.bincount(cell, ttt_s[ok], rows * cols)
    n = np.bincount(cell, None, rows * cols)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (s / n).reshape(rows, cols)


def balance(grid: np.ndarray, du_left: float, du_right: float, wall_ttt_s: float) -> CorridorSignal:
    """Seed 002 eq. 14-15 on the outer columns of the grid; the middle columns' least cell
    TTT against the wall threshold."""
    cols = grid.shape[1]
    left = np.nanmean(grid[:, 0]) if np.isfinite(grid[:, 0]).any() else np.nan
    right = np.nanmean(grid[:, -1]) if np.isfinite(grid[:, -1]).any() else np.nan
    mid = grid[:, 1:cols - 1]
    middle = np.nanmin(mid) if np.isfinite(mid).any() else np.nan
    inv_l = 0.0 if not np.isfinite(left) else 1.0 / left
    inv_r = 0.0 if not np.isfinite(right) else 1.0 / right
    # divergent: the left side flows left and the right side right (forward motion)
    divergent = not (du_left * du_right > 0)
    if divergent:
        control = inv_l - inv_r                                   # eq. 15
    else:
        motion = -1.0 if du_left > 0 else 1.0                     # scene flows right: moving left
        control = motion * (inv_l + inv_r)                        # eq. 14
    return CorridorSignal(left, right, middle, float(control), divergent,
                          bool(np.isfinite(middle) and middle < wall_ttt_s))
