"""Synthetic ground for the ground-speed bench and tests: textures and two renderers.

Textures (seed 003's four floors), periodic so that they tile without seams, built from
physical scales in metres so one generator serves a camera 250 mm above the ground and a
forward camera looking 0.5-2.5 m ahead:
  fine_sand    grains below a pixel: weak pixel-scale grain on low-contrast fractal shading
  coarse_sand  grains of about 1.5 mm, speckled with dark and bright grains, fractal shading
  gravel       packed stones of 5-20 mm (periodic Voronoi cells), each shaded as a dome by one
               light, dark gaps between them, a fine grain on every stone
  mixed        coarse sand with round stones scattered over about a third of it

Renderers:
  DownwardRenderer  a camera looking straight down. A frame is the texture shifted by an
                    exact sub-pixel amount (Fourier shift theorem on the periodic,
                    band-limited texture), with the optics' Gaussian blur and the motion blur
                    of the exposure applied in the same spectrum, then sensor noise (shot +
                    read) and 8-bit quantisation.
  ForwardRenderer   the pitched forward camera: every pixel's ray is cut with the floor
                    (the ground-plane homography), the texture sampled there with a mip-map
                    chosen from the pixel's footprint (so distant floor does not alias), the
                    sky above the horizon fixed (it is at infinity); then blur and noise.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from hal.settings import CameraSettings
from robotapp.perception.ground_speed import FloorGeometry

KINDS = ("fine_sand", "coarse_sand", "gravel", "mixed")


# ------------------------------------------------------------------ texture pieces

def _freqs(n: int):
    f = np.fft.fftfreq(n)
    return np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)


def fractal_noise(n: int, rng, beta: float = 2.0, min_period_px: float = 2.0,
                  max_period_px: float | None = None) -> np.ndarray:
    """Periodic noise with power ~ 1/f^beta between two periods, unit variance."""
    fr = _freqs(n)
    lo = 1.0 / (max_period_px or n)
    hi = 1.0 / min_period_px
    amp = np.where((fr >= lo) & (fr <= hi), np.maximum(fr, 1e-9) ** (-beta / 2), 0.0)
    spec = amp * np.exp(2j * np.pi * rng.random((n, n)))
    out = np.real(np.fft.ifft2(spec))
    return (out - out.mean()) / max(out.std(), 1e-12)


def periodic_blur(img: np.ndarray, sigma_px: float) -> np.ndarray:
    if sigma_px <= 0:
        return img
    n0, n1 = img.shape
    f0 = np.fft.fftfreq(n0)[:, None]
    f1 = np.fft.fftfreq(n1)[None, :]
    g = np.exp(-2 * (np.pi * sigma_px) ** 2 * (f0 ** 2 + f1 ** 2))
    return np.real(np.fft.ifft2(np.fft.fft2(img) * g))


def grain(n: int, rng, grain_px: float) -> np.ndarray:
    """White noise smoothed to a grain size, unit variance, periodic."""
    g = periodic_blur(rng.standard_normal((n, n)), max(grain_px / 2.5, 0.0))
    return (g - g.mean()) / max(g.std(), 1e-12)


def _periodic_nearest(n: int, centres: np.ndarray, k: int = 2):
    from scipy.spatial import cKDTree
    tiles = np.concatenate([centres + (dx * n, dy * n) for dx in (-1, 0, 1) for dy in (-1, 0, 1)])
    ids = np.tile(np.arange(len(centres)), 9)
    tree = cKDTree(tiles)
    ys, xs = np.mgrid[0:n, 0:n]
    q = np.column_stack((xs.ravel() + 0.5, ys.ravel() + 0.5))
    d, i = tree.query(q, k=k)
    return d.reshape(n, n, k), ids[i].reshape(n, n, k), tiles[i].reshape(n, n, k, 2)


def _shade(height: np.ndarray, strength: float) -> np.ndarray:
    # Lambert shading of a height field lit from the upper left, 1 on a flat surface.
    gy, gx = np.gradient(height)
    light = np.array([-0.5, -0.5, 0.707])
    nz = 1.0 / np.sqrt(1 + gx ** 2 + gy ** 2)
    lam = (-gx * light[0] - gy * light[1] + light[2]) * nz / light[2]
    return 1.0 + strength * (lam - 1.0)


def stones(n: int, rng, m_per_px: float, radius_m: tuple[float, float], packed: bool,
           coverage: float = 1.0):
    """(albedo, mask, height) of stones; packed stones tile the plane (Voronoi), loose ones
    are discs of random radius covering about `coverage` of it."""
    r_lo, r_hi = radius_m[0] / m_per_px, radius_m[1] / m_per_px
    r_mean = (r_lo + r_hi) / 2
    count = int(coverage * n * n / (math.pi * r_mean ** 2) * (1.0 if packed else 1.3)) + 1
    centres = rng.random((count, 2)) * n
    radii = rng.uniform(r_lo, r_hi, count)
    albedo_i = rng.normal(0.0, 1.0, count)
    d, ids, _ = _periodic_nearest(n, centres, k=2)
    if packed:
        edge = (d[..., 1] - d[..., 0]) / 2          # distance to the cell boundary
        r = radii[ids[..., 0]]
        height = r * 0.6 * (1 - np.exp(-edge / (0.35 * r)))
        mask = np.clip(edge / 0.8, 0, 1)            # dark gap about a pixel wide
    else:
        r = radii[ids[..., 0]]
        rho = d[..., 0] / r
        height = r * 0.7 * np.sqrt(np.clip(1 - rho ** 2, 0, None))
        mask = np.clip((1 - rho) * r / 0.8, 0, 1)
    return albedo_i[ids[..., 0]], mask, height


def ground_texture(kind: str, size_px: int, m_per_px: float, seed: int = 0) -> np.ndarray:
    """A periodic float32 grey-level texture (about 0..255) of one floor, m_per_px per texel."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    rng = np.random.default_rng(seed)
    n = size_px
    shading_period = max(4.0, 0.30 / m_per_px)       # ripples and lighting, ~0.3 m and up
    fract = fractal_noise(n, rng, beta=2.2, min_period_px=min(4.0 * 0.005 / m_per_px, n / 2),
                          max_period_px=min(n, 4 * shading_period))
    if kind == "fine_sand":
        img = 150 + 9 * fract + 5 * grain(n, rng, max(0.3e-3 / m_per_px, 0.5))
    elif kind == "coarse_sand":
        g = grain(n, rng, max(1.5e-3 / m_per_px, 0.7))
        speck = (rng.random((n, n)) < 0.02) * rng.normal(0, 45, (n, n))
        speck = periodic_blur(speck, max(0.8e-3 / m_per_px, 0.4))
        img = 135 + 10 * fract + 14 * g + speck
    elif kind == "gravel":
        alb, mask, height = stones(n, rng, m_per_px, (5e-3, 20e-3), packed=True)
        shade = _shade(height, 0.6)
        surface = 125 + 22 * alb + 6 * grain(n, rng, max(0.6e-3 / m_per_px, 0.5))
        img = (40 + (surface - 40) * mask) * shade + 6 * fract
    else:  # mixed
        g = grain(n, rng, max(1.5e-3 / m_per_px, 0.7))
        sand = 135 + 8 * fract + 13 * g
        alb, mask, height = stones(n, rng, m_per_px, (4e-3, 14e-3), packed=False, coverage=0.35)
        shade = _shade(height, 0.6)
        stone = (110 + 25 * alb + 6 * grain(n, rng, max(0.6e-3 / m_per_px, 0.5))) * shade
        shadow = 1 - 0.25 * np.clip(periodic_blur(mask, 1.5 * max(1.0, 1e-3 / m_per_px)) - mask, 0, 1)
        img = sand * (1 - mask) * shadow + stone * mask
    return np.clip(img, 5, 250).astype(np.float32)


# ------------------------------------------------------------------ the sensor

class SensorNoise:
    """Shot noise (variance grows with the signal) plus read noise, then 8-bit rounding."""

    def __init__(self, read_dn: float = 1.2, dn_per_electron: float = 1 / 40.0, seed: int = 1):
        self.read_dn = read_dn
        self.k = dn_per_electron
        self.rng = np.random.default_rng(seed)

    def __call__(self, img: np.ndarray) -> np.ndarray:
        sig = np.sqrt(self.read_dn ** 2 + self.k * np.clip(img, 0, None))
        out = img + sig * self.rng.standard_normal(img.shape)
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------ the downward view

class DownwardRenderer:
    """A straight-down camera over a periodic texture sampled at one texel per pixel."""

    def __init__(self, texture: np.ndarray, width: int, height: int, psf_sigma_px: float = 0.6,
                 noise: SensorNoise | None = None):
        n0, n1 = texture.shape
        if n0 < height or n1 < width:
            raise ValueError("the texture must be at least as large as the view")
        self.width, self.height = width, height
        spec = np.fft.rfft2(texture.astype(np.float64))
        self.fy = np.fft.fftfreq(n0)[:, None]
        self.fx = np.fft.rfftfreq(n1)[None, :]
        spec *= np.exp(-2 * (np.pi * psf_sigma_px) ** 2 * (self.fx ** 2 + self.fy ** 2))
        # Drop the Nyquist bins: their sub-pixel shift is not representable in a real image.
        if n0 % 2 == 0:
            spec[n0 // 2, :] = 0
        if n1 % 2 == 0:
            spec[:, -1] = 0
        self.spec = spec
        self.shape = (n0, n1)
        self.noise = noise if noise is not None else SensorNoise()

    def render(self, shift_x_px: float, shift_y_px: float, blur_x_px: float = 0.0,
               blur_y_px: float = 0.0, noisy: bool = True) -> np.ndarray:
        """The view with the ground moved by (shift_x, shift_y) px (image right, down) at
        mid-exposure, smeared over the blur vector by the exposure."""
        phase = np.exp(-2j * np.pi * (self.fx * shift_x_px + self.fy * shift_y_px))
        h = self.spec * phase
        if blur_x_px or blur_y_px:
            h = h * np.sinc(self.fx * blur_x_px + self.fy * blur_y_px)
        img = np.fft.irfft2(h, s=self.shape)[: self.height, : self.width]
        return self.noise(img) if noisy else img


# ------------------------------------------------------------------ the forward view

class ForwardRenderer:
    """A pitched camera over a periodic floor texture of m_per_texel metres per texel."""

    def __init__(self, cam: CameraSettings, texture: np.ndarray, m_per_texel: float,
                 psf_sigma_px: float = 0.6, noise: SensorNoise | None = None, seed: int = 3):
        self.geo = FloorGeometry(cam)
        self.cam = cam
        self.m_per_texel = m_per_texel
        self.psf = psf_sigma_px
        self.noise = noise if noise is not None else SensorNoise()
        h, w = cam.height, cam.width
        ys, xs = np.mgrid[0:h, 0:w]
        pts = np.column_stack((xs.ravel(), ys.ravel())).astype(np.float64)
        g, down = self.geo.to_floor(pts)
        far = ~down | (np.hypot(g[:, 0], g[:, 1]) > 60.0)
        self.floor_xy = np.where(far[:, None], 0.0, g)
        self.sky = far.reshape(h, w)
        mpp = self.geo.metres_per_px(pts)
        lod = np.log2(np.clip(np.where(far, 1.0, mpp) / m_per_texel, 1.0, None))
        self.lod = lod.reshape(h, w)
        self.levels = [texture.astype(np.float32)]
        while len(self.levels) <= int(np.ceil(self.lod[~self.sky].max() if (~self.sky).any() else 0)) \
                and min(self.levels[-1].shape) >= 16:
            t = self.levels[-1]
            p = 8
            padded = np.pad(t, p, mode="wrap")
            self.levels.append(cv2.pyrDown(padded)[p // 2: p // 2 + t.shape[0] // 2,
                                                   p // 2: p // 2 + t.shape[1] // 2].copy())
        rng = np.random.default_rng(seed)
        sky_tex = 170 + 25 * fractal_noise(256, rng, beta=2.5, min_period_px=3)
        self.sky_img = cv2.resize(sky_tex.astype(np.float32), (w, h))

    def render(self, x_m: float, y_m: float, yaw_rad: float = 0.0, noisy: bool = True) -> np.ndarray:
        """The view from the robot at (x, y, yaw) in the floor's world frame."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        gx, gy = self.floor_xy[:, 0], self.floor_xy[:, 1]
        wx = x_m + c * gx - s * gy
        wy = y_m + s * gx + c * gy
        h, w = self.cam.height, self.cam.width
        # Texture axes: u along world x, v along world y.
        u0 = (wx / self.m_per_texel).reshape(h, w)
        v0 = (wy / self.m_per_texel).reshape(h, w)
        out = np.zeros((h, w), np.float64)
        top = len(self.levels) - 1
        lo = np.clip(np.floor(self.lod).astype(int), 0, top)
        frac = np.where(lo >= top, 0.0, self.lod - lo)        # trilinear between lo and lo + 1
        for L in range(top + 1):
            wgt = np.where(lo == L, 1 - frac, 0.0) + np.where(lo + 1 == L, frac, 0.0)
            if not wgt.any():
                continue
            tex = self.levels[L]
            n0, n1 = tex.shape
            sc = 2.0 ** -L
            # pyrDown centres texel j of level L on texel 2^L j of level 0, whose centre is
            # at continuous coordinate 2^L j + 0.5; remap samples at texel centres.
            mu = np.mod((u0 - 0.5) * sc, n1).astype(np.float32)
            mv = np.mod((v0 - 0.5) * sc, n0).astype(np.float32)
            out += wgt * cv2.remap(tex, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        out = np.where(self.sky, self.sky_img, out)
        if self.psf > 0:
            out = cv2.GaussianBlur(out, (0, 0), self.psf)
        return self.noise(out) if noisy else out.astype(np.float32)
