"""Bench of the ground-speed estimator on synthetic floors with known motion.

    python -m robotapp.perception.bench_ground_speed [--role ground|forward|slip|all] [--quick]

ground:  seed 003's grid (12 speeds, 2.5-50 mm/s) over fine sand, coarse sand, gravel and
         mixed ground, a camera 250 mm above the floor looking straight down, 30 fps,
         320x240 at 62 deg (the robot's camera), rendered by exact sub-pixel Fourier shifts
         with optics blur, motion blur (half-frame exposure), shot and read noise.
forward: the board's forward camera (0.45 m high, pitched 10 deg down) at 0.3-1.2 m/s over
         the same floors, through the ground-plane homography.
slip:    the encoder reads 20% above the true ground speed from t = 1.5 s; reports how long
         the estimator's slip flag takes (in samples and seconds).

Figures: per-sample mean absolute relative error of the filtered speed after a 1 s warm-up
(the acceptance figure), and seed 003's figure, the error of the steady-state mean.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from hal.settings import CameraSettings
from robotapp.perception.ground_speed import GroundSpeedConfig, GroundSpeedEstimator
from robotapp.perception.ground_speed_sim import (KINDS, DownwardRenderer, ForwardRenderer,
                                                  SensorNoise, ground_texture)
from hal.interfaces import Frame

SEED_SPEEDS_MPS = tuple(np.round(np.linspace(2.5e-3, 50e-3, 12), 6))
FORWARD_SPEEDS_MPS = (0.3, 0.45, 0.6, 0.75, 0.9, 1.05, 1.2)

GROUND_CAM = CameraSettings(width=320, height=240, fps=30.0, hfov_deg=62.0, mount_height_m=0.25,
                            pitch_down_deg=90.0, mount_x_m=0.10)
FORWARD_CAM = CameraSettings(width=320, height=240, fps=30.0, hfov_deg=62.0, mount_height_m=0.45,
                             pitch_down_deg=10.0, mount_x_m=0.10)
EXPOSURE_FRACTION = 0.5


def _frame(i: int, fps: float, gray: np.ndarray) -> Frame:
    return Frame(t_ns=int(round(i * 1e9 / fps)), seq=i, gray=gray)


def run_ground(kind: str, speed_mps: float, frames: int, warmup_s: float, seed: int,
               config: GroundSpeedConfig | None = None, cam: CameraSettings = GROUND_CAM,
               renderer: DownwardRenderer | None = None):
    """Filtered speeds after the warm-up, for one floor at one constant forward speed."""
    if renderer is None:
        m_per_px = cam.mount_height_m / cam.fy_px
        tex = ground_texture(kind, 512, m_per_px, seed=seed)
        renderer = DownwardRenderer(tex, cam.width, cam.height, noise=SensorNoise(seed=seed + 100))
    est = GroundSpeedEstimator(cam, role="ground", config=config)
    px_per_frame = speed_mps * cam.fy_px / cam.mount_height_m / cam.fps   # eq. 13 inverted
    out = []
    for i in range(frames):
        # Forward motion moves the floor down the image (+y) for a straight-down camera.
        img = renderer.render(0.0, i * px_per_frame, 0.0, EXPOSURE_FRACTION * px_per_frame)
        gs = est.update(_frame(i, cam.fps, img), encoder_speed_mps=speed_mps)
        if gs is not None and i / cam.fps >= warmup_s:
            out.append(gs.speed_mps)
    return np.array(out)


def run_forward(renderer: ForwardRenderer, speed_mps: float, frames: int, warmup_s: float,
                config: GroundSpeedConfig | None = None, start_m: float = 0.0):
    cam = renderer.cam
    est = GroundSpeedEstimator(cam, role="forward", config=config)
    out = []
    for i in range(frames):
        x = start_m + speed_mps * i / cam.fps
        img = renderer.render(x, 0.0, 0.0)
        gs = est.update(_frame(i, cam.fps, img), encoder_speed_mps=speed_mps)
        if gs is not None and i / cam.fps >= warmup_s:
            out.append(gs.speed_mps)
    return np.array(out)


def slip_delay(step_factor: float, speed_mps: float, frames: int, onset_frame: int,
               role: str, kind: str = "coarse_sand", seed: int = 5):
    """Samples from the onset of the encoder excess until the slip flag rises (None: never),
    and whether the flag was ever raised before the onset (a false alarm)."""
    if role == "ground":
        cam = GROUND_CAM
        tex = ground_texture(kind, 512, cam.mount_height_m / cam.fy_px, seed=seed)
        rnd = DownwardRenderer(tex, cam.width, cam.height, noise=SensorNoise(seed=seed))
        ppf = speed_mps * cam.fy_px / cam.mount_height_m / cam.fps
        render = lambda i: rnd.render(0.0, i * ppf, 0.0, EXPOSURE_FRACTION * ppf)
    else:
        cam = FORWARD_CAM
        m_per_texel = 2.5e-3
        tex = ground_texture(kind, 1024, m_per_texel, seed=seed)
        rnd = ForwardRenderer(cam, tex, m_per_texel, noise=SensorNoise(seed=seed))
        render = lambda i: rnd.render(speed_mps * i / cam.fps, 0.0)
    est = GroundSpeedEstimator(cam, role=role)
    false_alarm = False
    for i in range(frames):
        enc = speed_mps * (step_factor if i >= onset_frame else 1.0)
        gs = est.update(_frame(i, cam.fps, render(i)), encoder_speed_mps=enc)
        if gs is None:
            continue
        if gs.slipping and i < onset_frame:
            false_alarm = True
        if gs.slipping and i >= onset_frame:
            return i - onset_frame, false_alarm
    return None, false_alarm


def _summary(rows, label):
    per = np.array([r[2] for r in rows])
    mean_err = np.array([r[3] for r in rows])
    print(f"{label}: mean abs rel error per sample {per.mean():.5f} (max {per.max():.5f}); "
          f"of the steady-state mean {mean_err.mean():.5f} (max {mean_err.max():.5f})")
    return float(per.mean())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench_ground_speed", description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("ground", "forward", "slip", "all"), default="all")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--frames", type=int, default=90, help="frames per run (30 fps)")
    ap.add_argument("--warmup-s", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="every third speed only")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    for k in kinds:
        if k not in KINDS:
            ap.error(f"unknown kind {k!r}; choose from {KINDS}")
    t0 = time.perf_counter()
    results = {}
    if args.role in ("ground", "all"):
        speeds = SEED_SPEEDS_MPS[::3] if args.quick else SEED_SPEEDS_MPS
        rows = []
        for kind in kinds:
            cam = GROUND_CAM
            tex = ground_texture(kind, 512, cam.mount_height_m / cam.fy_px, seed=args.seed)
            for j, v in enumerate(speeds):
                rnd = DownwardRenderer(tex, cam.width, cam.height,
                                       noise=SensorNoise(seed=args.seed * 1000 + j))
                est = run_ground(kind, v, args.frames, args.warmup_s, args.seed, renderer=rnd)
                rel = np.abs(est - v) / v
                rows.append((kind, v, float(rel.mean()) if len(rel) else math.inf,
                             abs(float(est.mean()) - v) / v if len(est) else math.inf))
                if args.verbose:
                    print(f"  ground {kind:12s} {v * 1e3:6.2f} mm/s  est {est.mean() * 1e3:7.3f}  "
                          f"per-sample {rows[-1][2]:.5f}  of-mean {rows[-1][3]:.5f}  n={len(est)}")
        results["ground"] = _summary(rows, "ground camera, seed 003 grid")
    if args.role in ("forward", "all"):
        speeds = FORWARD_SPEEDS_MPS[::3] if args.quick else FORWARD_SPEEDS_MPS
        rows = []
        m_per_texel = 2.5e-3
        for kind in kinds:
            tex = ground_texture(kind, 1024, m_per_texel, seed=args.seed)
            for j, v in enumerate(speeds):
                rnd = ForwardRenderer(FORWARD_CAM, tex, m_per_texel,
                                      noise=SensorNoise(seed=args.seed * 1000 + j))
                est = run_forward(rnd, v, args.frames, args.warmup_s, start_m=0.37 * j)
                rel = np.abs(est - v) / v
                rows.append((kind, v, float(rel.mean()) if len(rel) else math.inf,
                             abs(float(est.mean()) - v) / v if len(est) else math.inf))
                if args.verbose:
                    print(f"  forward {kind:12s} {v:5.2f} m/s  est {est.mean():7.4f}  "
                          f"per-sample {rows[-1][2]:.5f}  of-mean {rows[-1][3]:.5f}  n={len(est)}")
        results["forward"] = _summary(rows, "forward camera, 0.3-1.2 m/s")
    if args.role in ("slip", "all"):
        for role, v in (("forward", 0.6), ("ground", 0.3)):
            delay, false_alarm = slip_delay(1.2, v, 75, 45, role)
            txt = "never" if delay is None else f"{delay} samples = {delay / 30.0:.3f} s"
            print(f"slip, {role} camera at {v} m/s, encoder +20% from 1.5 s: flag after {txt}"
                  f"{'; FALSE ALARM before onset' if false_alarm else ''}")
            results[f"slip_{role}"] = delay
    print(f"({time.perf_counter() - t0:.1f} s)")
    ok = (results.get("ground", 0) <= 0.005 and results.get("forward", 0) <= 0.01
          and all(results[k] is not None and results[k] <= 15 for k in results if k.startswith("slip")))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
