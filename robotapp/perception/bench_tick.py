"""`robotapp bench tick`: the time of every stage of a perception-and-guidance tick (flow,
aperture tensor, derotation (with the residual rotation from the flow), FOE, depth, map,
histogram, decision, the moving-object detector and ground speed) at QVGA and VGA for each
flow method, on a synthetic textured wall approached on an arc. Medians over the frames after
warm-up; `moving` is the median over the frames the detector runs (every `run_every`-th;
`moving_mean` spreads it over all frames), `ground` is the forward camera's floor region (the
estimator a board without a ground camera runs). Stages and `total` are wall time; `cpu` is
this thread's CPU time for the whole tick, which other processes on a shared machine inflate
less than they do wall time."""
from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from hal.interfaces import CaneSample, EncoderSample, Frame, GyroSample
from hal.settings import CameraSettings, DriveSettings, camera_info
from robotapp.guidance.core import Guidance
from robotapp.guidance.params import GuideConfig
from robotapp.perception.camera import CameraModel
from robotapp.perception.ground_speed import GroundSpeedEstimator
from robotapp.perception.moving_stage import MovingStage
from robotapp.perception.params import PerceptionConfig
from robotapp.perception.pipeline import Perception
from robotapp.perception.synthetic import wall_sequence

STAGES = ("flow_ms", "tensor_ms", "derotation_ms", "foe_ms", "depth_ms", "short_ms", "map_ms", "histogram_ms",
          "decision_ms", "moving_ms", "moving_mean_ms", "ground_ms", "total_ms", "cpu_ms")


def run_one(method: str, width: int, height: int, frames: int, pc: PerceptionConfig | None = None) -> dict | None:
    base = CameraSettings()
    cam = CameraModel.from_settings(base).scaled(width, height)
    drive = DriveSettings()
    pc = PerceptionConfig() if pc is None else pc
    per = Perception(base, drive, pc, method, cam=cam)
    if per.tracker.name != method:
        return None
    gc = GuideConfig(flow_method=method)
    guide = Guidance(gc, drive, (width, height))
    cam_settings = dataclasses.replace(base, width=width, height=height)     # same field of view: the lens of `cam`
    moving = MovingStage(camera_info(cam_settings), cam_settings, pc.moving, pc)     # with the looming test, as robots run it
    ground = GroundSpeedEstimator(cam_settings, role="forward")
    _, seq = wall_sequence(cam, 4.0, 1.0, 0.2, frames, 30.0)
    rows = []
    s, prev = 0.0, None
    cane = CaneSample(0, 0, False, False, True)
    for k, (t, gray, (x, y, yaw)) in enumerate(seq):
        if prev is not None:
            s += math.hypot(x - prev[0], y - prev[1])
        prev = (x, y)
        b = drive.track_width_m / 2
        per.ego.update(EncoderSample(t, k + 1, (s - yaw * b) / drive.wheel_radius_m, (s + yaw * b) / drive.wheel_radius_m,
                                     0.0, 0.0), GyroSample(t, k + 1, 0.2))
        tm: dict = {}
        frame = Frame(t, k + 1, gray)
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        p = per.process(frame, tm)
        p.histogram()                                    # timed even when the pre-check would skip it
        t1 = time.perf_counter_ns()
        guide.step(t, p, per.pose_now(t), cane, per.ego.speed_mps)
        t2 = time.perf_counter_ns()
        moving.process(frame, per.ego)
        t3 = time.perf_counter_ns()
        ground.update(frame, per.ego.speed_mps, 0.2)
        t4, c4 = time.perf_counter_ns(), time.thread_time_ns()
        tm["decision_ms"] = (t2 - t1) / 1e6
        tm["moving_mean_ms"] = (t3 - t2) / 1e6
        tm["moving_ran"] = moving.ran
        tm["ground_ms"] = (t4 - t3) / 1e6
        tm["total_ms"] = (t4 - t0) / 1e6
        tm["cpu_ms"] = (c4 - c0) / 1e6
        tm["vectors"] = p.n_vectors
        rows.append(tm)
    rows = rows[3:]
    out = {k: float(np.median([r.get(k, 0.0) for r in rows])) for k in STAGES}
    out["moving_mean_ms"] = float(np.mean([r["moving_mean_ms"] for r in rows]))
    ran = [r["moving_mean_ms"] for r in rows if r["moving_ran"]]
    out["moving_ms"] = float(np.median(ran)) if ran else float("nan")
    out["moving_runs"] = len(ran)
    out["vectors"] = float(np.median([r["vectors"] for r in rows]))
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="robotapp bench tick", description=__doc__)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--methods", default="seed,corners,lk")
    ap.add_argument("--seed-short-gap-px", type=int, default=0,
                    help="also the seed tracker with [perception] seed_short_gap_px this (row 'seed+1f')")
    args = ap.parse_args(argv)
    runs = [(m, PerceptionConfig()) for m in args.methods.split(",")]
    if args.seed_short_gap_px > 0:
        runs.append(("seed+1f", PerceptionConfig(seed_short_gap_px=args.seed_short_gap_px)))
    print(f"{'method':8} {'size':8} {'vectors':>7} " + " ".join(f"{s[:-3]:>10}" for s in STAGES) + "   (ms, median)")
    for width, height in ((320, 240), (640, 480)):
        for method, pc in runs:
            r = run_one(method.split("+")[0], width, height, args.frames, pc)
            if r is None:
                print(f"{method:8} {width}x{height:<4} flow core not installed (robotapp.flow.FlowCore)")
                continue
            print(f"{method:8} {width}x{height:<4} {r['vectors']:7.0f} " + " ".join(f"{r[s]:10.2f}" for s in STAGES))
    return 0
