"""Procedural, tileable, multi-scale grey textures of real surfaces, and their mip atlas.

Every texture is SIZE x SIZE texels and periodic (so it tiles without seams) at its own
scale in texels per metre. They are built from band-limited spectral noise (periodic by
construction), drawn shapes (bricks, tiles, stones, posters) and their shading, with a fixed
seed per material: the same surface looks the same in every run and every scenario.

The atlas holds every level of every texture in one uint8 image with a wrapped border, so
the renderer samples any texel of any level with one cv2.remap call.
"""
from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass

import numpy as np

SIZE = 1024                 # texels per tile side at level 0
PAD = 2                     # wrapped border for bilinear sampling at the tile edges
MIN_LEVEL_SIZE = 4

# material -> texels per metre. Indoor surfaces tile every 4 m, terrain every 1 m (fine
# grain for the downward ground camera, ~1 mm per pixel at 0.25 m height).
PPM = {
    "carpet": 256.0, "tiles": 256.0, "wood": 256.0, "paint": 256.0, "posters": 256.0, "brick": 256.0,
    "ceiling": 256.0, "cardboard": 256.0, "metal": 256.0, "cloth": 256.0, "asphalt": 256.0,
    "concrete": 256.0, "grass": 256.0, "sand": 1024.0, "gravel": 1024.0, "mixed": 1024.0,
    "sky": 160.0,  # texels per radian of view direction
}


def _rng(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode()))


def noise(rng: np.random.Generator, min_px: float, max_px: float, beta: float = 1.0,
          stretch: tuple[float, float] = (1.0, 1.0), size: int = SIZE) -> np.ndarray:
    """Periodic noise with wavelengths between min_px and max_px texels and a 1/f^beta
    spectrum, unit standard deviation. stretch (sx, sy) > 1 elongates features along that axis
    (the band applies to sx * fx, so only low x frequencies pass)."""
    fy = np.fft.fftfreq(size)[:, None] * stretch[1]
    fx = np.fft.rfftfreq(size)[None, :] * stretch[0]
    f = np.sqrt(fx * fx + fy * fy)
    lo, hi = 1.0 / max_px, 1.0 / min_px
    # smooth band edges (no ringing): a raised-cosine roll-off over half an octave each side
    band = np.clip((np.log2(np.maximum(f, 1e-9)) - np.log2(lo)) / 0.5 + 1, 0, 1) * \
        np.clip((np.log2(hi) - np.log2(np.maximum(f, 1e-9))) / 0.5 + 1, 0, 1)
    amp = band * np.power(np.maximum(f, 1e-9), -beta)
    amp[0, 0] = 0.0
    spec = (rng.standard_normal(amp.shape) + 1j * rng.standard_normal(amp.shape)) * amp
    out = np.fft.irfft2(spec, s=(size, size)).astype(np.float32)
    std = float(out.std())
    return out / std if std > 0 else out


def _wrap_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    import cv2
    k = int(sigma * 3) * 2 + 1
    pad = k
    big = np.pad(img, pad, mode="wrap")
    return cv2.GaussianBlur(big, (k, k), sigma)[pad:-pad, pad:-pad]


def _baseboard(tex: np.ndarray, rng, ppm: float, height_m: float = 0.08, level: float = 70.0) -> None:
    rows = int(height_m * ppm)
    tex[:rows] = level + 4 * noise(rng, 2, 40)[:rows] + np.linspace(-6, 6, rows)[:, None]
    tex[rows:rows + 2] = level - 25


# ---------------------------------------------------------------- materials

def carpet(rng):
    t = 105 + 20 * noise(rng, 1.5, 6) + 10 * noise(rng, 60, 600) + 6 * noise(rng, 8, 40)
    fibres = rng.standard_normal((SIZE, SIZE)).astype(np.float32)
    return t + np.where(fibres > 1.8, 14.0, 0.0) - np.where(fibres < -2.2, 12.0, 0.0)


def tiles(rng, tile_px: int = 128, grout_px: int = 3):
    n = SIZE // tile_px
    per_tile = rng.normal(0, 9, (n, n)).astype(np.float32)
    t = 190 + np.kron(per_tile, np.ones((tile_px, tile_px), np.float32))
    t += 9 * noise(rng, 6, 120, beta=1.3, stretch=(2.5, 1.0)) + 3 * noise(rng, 1.5, 4)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    grout = ((xx % tile_px) < grout_px) | ((yy % tile_px) < grout_px)
    t[grout] = 95 + 6 * noise(rng, 1.5, 6)[grout]
    return t


def wood(rng, plank_px: int = 32):
    t = 125 + 14 * noise(rng, 3, 400, stretch=(25.0, 1.0))     # grain: long along x
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    warp = 20 * noise(rng, 40, 400)
    t += 8 * np.sin((yy + warp) * 2 * np.pi / 9.0)
    planks = yy // plank_px
    t += rng.normal(0, 12, SIZE // plank_px + 1).astype(np.float32)[planks]
    t[(yy % plank_px) < 2] = 70
    for row in range(SIZE // plank_px):        # plank ends at random places along each row
        for x in rng.integers(0, SIZE, 2):
            t[row * plank_px:(row + 1) * plank_px, x:x + 2] = 70
    return t + 3 * noise(rng, 1.5, 4)


def paint(rng, ppm=256.0):
    # a bare painted wall: almost uniform, roller marks and uneven light only
    t = 198 + 1.6 * noise(rng, 1.5, 6) + 3.5 * noise(rng, 150, 1000) + 1.2 * noise(rng, 20, 80, stretch=(1, 5))
    _baseboard(t, rng, ppm)
    return t


def posters(rng, ppm=256.0):
    import cv2
    t = paint(rng, ppm)
    x = int(rng.integers(0, 100))
    while x < SIZE - 120:
        w = int(rng.integers(90, 200))
        h = int(rng.integers(110, 230))
        y0 = int(rng.integers(int(0.95 * ppm), int(1.3 * ppm)))
        poster = 160 + 45 * noise(rng, 6, 80, size=256)[:h, :w] * rng.choice([0.6, 1.0])
        for _ in range(int(rng.integers(2, 6))):     # blocks and discs of print
            cx, cy, r = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(8, 40))
            cv2.circle(poster, (cx, cy), r, float(rng.uniform(30, 230)), -1)
            cv2.rectangle(poster, (int(rng.integers(0, w)), int(rng.integers(0, h))),
                          (int(rng.integers(0, w)), int(rng.integers(0, h))), float(rng.uniform(20, 240)), -1)
        for line in range(int(rng.integers(3, 9))):  # lines of "text"
            yl = 10 + line * 12
            if yl > h - 12:
                break
            xl = 8
            while xl < w - 14:
                wl = int(rng.integers(4, 14))
                poster[yl:yl + 6, xl:xl + wl] = 35
                xl += wl + 4
        poster[:3], poster[-3:], poster[:, :3], poster[:, -3:] = 60, 60, 60, 60
        t[y0:y0 + h, x:x + w] = poster
        x += w + int(rng.integers(60, 300))
    return t


def brick(rng, pitch_x: int = 64, pitch_y: int = 16, mortar: int = 3):
    rows = SIZE // pitch_y
    cols = SIZE // pitch_x
    per = rng.normal(0, 16, (rows, cols + 1)).astype(np.float32)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    row = yy // pitch_y
    xs = (xx + (row % 2) * (pitch_x // 2)) % SIZE
    col = xs // pitch_x
    t = 112 + per[row, col] + 10 * noise(rng, 1.5, 12) + 6 * noise(rng, 30, 300)
    joint = ((yy % pitch_y) < mortar) | ((xs % pitch_x) < mortar)
    rough = noise(rng, 1.5, 5)
    joint |= (((yy % pitch_y) < mortar + 1) | ((xs % pitch_x) < mortar + 1)) & (rough > 0.8)
    t[joint] = 172 + 6 * rough[joint]
    return t


def ceiling(rng, tile_px: int = 153):
    t = 214 + 3 * noise(rng, 1.5, 5) + 3 * noise(rng, 80, 800)
    pin = rng.random((SIZE, SIZE)) < 0.02
    t[pin] -= 25
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    grid = SIZE // 6        # 6 panels per 4 m tile: 0.67 m ceiling panels
    t[((xx % grid) < 4) | ((yy % grid) < 4)] = 160
    return t


def cardboard(rng):
    import cv2
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    t = 150 + 8 * noise(rng, 2, 30) + 6 * noise(rng, 60, 500) + 2.5 * np.sin(xx * 2 * np.pi / 6)
    t[(yy % 256) < 30] = 185 + 2 * noise(rng, 2, 8)[(yy % 256) < 30]      # tape band
    marks = np.zeros((SIZE, SIZE), np.uint8)
    for _ in range(14):                                                     # printed marks
        x, y = int(rng.integers(0, SIZE - 80)), int(rng.integers(40, SIZE - 60))
        cv2.rectangle(marks, (x, y), (x + int(rng.integers(20, 80)), y + int(rng.integers(10, 50))), 255, 2)
        cv2.putText(marks, "THIS SIDE UP"[: int(rng.integers(4, 12))], (x, y - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, 255, 2)
    return np.where(marks > 0, 65.0, t)


def metal(rng):
    yy = np.mgrid[0:SIZE, 0:SIZE][0]
    t = 140 + 9 * noise(rng, 2, 300, stretch=(1.0, 30.0)) + 5 * noise(rng, 100, 800)
    t[(yy % 128) < 5] = 95                  # ribs of a bin / bands of a pole
    scratches = noise(rng, 1.5, 3, stretch=(1.0, 20.0)) > 2.2
    t[scratches] += 35
    return t


def cloth(rng):
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    t = 95 + 4 * np.sin(xx * 2 * np.pi / 4) * np.sin(yy * 2 * np.pi / 4)
    t += 22 * noise(rng, 12, 200, stretch=(1.0, 6.0))      # folds, vertical
    t += 6 * noise(rng, 1.5, 6)
    band = (yy % 512) // 64                                # stripes / jacket and trousers
    t += np.where(band % 3 == 0, 35, 0) + np.where(yy % 1024 < 400, -25, 0)
    return t


def asphalt(rng):
    t = 92 + 16 * noise(rng, 1.5, 4) + 9 * noise(rng, 100, 1000) + 6 * noise(rng, 8, 40)
    stones = rng.standard_normal((SIZE, SIZE)).astype(np.float32)
    t += np.where(stones > 2.3, 55, 0) + np.where(stones < -2.6, -35, 0)
    return _wrap_blur(t, 0.7)


def concrete(rng, slab_px: int = 256):
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    per = rng.normal(0, 7, (SIZE // slab_px, SIZE // slab_px)).astype(np.float32)
    t = 160 + np.kron(per, np.ones((slab_px, slab_px), np.float32))
    t += 10 * noise(rng, 1.5, 20) + 8 * noise(rng, 60, 600)
    t[((xx % slab_px) < 3) | ((yy % slab_px) < 3)] = 95
    return t


def grass(rng):
    t = 88 + 26 * noise(rng, 1.5, 10) + 12 * noise(rng, 50, 600)
    return t


def sand(rng):
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    warp = 25 * noise(rng, 60, 600)
    t = 172 + 17 * noise(rng, 1.2, 4) + 8 * noise(rng, 100, 1000)
    t += 5 * np.sin((xx + 0.3 * yy + warp) * 2 * np.pi / 64.0)    # ripples ~6 cm
    return t


def _stones(rng, count: int, r_px: tuple[float, float], canvas: np.ndarray, height: np.ndarray) -> None:
    import cv2
    for _ in range(count):
        x, y = float(rng.uniform(0, SIZE)), float(rng.uniform(0, SIZE))
        a, b = float(rng.uniform(*r_px)), float(rng.uniform(*r_px))
        ang = float(rng.uniform(0, 180))
        level = float(rng.uniform(70, 210))
        for ox in (-SIZE, 0, SIZE):               # wrapped copies: the tile stays seamless
            for oy in (-SIZE, 0, SIZE):
                cx, cy = x + ox, y + oy
                if -a - b < cx < SIZE + a + b and -a - b < cy < SIZE + a + b:
                    c = (int(round(cx)), int(round(cy)))
                    ax = (int(round(a)), int(round(b)))
                    cv2.ellipse(canvas, c, ax, ang, 0, 360, level, -1)
                    cv2.ellipse(height, c, ax, ang, 0, 360, 1.0, -1)


def gravel(rng, count: int = 7000, r_px=(4.0, 12.0), base=None):
    canvas = np.full((SIZE, SIZE), 55.0, np.float32) if base is None else base.copy()
    height = np.zeros((SIZE, SIZE), np.float32)
    _stones(rng, count, r_px, canvas, height)
    h = _wrap_blur(height, 3.0)
    shade = 1.0 + 1.2 * (np.roll(h, 1, axis=1) - np.roll(h, -1, axis=1) + np.roll(h, 1, axis=0) - np.roll(h, -1, axis=0))
    return canvas * shade + 8 * noise(rng, 1.5, 4)


def mixed(rng):
    s = sand(rng)
    mask = noise(rng, 200, 1000) > 0.3
    g = gravel(rng, count=3500, base=s)
    return np.where(mask, g, s)


def sky(rng):
    return 215 + 18 * noise(rng, 20, 900) + 2 * noise(rng, 1.5, 6)


MAKERS = {"carpet": carpet, "tiles": tiles, "wood": wood, "paint": paint, "posters": posters, "brick": brick,
          "ceiling": ceiling, "cardboard": cardboard, "metal": metal, "cloth": cloth, "asphalt": asphalt,
          "concrete": concrete, "grass": grass, "sand": sand, "gravel": gravel, "mixed": mixed, "sky": sky}


# Bump when a maker changes: the disk cache is keyed by it.
VERSION = 1


def _cache_dir():
    import os
    from pathlib import Path
    if os.environ.get("ROBOTAPP_SIM_TEXTURE_CACHE", "1") == "0":
        return None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "robotapp" / f"sim-textures-v{VERSION}"


@functools.lru_cache(maxsize=None)
def texture(name: str) -> np.ndarray:
    """Level 0 of one material, uint8 SIZE x SIZE. Deterministic; cached in memory and on disk
    (lossless PNG) because generating one takes a few hundred ms."""
    import cv2
    cache = _cache_dir()
    path = cache / f"{name}.png" if cache else None
    if path is not None and path.exists():
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is not None and img.shape == (SIZE, SIZE):
            return img
    img = np.clip(MAKERS[name](_rng(name)), 0, 255).astype(np.uint8)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.parent / f".{name}.{id(img)}.tmp.png"
            cv2.imwrite(str(tmp), img)
            tmp.replace(path)      # atomic: a concurrent run never reads half a file
        except OSError:
            pass                   # a read-only home only costs the regeneration
    return img


def pyramid(tex: np.ndarray) -> list[np.ndarray]:
    import cv2
    levels = [tex]
    while levels[-1].shape[0] > MIN_LEVEL_SIZE:
        prev = levels[-1]
        # a 2x2 box average never crosses the tile edge: every level stays periodic
        levels.append(cv2.resize(prev, (prev.shape[1] // 2, prev.shape[0] // 2), interpolation=cv2.INTER_AREA))
    return levels


@dataclass
class Atlas:
    image: np.ndarray           # uint8, every level of every texture
    names: list[str]
    index: dict[str, int]
    ppm: np.ndarray             # (n,) texels per metre of each texture
    origin_x: np.ndarray        # (n * levels,) atlas x of texel (0, 0) of texture i level l
    origin_y: np.ndarray
    levels: int


@functools.lru_cache(maxsize=8)
def build_atlas(names: tuple[str, ...]) -> Atlas:
    names = list(names)
    pyrs = [pyramid(texture(n)) for n in names]
    levels = len(pyrs[0])
    col_w = SIZE + 2 * PAD
    height = sum(p.shape[0] + 2 * PAD for p in pyrs[0])
    image = np.zeros((height, col_w * len(names)), np.uint8)
    ox = np.zeros(len(names) * levels, np.float32)
    oy = np.zeros(len(names) * levels, np.float32)
    for i, pyr in enumerate(pyrs):
        y = 0
        for lvl, img in enumerate(pyr):
            padded = np.pad(img, PAD, mode="wrap")
            x = i * col_w
            image[y:y + padded.shape[0], x:x + padded.shape[1]] = padded
            ox[i * levels + lvl] = x + PAD
            oy[i * levels + lvl] = y + PAD
            y += padded.shape[0]
    return Atlas(image, names, {n: i for i, n in enumerate(names)}, np.array([PPM[n] for n in names], np.float32),
                 ox, oy, levels)
