"""Synthetic image pairs with exact ground-truth flow, for the benchmark and the tests.

The texture is natural-looking and multi-scale: a periodic "dead leaves" image (occluding
discs with a 1/r^3 size law, the classic model of natural-image statistics) plus 1/f
noise, band-limited. Periodic and band-limited means a translation is exact (a Fourier
phase shift); other motions resample a 4x Fourier-interpolated copy (bicubic, cv2).
A motion W maps a point p of frame 0 to W(p) in frame 1: frame1(W(p)) = frame0(p), so
the true flow at p is W(p) - p.
"""
from __future__ import annotations

import numpy as np


def texture(h: int, w: int, seed: int = 0, contrast: float = 45.0) -> np.ndarray:
    """Periodic band-limited float64 texture of mean 128 and std `contrast` grey levels."""
    rng = np.random.default_rng(seed)
    k = 2  # drawn at 2x, then low-passed: edges are sharp but not aliased
    hh, ww = h * k, w * k
    img = np.full((hh, ww), rng.uniform(0, 1))
    r_min, r_max = 1.5, max(hh, ww) / 6.0
    n_discs = int(6 * hh * ww / (np.pi * r_min * r_max))
    # radius law p(r) ~ r^-3 on [r_min, r_max], by inverse transform sampling
    u = rng.uniform(size=n_discs)
    radii = 1.0 / np.sqrt(u / r_max**2 + (1 - u) / r_min**2)
    for r in radii:
        cy, cx = rng.uniform(0, hh), rng.uniform(0, ww)
        ri = int(np.ceil(r))
        ys = np.arange(int(cy) - ri, int(cy) + ri + 1)
        xs = np.arange(int(cx) - ri, int(cx) + ri + 1)
        inside = (ys[:, None] - cy) ** 2 + (xs[None, :] - cx) ** 2 <= r * r
        block = img[np.ix_(ys % hh, xs % ww)]
        block[inside] = rng.uniform(0, 1)
        img[np.ix_(ys % hh, xs % ww)] = block
    fy = np.fft.fftfreq(hh)[:, None]
    fx = np.fft.fftfreq(ww)[None, :]
    f = np.hypot(fx, fy)
    spec = np.fft.fft2(img - img.mean())
    # 1/f noise adds shading inside the leaves; amplitude matched to the leaves' spectrum
    noise = np.fft.fft2(rng.standard_normal((hh, ww))) / np.maximum(f, 1.0 / max(hh, ww))
    noise *= np.sqrt((np.abs(spec) ** 2).sum() / (np.abs(noise) ** 2).sum()) * 0.5
    spec = (spec + noise) * np.exp(-((f * k / 0.5) ** 2) * 2.0)  # Gaussian low-pass
    small = np.zeros((h, w), complex)  # keep the band that fits the output grid
    hy, hx = h // 2, w // 2
    for sy in (slice(0, h - hy), slice(-hy, None) if hy else slice(0, 0)):
        for sx in (slice(0, w - hx), slice(-hx, None) if hx else slice(0, 0)):
            small[sy, sx] = spec[sy, sx]
    base = np.real(np.fft.ifft2(small)) / (k * k)
    base = (base - base.mean()) / (base.std() + 1e-12) * contrast + 128.0
    return base


def translate(base: np.ndarray, tx: float, ty: float) -> np.ndarray:
    """Exact translation of a periodic band-limited image: out(p + t) = base(p)."""
    h, w = base.shape
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    phase = np.exp(-2j * np.pi * (fx * tx + fy * ty))
    return np.real(np.fft.ifft2(np.fft.fft2(base) * phase))


def to_u8(img: np.ndarray, noise_grey: float, rng: np.random.Generator) -> np.ndarray:
    """Add Gaussian sensor noise, round and clip to uint8."""
    noisy = img + rng.normal(0.0, noise_grey, img.shape) if noise_grey > 0 else img
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def warp(base: np.ndarray, inverse_map) -> np.ndarray:
    """Frame 1 of a general motion: out(q) = base(W^-1(q)), by bicubic sampling of a 4x
    Fourier-interpolated copy (periodic). inverse_map(qx, qy) -> (px, py), float arrays."""
    import cv2  # only the benchmark's non-translational motions need it

    h, w = base.shape
    k = 4
    spec = np.fft.fftshift(np.fft.fft2(base))
    big = np.zeros((h * k, w * k), complex)
    oy, ox = (h * k - h) // 2, (w * k - w) // 2
    big[oy : oy + h, ox : ox + w] = spec
    up = np.real(np.fft.ifft2(np.fft.ifftshift(big))) * k * k
    qy, qx = np.mgrid[0:h, 0:w].astype(np.float64)
    px, py = inverse_map(qx, qy)
    mx = np.mod(px * k, w * k).astype(np.float32)
    my = np.mod(py * k, h * k).astype(np.float32)
    return cv2.remap(up.astype(np.float32), mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_WRAP)
