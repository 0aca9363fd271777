"""A small ray-cast world with known answers, for the moving-object tests and benchmark.

A textured floor (z = 0), textured vertical cylinders (people when they move, pillars when
they do not) and an optional textured backdrop ring (tall static structure, seed 004 II.E),
seen by the robot's pinhole camera at its mount (height, pitch, offset), optionally as a
stereo pair. Textures are sums of sinusoids in surface coordinates (metres), each attenuated
by the pixel footprint so distant floor does not alias (analytic anti-aliasing), so the
image flow of a static point is exactly the geometric one. Render returns the grey image, the
camera-z depth and the id of the surface seen at each pixel (0 floor, -1 backdrop or sky,
k >= 1 the k-th cylinder).

World frame: x, y on the floor, z up. The robot pose is (x_m, y_m, yaw_rad).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Cylinder:
    x_m: float
    y_m: float
    radius_m: float = 0.25
    height_m: float = 1.7
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    seed: int = 1

    def xy_at(self, t_s: float) -> tuple[float, float]:
        return self.x_m + self.vx_mps * t_s, self.y_m + self.vy_mps * t_s

    @property
    def moving(self) -> bool:
        return math.hypot(self.vx_mps, self.vy_mps) > 0.0


@dataclass
class SynthCamera:
    width: int = 320
    height: int = 240
    hfov_deg: float = 62.0
    mount_x_m: float = 0.10
    mount_y_m: float = 0.0
    mount_height_m: float = 0.45
    pitch_down_deg: float = 10.0
    baseline_m: float = 0.06

    @property
    def fx(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2

    def settings(self, stereo: bool = False):
        from hal.settings import CameraSettings
        return CameraSettings(width=self.width, height=self.height, hfov_deg=self.hfov_deg,
                              mount_x_m=self.mount_x_m, mount_y_m=self.mount_y_m,
                              mount_height_m=self.mount_height_m, pitch_down_deg=self.pitch_down_deg,
                              stereo=stereo, baseline_m=self.baseline_m)

    def info(self, stereo: bool = False):
        from hal.settings import camera_info
        return camera_info(self.settings(stereo))

    def rotation_robot_from_camera(self) -> np.ndarray:
        p = math.radians(self.pitch_down_deg)
        # columns: camera x (right), y (down), z (optical axis) in robot axes
        return np.array([[0.0, -math.sin(p), math.cos(p)],
                         [-1.0, 0.0, 0.0],
                         [0.0, -math.cos(p), -math.sin(p)]])


class _Texture:
    """Sum of band-limited sinusoids over surface coordinates (s, t) in metres."""

    def __init__(self, seed: int, n: int = 28, min_wavelength_m: float = 0.03,
                 max_wavelength_m: float = 0.8, contrast: float = 45.0):
        rng = np.random.default_rng(seed)
        lam = np.exp(rng.uniform(math.log(min_wavelength_m), math.log(max_wavelength_m), n))
        ang = rng.uniform(0, math.pi, n)
        self.kx = (2 * math.pi / lam) * np.cos(ang)
        self.ky = (2 * math.pi / lam) * np.sin(ang)
        self.phase = rng.uniform(0, 2 * math.pi, n)
        amp = np.sqrt(lam)
        self.amp = amp * contrast * math.sqrt(2.0 / np.sum(amp ** 2))
        self.lam = lam
        self.base = 128.0 + rng.uniform(-20, 20)

    def __call__(self, s: np.ndarray, t: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
        out = np.full(s.shape, self.base)
        for k in range(len(self.lam)):
            # a Gaussian pixel footprint attenuates a sinusoid by exp(-(2 pi sigma / lambda)^2 / 2)
            att = np.exp(-0.5 * (2 * math.pi * 0.5 * footprint_m / self.lam[k]) ** 2)
            out += self.amp[k] * att * np.cos(self.kx[k] * s + self.ky[k] * t + self.phase[k])
        return out


@dataclass
class World:
    cylinders: list[Cylinder] = field(default_factory=list)
    floor_seed: int = 0
    backdrop_radius_m: float = 0.0     # 0: no backdrop (a sky of flat grey)
    backdrop_height_m: float = 6.0
    sky_grey: float = 190.0

    def __post_init__(self):
        self._tex: dict[int, _Texture] = {}

    def texture(self, seed: int) -> _Texture:
        if seed not in self._tex:
            self._tex[seed] = _Texture(seed)
        return self._tex[seed]


def render(world: World, cam: SynthCamera, t_s: float, pose: tuple[float, float, float],
           right: bool = False, noise_grey: float = 1.0,
           rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grey uint8 image, camera-z depth (inf for sky) and surface id of what the camera sees."""
    h, w = cam.height, cam.width
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    dc = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fx, np.ones_like(u)], axis=-1)
    px, py, yaw = pose
    cw, sw = math.cos(yaw), math.sin(yaw)
    r_wr = np.array([[cw, -sw, 0.0], [sw, cw, 0.0], [0.0, 0.0, 1.0]])
    r_wc = r_wr @ cam.rotation_robot_from_camera()
    d = dc @ r_wc.T                                   # ray directions, world axes (camera z = 1)
    origin = np.array([px, py, 0.0]) + r_wr @ np.array([cam.mount_x_m, cam.mount_y_m, cam.mount_height_m])
    if right:
        origin = origin + r_wc @ np.array([cam.baseline_m, 0.0, 0.0])
    dist = np.full((h, w), np.inf)
    sid = np.full((h, w), -1, dtype=np.int32)
    s_tex = np.zeros((h, w))
    t_tex = np.zeros((h, w))
    cosi = np.ones((h, w))
    dn = np.linalg.norm(d, axis=-1)
    # floor
    with np.errstate(divide="ignore", invalid="ignore"):
        sf = np.where(d[..., 2] < 0, -origin[2] / d[..., 2], np.inf)
    hit = np.isfinite(sf) & (sf > 0)
    dist[hit] = sf[hit]
    sid[hit] = 0
    fx_ = origin[0] + sf * d[..., 0]
    fy_ = origin[1] + sf * d[..., 1]
    s_tex[hit], t_tex[hit] = fx_[hit], fy_[hit]
    cosi[hit] = np.abs(d[..., 2][hit]) / dn[hit]
    a = d[..., 0] ** 2 + d[..., 1] ** 2

    def hit_cylinder(cx, cy, r, height, inside: bool):
        ox, oy = origin[0] - cx, origin[1] - cy
        b = 2 * (ox * d[..., 0] + oy * d[..., 1])
        c = ox * ox + oy * oy - r * r
        disc = b * b - 4 * a * c
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (-b + sq) / (2 * a) if inside else (-b - sq) / (2 * a)
        z = origin[2] + s * d[..., 2]
        ok &= (s > 1e-6) & (z >= 0) & (z <= height)
        return np.where(ok, s, np.inf), ox, oy

    surfaces = []
    if world.backdrop_radius_m > 0:
        surfaces.append((-1, 0.0, 0.0, world.backdrop_radius_m, world.backdrop_height_m, True, 99))
    for k, cyl in enumerate(world.cylinders, start=1):
        cx, cy = cyl.xy_at(t_s)
        surfaces.append((k, cx, cy, cyl.radius_m, cyl.height_m, False, cyl.seed))
    tex_seed = {0: world.floor_seed}
    for k, cx, cy, r, height, inside, seed in surfaces:
        s, ox, oy = hit_cylinder(cx, cy, r, height, inside)
        near = s < dist
        if not near.any():
            continue
        key = 10_000 if k == -1 else k
        dist[near] = s[near]
        sid[near] = key
        hx = ox + s * d[..., 0]
        hy = oy + s * d[..., 1]
        s_tex[near] = (r * np.arctan2(hy, hx))[near]
        t_tex[near] = (origin[2] + s * d[..., 2])[near]
        nx, ny = hx / r, hy / r
        cosi[near] = (np.abs(nx * d[..., 0] + ny * d[..., 1]) / dn)[near]
        tex_seed[key] = seed
    img = np.full((h, w), world.sky_grey)
    footprint = dist * dn / cam.fx / np.maximum(cosi, 0.1)
    for key, seed in tex_seed.items():
        m = sid == key
        if m.any():
            img[m] = world.texture(seed)(s_tex[m], t_tex[m], footprint[m])
    if noise_grey > 0:
        rng = rng if rng is not None else np.random.default_rng()
        img = img + rng.normal(0.0, noise_grey, img.shape)
    sid = np.where(sid == 10_000, -1, sid)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), dist, sid


def robot_frame(pose: tuple[float, float, float], xy_world: tuple[float, float]) -> tuple[float, float]:
    """A world point in the robot frame at pose."""
    px, py, yaw = pose
    dx, dy = xy_world[0] - px, xy_world[1] - py
    c, s = math.cos(yaw), math.sin(yaw)
    return c * dx + s * dy, -s * dx + c * dy


# ------------------------------------------------------------------ scoring, as proposed to the sim

def score_frame(tracks, people_xy: list[tuple[float, float]], gate_m: float = 0.8) -> list[int]:
    """Hungarian match of confirmed tracks to people (robot frame); for each person the id of
    its track or -1. Unmatched confirmed tracks are false positives."""
    from scipy.optimize import linear_sum_assignment
    conf = [t for t in tracks if t.confirmed]
    out = [-1] * len(people_xy)
    if not conf or not people_xy:
        return out
    cost = np.array([[math.hypot(t.position_m[0] - px, t.position_m[1] - py) for px, py in people_xy]
                     for t in conf])
    rows, cols = linear_sum_assignment(np.where(cost <= gate_m, cost, 1e6))
    for i, j in zip(rows, cols):
        if cost[i, j] <= gate_m:
            out[j] = conf[i].id
    return out


@dataclass
class Scenario:
    name: str
    world: World
    v_mps: float = 0.8
    omega_rps: float = 0.0
    duration_s: float = 4.0
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)


def scenarios() -> dict[str, Scenario]:
    """Stand-ins for the sim's open-space-person and crossing, with static distractors."""
    return {
        "open-space-person": Scenario("open-space-person", World(cylinders=[
            Cylinder(7.0, 0.6, vx_mps=-1.2, vy_mps=-0.1, seed=11),          # walks toward the robot
            Cylinder(6.0, -2.5, vx_mps=0.2, vy_mps=0.9, seed=12),           # walks across, far
        ], backdrop_radius_m=18.0), v_mps=0.6, duration_s=3.0),
        "crossing": Scenario("crossing", World(cylinders=[
            Cylinder(4.5, 2.5, vy_mps=-1.3, seed=21),                       # crosses left to right
            Cylinder(3.5, -1.3, seed=22, radius_m=0.2, height_m=2.2),       # a static pillar
            Cylinder(6.0, 1.6, seed=23, radius_m=0.3, height_m=1.0),        # a static bin
        ], backdrop_radius_m=15.0), v_mps=0.8, duration_s=4.0),
    }


def evaluate(sc: Scenario, cam: SynthCamera | None = None, params=None, stereo: bool = False,
             v_sigma_mps: float = 0.02, omega_sigma_rps: float = 0.005, seed: int = 0,
             max_range_m: float = 5.0) -> dict:
    """Run the detector over a scenario; moving.precision / recall / frame_recall as proposed."""
    from robotapp.perception.moving import MovingObjectDetector
    cam = cam or SynthCamera()
    rng = np.random.default_rng(seed)
    det = MovingObjectDetector(cam.info(stereo), cam.settings(stereo), params)
    fps = 30.0
    dt = 1.0 / fps
    x, y, yaw = sc.start_pose
    prev, _, _ = render(sc.world, cam, 0.0, (x, y, yaw), rng=rng)
    tp = fp = 0
    seen: set[int] = set()
    eligible: set[int] = set()
    pairs = pairs_hit = 0
    half_fov = math.atan((cam.width / 2) / cam.fx)
    n = int(round(sc.duration_s * fps))
    for k in range(1, n + 1):
        t = k * dt
        yaw += sc.omega_rps * dt
        x += sc.v_mps * dt * math.cos(yaw - sc.omega_rps * dt / 2)
        y += sc.v_mps * dt * math.sin(yaw - sc.omega_rps * dt / 2)
        pose = (x, y, yaw)
        img, _, _ = render(sc.world, cam, t, pose, rng=rng)
        right = render(sc.world, cam, t, pose, right=True, rng=rng)[0] if stereo else None
        ego = (sc.v_mps + rng.normal(0, v_sigma_mps), sc.omega_rps + rng.normal(0, omega_sigma_rps), dt,
               v_sigma_mps, omega_sigma_rps)
        res = det.update(prev, img, ego, right_gray=right)
        prev = img
        people = [(i, robot_frame(pose, c.xy_at(t))) for i, c in enumerate(sc.world.cylinders) if c.moving]
        match = score_frame(res.tracks, [p for _, p in people])
        n_conf = sum(tr.confirmed for tr in res.tracks)
        hits = sum(m >= 0 for m in match)
        tp += hits
        fp += n_conf - hits
        for (i, (px, py)), m in zip(people, match):
            cam_x = px - cam.mount_x_m
            in_view = cam_x > 0 and abs(math.atan2(py, cam_x)) < half_fov
            if in_view and math.hypot(px, py) <= max_range_m:
                eligible.add(i)
                pairs += 1
                pairs_hit += m >= 0
                if m >= 0:
                    seen.add(i)
    return {"moving.precision": tp / max(tp + fp, 1), "moving.recall": len(seen) / max(len(eligible), 1),
            "moving.frame_recall": pairs_hit / max(pairs, 1), "tp": tp, "fp": fp, "people": len(eligible),
            "pairs": pairs}


if __name__ == "__main__":
    import sys
    stereo = "--stereo" in sys.argv
    for name, sc in scenarios().items():
        if len(sys.argv) > 1 and sys.argv[1] not in ("--stereo",) and sys.argv[1] != name:
            continue
        r = evaluate(sc, stereo=stereo)
        print(name, "stereo" if stereo else "mono", " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                                           for k, v in r.items()))
