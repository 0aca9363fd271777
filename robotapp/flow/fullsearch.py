"""The baseline: the full-search correlation of eq. 2 (SSD of intensity over a
(2n+1)^2 patch for every displacement in [-R, R]^2), with the parabola of eq. 5.

Same smoothed frames as the core, single level, no refinement: what the core's candidate
search and pyramid are measured against.
"""
from __future__ import annotations

import numpy as np

from . import reference as ref


def fullsearch_reference(prev: np.ndarray, curr: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                         radius: int, patch_radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer NumPy specification. Returns u_q8, v_q8 (int32, 1/256 px)."""
    xs = np.asarray(xs, np.int64)
    ys = np.asarray(ys, np.int64)
    if xs.size == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    s0, s1 = ref.smooth_u8(prev), ref.smooth_u8(curr)
    r = np.arange(-radius - 1, radius + 2)
    g = 2 * radius + 1
    cost = np.zeros((xs.size, r.size, r.size), np.int64)
    bx = xs[:, None, None] + r[None, None, :]
    by = ys[:, None, None] + r[None, :, None]
    for j in range(-patch_radius, patch_radius + 1):
        for i in range(-patch_radius, patch_radius + 1):
            d = ref._gather(s0, ys + j, xs + i)[:, None, None] - ref._gather(s1, by + j, bx + i)
            cost += d * d
    best = cost[:, 1:-1, 1:-1].reshape(xs.size, -1).argmin(axis=1)
    bv, bu = best // g + 1, best % g + 1
    pi = np.arange(xs.size)
    c0 = cost[pi, bv, bu]
    u = (bu - 1 - radius) * 256 + ref.parabola_q8(cost[pi, bv, bu - 1], c0, cost[pi, bv, bu + 1])
    v = (bv - 1 - radius) * 256 + ref.parabola_q8(cost[pi, bv - 1, bu], c0, cost[pi, bv + 1, bu])
    return u.astype(np.int32), v.astype(np.int32)


def fullsearch(prev: np.ndarray, curr: np.ndarray, xs: np.ndarray, ys: np.ndarray,
               radius: int, patch_radius: int, backend: str = "c") -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2 at the given pixels, by the C kernel ("c") or the reference ("reference")."""
    prev = np.ascontiguousarray(prev, np.uint8)
    curr = np.ascontiguousarray(curr, np.uint8)
    xs, ys = np.asarray(xs), np.asarray(ys)
    h, w = prev.shape
    if xs.size and (xs.min() < 0 or xs.max() >= w or ys.min() < 0 or ys.max() >= h):
        raise ValueError(f"points must lie inside the {w}x{h} frame")
    if backend == "reference":
        return fullsearch_reference(prev, curr, xs, ys, radius, patch_radius)
    from . import _flowcore  # ImportError if the C kernel was not built

    pts = np.ascontiguousarray(np.stack([xs, ys], axis=1), np.int32)
    u = np.zeros(len(pts), np.int32)
    v = np.zeros(len(pts), np.int32)
    _flowcore.fullsearch(prev, curr, prev.shape[0], prev.shape[1], radius, patch_radius, pts, u, v)
    return u, v
