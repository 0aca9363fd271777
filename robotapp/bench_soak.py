"""`robotapp bench soak [--minutes 30]`: a long simulated walk, watching memory and tick time.

The robot guides in `soak-hall` (free roving around pillars for as long as the benchmark
runs) on the sim board's virtual clock. Every `--sample-s` simulated seconds it samples the
process's resident memory and the tick durations of the window since the last sample. It
reports the memory growth after the warm-up and the ratio of the last window's median tick
to the first window's after warm-up (1.0: no growth), both measured in this one process.
The sim's own scorecard lists (trajectory, depth samples) are part of the process too, so the
resident figure is an upper bound on what the robot itself keeps.
"""
from __future__ import annotations

import argparse
import json
import os

import numpy as np

from robotapp.simrun import SimOptions, SimRun


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="robotapp bench soak", description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="simulated minutes of guiding")
    ap.add_argument("--warmup-min", type=float, default=3.0)
    ap.add_argument("--sample-s", type=float, default=60.0)
    ap.add_argument("--scenario", default="soak-hall")
    ap.add_argument("--board", default="boards/sim.toml")
    ap.add_argument("--json", default=None, help="write the samples and the verdict here")
    args = ap.parse_args(argv)

    run = SimRun(SimOptions(board=args.board, scenario=args.scenario, duration_s=args.minutes * 60,
                            out_dir="/tmp/robotapp-soak", progress=False))
    samples: list[dict] = []
    state = {"next_s": args.sample_s, "ticks": 0}

    def sample(robot) -> None:
        t_s = run.world.t_s
        if t_s < state["next_s"]:
            return
        state["next_s"] += args.sample_s
        loop = run.app.loop
        window = loop.tick_ms.last(loop.ticks - state["ticks"])
        state["ticks"] = loop.ticks
        samples.append({"t_min": round(t_s / 60, 2), "rss_mb": round(rss_mb(), 2),
                        "tick_ms_p50": round(float(np.median(window)), 3) if len(window) else None,
                        "tick_ms_p99": round(float(np.percentile(window, 99)), 3) if len(window) else None,
                        "events": len(robot.events), "overruns": loop.overruns})
        s = samples[-1]
        print(f"{s['t_min']:7.1f} min  rss {s['rss_mb']:8.2f} MB  tick p50 {s['tick_ms_p50']:6.2f} ms  "
              f"p99 {s['tick_ms_p99']:6.2f} ms  overruns {s['overruns']}", flush=True)

    run.app.after_tick.append(sample)
    report = run.run()
    after = [s for s in samples if s["t_min"] >= args.warmup_min]
    if len(after) < 2:
        print("too short for a verdict: run longer than the warm-up plus two samples")
        return 1
    growth_mb = after[-1]["rss_mb"] - after[0]["rss_mb"]
    tick_ratio = after[-1]["tick_ms_p50"] / after[0]["tick_ms_p50"]
    verdict = {"minutes": args.minutes, "warmup_min": args.warmup_min, "rss_growth_after_warmup_mb": round(growth_mb, 2),
               "tick_p50_last_over_first": round(tick_ratio, 3), "collisions": report["outcome"]["collisions"],
               "distance_m": report["outcome"]["distance_m"]}
    print(json.dumps(verdict))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"samples": samples, "verdict": verdict}, f, indent=2)
    return 0
