"""Integer NumPy reference of the flow core: the readable specification and test oracle.

Every step is integer arithmetic with an explicit rounding rule, so that the C kernel
(`_flowcore.c`) can reproduce it bit for bit. Vectorised over points; loops run only over
small windows (patch, search grid, refinement window). Scales (see README.md):

  S      smoothed frame, uint8, grey levels
  Ex,Ey  central differences of S, int16, 2 x grey/px, range [-255, 255]
  Et     2 x (S1 - S0) at the predicted position, int16, same scale as Ex*u (u in px)
  cost   eq. 4 SSD of gradient features over the patch, int32
  u, v   Q8 fixed point: 1/256 px at the level they belong to
"""
from __future__ import annotations

import math

import numpy as np

# A level is used only if both of its sides have at least this many pixels.
MIN_LEVEL_SIZE_PX = 8
# Largest Gauss-Newton update per step (Q8): one pixel keeps a bad start from diverging.
MAX_STEP_Q8 = 256
# Marks a displacement that is not a candidate (above any reachable eq. 4 cost).
_NOT_CANDIDATE = np.int64(1) << 40


def smooth_u8(img: np.ndarray) -> np.ndarray:
    """3x3 binomial [1 2 1]^T [1 2 1] / 16, replicated border, rounded to uint8."""
    p = np.pad(img.astype(np.int32), 1, mode="edge")
    h = p[:, :-2] + 2 * p[:, 1:-1] + p[:, 2:]
    v = h[:-2] + 2 * h[1:-1] + h[2:]
    return ((v + 8) >> 4).astype(np.uint8)


def half_u8(img: np.ndarray) -> np.ndarray:
    """2x2 box average (rounded), output size floor(h/2) x floor(w/2)."""
    h2, w2 = img.shape[0] // 2, img.shape[1] // 2
    i = img[: 2 * h2, : 2 * w2].astype(np.int32)
    s = i[0::2, 0::2] + i[0::2, 1::2] + i[1::2, 0::2] + i[1::2, 1::2]
    return ((s + 2) >> 2).astype(np.uint8)


def gradients(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences Ex = S[x+1]-S[x-1], Ey likewise (replicated border), int16."""
    p = np.pad(s.astype(np.int16), 1, mode="edge")
    ex = p[1:-1, 2:] - p[1:-1, :-2]
    ey = p[2:, 1:-1] - p[:-2, 1:-1]
    return ex, ey


def levels_used(h: int, w: int, levels: int) -> int:
    n = 1
    while n < levels and min(h >> n, w >> n) >= MIN_LEVEL_SIZE_PX:
        n += 1
    return n


def pyramid(img: np.ndarray, n_levels: int) -> list[np.ndarray]:
    """Smoothed frames, finest first: S_k = smooth(L_k), L_{k+1} = half(S_k)."""
    out = [smooth_u8(img)]
    for _ in range(1, n_levels):
        out.append(smooth_u8(half_u8(out[-1])))
    return out


def selection_margin_px(patch_radius: int, refine_radius: int) -> int:
    return max(patch_radius, refine_radius) + 1


def cell_size_px(h: int, w: int, margin: int, max_points: int, cell_px: int) -> int:
    if cell_px > 0:
        return cell_px
    return max(1, math.isqrt(((h - 2 * margin) * (w - 2 * margin)) // max_points))


def select_points(ex: np.ndarray, ey: np.ndarray, min_gradient: int, max_points: int,
                  cell_px: int, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """Strongest pixel of each grid cell, if |Ex|+|Ey| >= min_gradient; at most max_points.

    Cells tile the interior (a margin of `margin` px is left out). Within a cell the first
    maximum in raster order wins. If more cells qualify than max_points, the strongest are
    kept; among equal strengths at the cut, the earlier cells (row-major) are kept.
    Returns x, y (int32) in cell order.
    """
    h, w = ex.shape
    ih, iw = h - 2 * margin, w - 2 * margin
    if ih <= 0 or iw <= 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    cell = cell_size_px(h, w, margin, max_points, cell_px)
    mag = np.abs(ex.astype(np.int32)) + np.abs(ey.astype(np.int32))
    ny, nx = -(-ih // cell), -(-iw // cell)
    padded = np.full((ny * cell, nx * cell), -1, np.int32)
    padded[:ih, :iw] = mag[margin : h - margin, margin : w - margin]
    blocks = padded.reshape(ny, cell, nx, cell).transpose(0, 2, 1, 3).reshape(ny * nx, -1)
    idx = np.argmax(blocks, axis=1)
    best = blocks[np.arange(ny * nx), idx]
    cells = np.flatnonzero(best >= min_gradient)
    best, idx = best[cells], idx[cells]
    if cells.size > max_points:
        t = np.sort(best)[::-1][max_points - 1]
        keep = best > t
        ties = np.flatnonzero(best == t)[: max_points - int(keep.sum())]
        keep[ties] = True
        cells, idx = cells[keep], idx[keep]
    ys = (cells // nx) * cell + idx // cell + margin
    xs = (cells % nx) * cell + idx % cell + margin
    return xs.astype(np.int32), ys.astype(np.int32)


def div_round(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den rounded to nearest, halves away from zero; den > 0. Matches C's div_round."""
    num = num.astype(np.int64)
    den = den.astype(np.int64)
    q = (np.abs(num) + den // 2) // den
    return np.where(num < 0, -q, q)


def _gather(img: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    h, w = img.shape
    return img[np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)].astype(np.int32)


def candidate_mask(ex: np.ndarray, ey: np.ndarray, et: np.ndarray, n: int) -> np.ndarray:
    """Eq. 4's search set: displacements (u, v) in [-N, N]^2 next to Ex*u + Ey*v + Et = 0.

    c(u, v) = Ex*u + Ey*v + Et. Between grid neighbours (u-1, v), (u, v) (and likewise
    along v) where the sign of c changes (c >= 0 versus c < 0), the endpoint with the
    smaller |c| is marked (the later one on a tie, as in the paper), clamped into the grid.
    The pairs run one step past the grid so a line just outside still marks the edge.
    A linear c changes sign at most once per row and per column: at most 2(2N+1) marks.
    If nothing is marked (the line misses the grid) the grid point with the least |c|
    (first in raster order) is the only candidate.
    Returns a bool array (P, 2N+1 [v], 2N+1 [u]).
    """
    g = 2 * n + 1
    r = np.arange(-n - 1, n + 2, dtype=np.int32)
    c = (ex.astype(np.int32)[:, None, None] * r[None, None, :]
         + ey.astype(np.int32)[:, None, None] * r[None, :, None]
         + et.astype(np.int32)[:, None, None])           # (P, v, u) on the extended grid
    p = c.shape[0]
    mask = np.zeros((p, g, g), bool)
    pidx = np.arange(p)
    for axis in (2, 1):
        cc = c[:, 1:-1, :] if axis == 2 else np.swapaxes(c[:, :, 1:-1], 1, 2)
        a, b = cc[:, :, :-1], cc[:, :, 1:]              # pair k: (k - N - 1, k - N)
        change = (a >= 0) != (b >= 0)
        has = change.any(axis=2)
        k = np.argmax(change, axis=2)
        ka = np.take_along_axis(np.abs(a), k[..., None], 2)[..., 0]
        kb = np.take_along_axis(np.abs(b), k[..., None], 2)[..., 0]
        grid_i = np.clip(np.where(kb <= ka, k, k - 1), 0, g - 1)
        pp, line = np.nonzero(has)
        if axis == 2:
            mask[pp, line, grid_i[pp, line]] = True
        else:
            mask[pp, grid_i[pp, line], line] = True
    empty = ~mask.any(axis=(1, 2))
    if empty.any():
        flat = np.abs(c[:, 1:-1, 1:-1]).reshape(p, -1).argmin(axis=1)
        e = pidx[empty]
        mask[e, flat[e] // g, flat[e] % g] = True
    return mask


def feature_costs(ex0, ey0, ex1, ey1, xs, ys, iu0, iv0, n, patch_radius):
    """Eq. 4 cost M(u, v) = sum over the patch of (Ex0 - Ex1)^2 + (Ey0 - Ey1)^2, int32.

    Evaluated on the extended grid (u, v) in [-N-1, N+1]^2 around the integer start
    (iu0, iv0); coordinates are clamped into the frame. The C kernel evaluates only the
    candidates and the parabola's neighbours; the values are the same.
    """
    r = np.arange(-n - 1, n + 2, dtype=np.int32)
    cost = np.zeros((xs.size, r.size, r.size), np.int64)
    bx = (xs + iu0)[:, None, None] + r[None, None, :]
    by = (ys + iv0)[:, None, None] + r[None, :, None]
    for j in range(-patch_radius, patch_radius + 1):
        for i in range(-patch_radius, patch_radius + 1):
            fx0 = _gather(ex0, ys + j, xs + i)[:, None, None]
            fy0 = _gather(ey0, ys + j, xs + i)[:, None, None]
            dx = fx0 - _gather(ex1, by + j, bx + i)
            dy = fy0 - _gather(ey1, by + j, bx + i)
            cost += dx * dx + dy * dy
    return cost


def parabola_q8(cm: np.ndarray, c0: np.ndarray, cp: np.ndarray) -> np.ndarray:
    """Eq. 5 in Q8: vertex of the parabola through (-1, cm), (0, c0), (1, cp).

    offset = (cm - cp) / (2 (cm - 2 c0 + cp)), rounded, clamped to +-1/2 px; 0 if the
    parabola does not open upwards, or if c0 == 0: a cost >= 0 that is 0 is an exact
    match, and the parabola's vertex would sit below it.
    """
    den = cm - 2 * c0 + cp
    ok = (den > 0) & (c0 != 0)
    off = div_round(128 * (cm - cp), np.where(ok, den, 1))
    return np.where(ok, np.clip(off, -128, 128), 0)


def refine(s0, s1, ex0, ey0, xs, ys, du, dv, radius, iters):
    """Fixed-point inverse-compositional Lucas-Kanade on a (2r+1)^2 window.

    Template T = S0, gradients gx, gy = Ex0, Ey0 (2 x grey/px) at the window pixels; the
    structure tensor A = sum [gx^2 gx*gy; gx*gy gy^2] is fixed. Each step samples S1 at
    the current displacement with bilinear weights in Q8 (fx, fy = fraction in 1/256 px),
    residual e = S1(p + d) - T(p) in Q4 grey (1/16), b = sum g*e, and
    delta_q8 = -32 adj(A) b / det(A) (the 32 collects the scales: 256 / (2 * 2 * 16) * 4),
    clamped to +-MAX_STEP_Q8. With det(A) <= 0 nothing moves.
    Returns du, dv (Q8), det, trace, and the sum of e^2 (Q4^2) of the last evaluation.
    """
    offs = [(i, j) for j in range(-radius, radius + 1) for i in range(-radius, radius + 1)]
    p = xs.size
    t, gx, gy = [], [], []
    for i, j in offs:
        t.append(_gather(s0, ys + j, xs + i))
        gx.append(_gather(ex0, ys + j, xs + i))
        gy.append(_gather(ey0, ys + j, xs + i))
    t, gx, gy = (np.stack(a).astype(np.int64) for a in (t, gx, gy))
    a11, a12, a22 = (gx * gx).sum(0), (gx * gy).sum(0), (gy * gy).sum(0)
    det = a11 * a22 - a12 * a12
    ok = det > 0
    safe_det = np.where(ok, det, 1)
    du = du.astype(np.int64).copy()
    dv = dv.astype(np.int64).copy()
    resid = np.zeros(p, np.int64)
    for it in range(max(iters, 1)):
        ix, fx = du >> 8, du & 255
        iy, fy = dv >> 8, dv & 255
        bx = np.zeros(p, np.int64)
        by = np.zeros(p, np.int64)
        resid = np.zeros(p, np.int64)
        for k, (i, j) in enumerate(offs):
            sx, sy = xs + i + ix, ys + j + iy
            top = _gather(s1, sy, sx) * (256 - fx) + _gather(s1, sy, sx + 1) * fx
            bot = _gather(s1, sy + 1, sx) * (256 - fx) + _gather(s1, sy + 1, sx + 1) * fx
            j16 = top * (256 - fy) + bot * fy                 # Q16 grey
            e = ((j16 + 2048) >> 12) - (t[k] << 4)           # Q4 grey
            bx += gx[k] * e
            by += gy[k] * e
            resid += e * e
        if it < iters:
            step_u = -div_round(32 * (a22 * bx - a12 * by), safe_det)
            step_v = -div_round(32 * (a11 * by - a12 * bx), safe_det)
            du += np.where(ok, np.clip(step_u, -MAX_STEP_Q8, MAX_STEP_Q8), 0)
            dv += np.where(ok, np.clip(step_v, -MAX_STEP_Q8, MAX_STEP_Q8), 0)
    return du, dv, det, a11 + a22, resid


def quality_of(det, trace, resid, radius):
    """Corner strength det/(trace+1) (~ the smaller eigenvalue of A, (2 grey/px)^2 summed
    over the window) divided by 1 + the mean squared residual in grey^2."""
    win = (2 * radius + 1) ** 2
    strength = np.where(det > 0, det // (trace + 1), 0)
    return (strength // (1 + resid // (win * 256))).astype(np.int32)


def grid_points(ex: np.ndarray, ey: np.ndarray, cell: int):
    """The strongest |Ex|+|Ey| pixel of each cell (first in raster order), no threshold.
    Returns x, y (int64, cell order) and the grid shape (ny, nx)."""
    h, w = ex.shape
    ny, nx = -(-h // cell), -(-w // cell)
    mag = np.abs(ex.astype(np.int32)) + np.abs(ey.astype(np.int32))
    padded = np.full((ny * cell, nx * cell), -1, np.int32)
    padded[:h, :w] = mag
    blocks = padded.reshape(ny, cell, nx, cell).transpose(0, 2, 1, 3).reshape(ny * nx, -1)
    idx = np.argmax(blocks, axis=1)
    cells = np.arange(ny * nx)
    ys = (cells // nx) * cell + idx // cell
    xs = (cells % nx) * cell + idx % cell
    return xs.astype(np.int64), ys.astype(np.int64), ny, nx


def median3x3(a: np.ndarray) -> np.ndarray:
    """Median of each 3x3 neighbourhood (replicated border): removes outlier vectors."""
    p = np.pad(a, 1, mode="edge")
    h, w = a.shape
    stack = np.stack([p[j : j + h, i : i + w] for j in range(3) for i in range(3)])
    return np.sort(stack, axis=0)[4]


def predict(grid_u, grid_v, cell, xs, ys):
    """Prediction (Q8, at the finer level) for points of the finer level: twice the
    vector of the coarser cell that holds the point."""
    ny, nx = grid_u.shape
    cy = np.minimum((ys >> 1) // cell, ny - 1)
    cx = np.minimum((xs >> 1) // cell, nx - 1)
    return 2 * grid_u[cy, cx], 2 * grid_v[cy, cx]


def track_level(s0, s1, xs, ys, du, dv, p, finest: bool):
    """One level for points xs, ys (this level's px) from predictions du, dv (Q8):
    candidates (eq. 4), best cost, parabola (eq. 5), Gauss-Newton refinement."""
    n = p.search_radius
    g = 2 * n + 1
    npts = xs.size
    ex0, ey0 = gradients(s0)
    ex1, ey1 = gradients(s1)
    iu0, iv0 = (du + 128) >> 8, (dv + 128) >> 8
    et = 2 * (_gather(s1, ys + iv0, xs + iu0) - _gather(s0, ys, xs))
    mask = candidate_mask(ex0[ys, xs], ey0[ys, xs], et, n)
    cost = feature_costs(ex0, ey0, ex1, ey1, xs, ys, iu0, iv0, n, p.patch_radius)
    inner = np.where(mask, cost[:, 1:-1, 1:-1], _NOT_CANDIDATE).reshape(npts, -1)
    best = inner.argmin(axis=1)
    bv, bu = best // g + 1, best % g + 1              # extended-grid indices
    pi = np.arange(npts)
    c0 = cost[pi, bv, bu]
    offu = parabola_q8(cost[pi, bv, bu - 1], c0, cost[pi, bv, bu + 1])
    offv = parabola_q8(cost[pi, bv - 1, bu], c0, cost[pi, bv + 1, bu])
    cand = mask.sum(axis=(1, 2)).astype(np.int32)
    padded = np.zeros((npts, g + 2, g + 2), bool)
    padded[:, 1:-1, 1:-1] = mask
    evals = cand.copy()
    for dvv, duu in ((0, -1), (0, 1), (-1, 0), (1, 0)):
        evals += ~padded[pi, bv + dvv, bu + duu]
    du = (iu0 + bu - 1 - n) * 256 + offu
    dv = (iv0 + bv - 1 - n) * 256 + offv
    iters = p.refine_iters if finest else min(p.refine_iters, p.coarse_refine_iters)
    du, dv, det, trace, resid = refine(s0, s1, ex0, ey0, xs, ys, du, dv, p.refine_radius, iters)
    return du, dv, cand, evals, quality_of(det, trace, resid, p.refine_radius)


def grid_cell_size_px(h: int, w: int, max_points: int, grid_cell_px: int) -> int:
    """Cell of the coarse grids (their own px). Auto (0): about max_points / 4 cells at
    level 1, so the coarse work stays a fixed share of the frame's cost at any size."""
    if grid_cell_px > 0:
        return grid_cell_px
    return max(4, math.isqrt(((h >> 1) * (w >> 1)) // max(1, max_points // 4)))


def track(prev: np.ndarray, curr: np.ndarray, xs: np.ndarray, ys: np.ndarray, p) -> dict:
    """Coarse-to-fine. Each coarse level tracks one pixel per grid cell (the strongest)
    from the coarser level's prediction, then median-filters the grid of vectors; the
    finest level tracks the requested points from that prediction."""
    if xs.size == 0:
        e = np.zeros(0, np.int32)
        return {"u_q8": e, "v_q8": e, "quality": e, "candidates": e, "evaluations": e}
    h, w = prev.shape
    nl = levels_used(h, w, p.levels)
    s0s, s1s = pyramid(prev, nl), pyramid(curr, nl)
    xs = xs.astype(np.int64)
    ys = ys.astype(np.int64)
    cell = grid_cell_size_px(h, w, p.max_points, p.grid_cell_px)
    grid = None
    for k in reversed(range(1, nl)):
        ex, ey = gradients(s0s[k])
        gx, gy, ny, nx = grid_points(ex, ey, cell)
        if grid is None:
            du = dv = np.zeros(gx.size, np.int64)
        else:
            du, dv = predict(grid[0], grid[1], cell, gx, gy)
        du, dv, _, _, _ = track_level(s0s[k], s1s[k], gx, gy, du, dv, p, finest=False)
        grid = (median3x3(du.reshape(ny, nx)), median3x3(dv.reshape(ny, nx)))
    if grid is None:
        du = dv = np.zeros(xs.size, np.int64)
    else:
        du, dv = predict(grid[0], grid[1], cell, xs, ys)
    du, dv, cand, evals, quality = track_level(s0s[0], s1s[0], xs, ys, du, dv, p, finest=True)
    return {
        "u_q8": du.astype(np.int32),
        "v_q8": dv.astype(np.int32),
        "quality": quality,
        "candidates": cand,
        "evaluations": evals,
    }


def compute(prev: np.ndarray, curr: np.ndarray, points, p) -> dict:
    """The whole core: points (given or selected), then tracking. Arrays of int32."""
    if points is None:
        ex, ey = gradients(smooth_u8(prev))
        margin = selection_margin_px(p.patch_radius, p.refine_radius)
        xs, ys = select_points(ex, ey, p.min_gradient, p.max_points, p.cell_px, margin)
    else:
        xs, ys = points[:, 0].astype(np.int32), points[:, 1].astype(np.int32)
    out = track(prev, curr, xs, ys, p)
    out["x"], out["y"] = xs, ys
    return out
