"""`robotapp bench tick`: the time of every stage of a perception-and-guidance tick (flow,
aperture tensor, derotation (with the residual rotation from the flow), FOE, depth, map, histogram, decision) at QVGA and VGA for each flow method, on a
synthetic textured wall approached on an arc. Medians over the frames after warm-up."""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from hal.interfaces import CaneSample, EncoderSample, Frame, GyroSample
from hal.settings import CameraSettings, DriveSettings
from robotapp.guidance.core import Guidance
from robotapp.guidance.params import GuideConfig
from robotapp.perception.camera import CameraModel
from robotapp.perception.params import PerceptionConfig
from robotapp.perception.pipeline import Perception
from robotapp.perception.synthetic import wall_sequence

STAGES = ("flow_ms", "tensor_ms", "derotation_ms", "foe_ms", "depth_ms", "map_ms", "histogram_ms", "decision_ms", "total_ms")


def run_one(method: str, width: int, height: int, frames: int) -> dict | None:
    base = CameraSettings()
    cam = CameraModel.from_settings(base).scaled(width, height)
    drive = DriveSettings()
    pc = PerceptionConfig()
    per = Perception(base, drive, pc, method, cam=cam)
    if per.tracker.name != method:
        return None
    gc = GuideConfig(flow_method=method)
    guide = Guidance(gc, drive, (width, height))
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
        t0 = time.perf_counter_ns()
        p = per.process(Frame(t, k + 1, gray), tm)
        p.histogram()                                    # timed even when the pre-check would skip it
        t1 = time.perf_counter_ns()
        guide.step(t, p, per.pose_now(t), cane, per.ego.speed_mps)
        t2 = time.perf_counter_ns()
        tm["decision_ms"] = (t2 - t1) / 1e6
        tm["total_ms"] = (t2 - t0) / 1e6
        tm["vectors"] = p.n_vectors
        rows.append(tm)
    rows = rows[3:]
    out = {k: float(np.median([r.get(k, 0.0) for r in rows])) for k in STAGES}
    out["vectors"] = float(np.median([r["vectors"] for r in rows]))
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="robotapp bench tick", description=__doc__)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--methods", default="seed,corners,lk")
    args = ap.parse_args(argv)
    print(f"{'method':8} {'size':8} {'vectors':>7} " + " ".join(f"{s[:-3]:>10}" for s in STAGES) + "   (ms, median)")
    for width, height in ((320, 240), (640, 480)):
        for method in args.methods.split(","):
            r = run_one(method, width, height, args.frames)
            if r is None:
                print(f"{method:8} {width}x{height:<4} flow core not installed (robotapp.flow.FlowCore)")
                continue
            print(f"{method:8} {width}x{height:<4} {r['vectors']:7.0f} " + " ".join(f"{r[s]:10.2f}" for s in STAGES))
    return 0
