"""Renderer speed: `python -m hal.sim.bench [--scenario NAME] [--frames N] [--board FILE]`.

Renders N frames per camera of the board along a short path and prints the best of three
batches as CPU time and wall time per frame (on a shared machine the CPU time is the fair one).
"""
from __future__ import annotations

import argparse
import time


def main(argv=None) -> int:
    from hal.board import build_hal
    from robotapp.config import load_board   # the board file parser; hal.sim itself never needs robotapp
    ap = argparse.ArgumentParser(prog="python -m hal.sim.bench")
    ap.add_argument("--scenario", default="doorway")
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--board", default="boards/sim.toml")
    args = ap.parse_args(argv)
    cfg = load_board(args.board)
    hal = build_hal(cfg.devices, cfg.path, options={"scenario": args.scenario})
    w = hal.extras["world"]
    try:
        for role, cam in w.cameras.items():
            r = cam.renderer
            x0, y0, yaw0 = w.pose_at(w.t_ns)
            poses = [(x0 + 0.02 * i, y0, yaw0 + 0.01 * i) for i in range(args.frames)]
            people = w.people_for_render(w.t0_ns + 6_000_000_000)
            r.render(poses[0], people)
            best_cpu = best_wall = float("inf")
            for _ in range(3):
                c0, t0 = time.process_time(), time.perf_counter()
                for p in poses:
                    r.render(p, people)
                best_cpu = min(best_cpu, (time.process_time() - c0) / len(poses))
                best_wall = min(best_wall, (time.perf_counter() - t0) / len(poses))
            print(f"{args.scenario} {role} {r.cam.width}x{r.cam.height}: cpu {best_cpu * 1e3:.2f} ms/frame "
                  f"({1 / best_cpu:.0f} fps), wall {best_wall * 1e3:.2f} ms/frame ({1 / best_wall:.0f} fps)")
    finally:
        hal.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
