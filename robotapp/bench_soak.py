"""`robotapp bench soak [--minutes 30]`: a long simulated walk, watching memory and tick time.

The robot guides in `soak-hall` (free roving around pillars for as long as the benchmark
runs) on the sim board's virtual clock. Every `--sample-s` simulated seconds it samples the
resident memory of the process and of its children (the perception workers and their fork
server, robotapp/perception/worker.py) and the tick durations of the window since the last
sample. It reports the growth of that memory after the warm-up and the ratio of the last
window's median tick to the first window's after warm-up (1.0: no growth).

What is measured is the robot plus the sim's scorecard (whose accumulators are bounded, see
robotapp/simrun.py). The simulator's own per-tick records, which only draw trajectory.png
and serve the tests (the world's trajectory logs and haptic levels, the drive's and the haptic
motor's output histories), keep their last SIM_RECORDS_KEPT entries here, so they are full before
the warm-up ends instead of growing for the whole run; `--full-sim-records` keeps them as
the simulator has them, to see what they cost.

A latched stop (a bump, say) waits for the user's "go"; the scenario's user says it once, at
the start. With `--rego-s S` the simulated user says "go" again whenever the robot has been out
of guiding for S seconds, so that the soak keeps guiding (default 0: never, the scenario's
user only). Each of these and each collision is in the verdict.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import time

import numpy as np

from hal.mock.devices import History
from robotapp.simrun import SimOptions, SimRun

RSS_GROWTH_LIMIT_MB = 5.0       # issue 10: after warm-up
SIM_RECORDS_KEPT = 2_000        # entries: under a minute of the fastest record (the 30 Hz drive commands)
# per-tick records only; world.spoken is left whole: the sim's listener reads it by absolute index
WORLD_RECORDS = ("log_robot", "log_user", "log_people", "haptic_levels")
DEVICE_RECORDS = (("drive", "commands"), ("haptic", "levels"))


def _rss_pages(pid: str) -> int:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1])
    except (OSError, ValueError, IndexError):     # it ended meanwhile
        return 0


def _descendants(pid: str) -> list[str]:
    """Every process below pid (the perception workers are children of the fork server)."""
    out = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                kids = f.read().split()
        except OSError:
            continue
        for kid in kids:
            out += [kid] + _descendants(kid)
    return out


def _cpu_s(pid: str) -> float:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")    # utime + stime
    except (OSError, ValueError, IndexError):
        return 0.0


def children_cpu_s() -> float:
    """CPU time of the child processes that are alive now (the workers live for the run)."""
    return sum(_cpu_s(k) for k in _descendants(str(os.getpid())))


def rss_mb() -> tuple[float, float]:
    """Resident memory of this process and of its child processes (the robot's perception
    workers and their fork server), MB."""
    page = os.sysconf("SC_PAGE_SIZE") / 2**20
    return _rss_pages("self") * page, sum(_rss_pages(k) for k in _descendants(str(os.getpid()))) * page


def bound_sim_records(run: SimRun, keep: int = SIM_RECORDS_KEPT) -> list[str]:
    """Keep only the last `keep` entries of each of the simulator's per-tick records; returns
    the names it bounded (a record missing from this sim build is skipped)."""
    done = []
    for name in WORLD_RECORDS:
        rec = getattr(run.world, name, None)
        if rec is not None:
            setattr(run.world, name, collections.deque(rec, maxlen=keep))
            done.append(f"world.{name}")
    for role, name in DEVICE_RECORDS:
        dev = getattr(run.hal, role, None)
        rec = getattr(dev, name, None)
        if isinstance(rec, History):
            bounded = History(maxlen=keep)
            for t_ns, value in rec:
                bounded.append(t_ns, value)
            setattr(dev, name, bounded)
            done.append(f"{role}.{name}")
    return done


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="robotapp bench soak", description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="simulated minutes of guiding")
    ap.add_argument("--warmup-min", type=float, default=3.0)
    ap.add_argument("--sample-s", type=float, default=60.0)
    ap.add_argument("--scenario", default="soak-hall")
    ap.add_argument("--board", default="boards/sim.toml")
    ap.add_argument("--full-sim-records", action="store_true",
                    help="leave the simulator's trajectory logs and output histories unbounded by the bench")
    ap.add_argument("--rego-s", type=float, default=0.0,
                    help="the user says go after the robot has been out of guiding this long (0: never)")
    ap.add_argument("--json", default=None, help="write the samples and the verdict here")
    args = ap.parse_args(argv)

    # text speech: the soak measures the robot's memory and tick time, and --rego-s adds
    # phrases at run time, which only the text path speaks
    run = SimRun(SimOptions(board=args.board, scenario=args.scenario, duration_s=args.minutes * 60,
                            out_dir="/tmp/robotapp-soak", progress=False, speech="text"))
    bounded = [] if args.full_sim_records else bound_sim_records(run)
    samples: list[dict] = []
    # process CPU time per tick besides the loop's wall-clock tick time: on a shared machine
    # the wall figure moves with the other processes' load, the CPU figure much less
    state = {"next_s": args.sample_s, "ticks": 0, "cpu_s": time.process_time(), "kids_cpu_s": children_cpu_s()}

    def sample(robot) -> None:
        t_s = run.world.t_s
        if t_s < state["next_s"]:
            return
        state["next_s"] += args.sample_s
        loop = run.app.loop
        n_ticks = loop.ticks - state["ticks"]
        window = loop.tick_ms.last(n_ticks)
        cpu_s, kids_cpu_s = time.process_time(), children_cpu_s()
        cpu_ms = (cpu_s - state["cpu_s"]) * 1e3 / n_ticks if n_ticks else None
        kids_ms = (kids_cpu_s - state["kids_cpu_s"]) * 1e3 / n_ticks if n_ticks else None
        state["ticks"], state["cpu_s"], state["kids_cpu_s"] = loop.ticks, cpu_s, kids_cpu_s
        own_mb, kids_mb = rss_mb()
        # the robot's memory is its process's and its workers': the growth limit is on the sum
        samples.append({"t_min": round(t_s / 60, 2), "rss_mb": round(own_mb + kids_mb, 2),
                        "rss_children_mb": round(kids_mb, 2),
                        "children_cpu_ms_per_tick": round(kids_ms, 3) if kids_ms is not None else None,
                        "tick_ms_p50": round(float(np.median(window)), 3) if len(window) else None,
                        "tick_ms_p99": round(float(np.percentile(window, 99)), 3) if len(window) else None,
                        "cpu_ms_per_tick": round(cpu_ms, 3) if cpu_ms is not None else None,
                        "events": len(robot.events), "overruns": loop.overruns,
                        "distance_m": round(run.world.distance_m, 1), "mode": robot.mode.value,
                        "collisions": len(run.world.collisions)})
        s = samples[-1]
        print(f"{s['t_min']:7.1f} min  rss {s['rss_mb']:8.2f} MB (workers {s['rss_children_mb']:.1f})  tick p50 {s['tick_ms_p50']:6.2f} ms  "
              f"p99 {s['tick_ms_p99']:6.2f} ms  cpu/tick {s['cpu_ms_per_tick']:6.2f} ms (workers {s['children_cpu_ms_per_tick'] or 0:.2f})  overruns {s['overruns']}  collisions {s['collisions']}  walked {s['distance_m']:7.1f} m", flush=True)

    regos: list[float] = []
    guided = {"since_s": 0.0}

    def rego(robot) -> None:
        t_s = run.world.t_s
        if robot.mode.value == "guiding":
            guided["since_s"] = t_s
        elif args.rego_s > 0 and t_s - guided["since_s"] >= args.rego_s:
            run.world.add_speech(t_s, "go")
            regos.append(round(t_s, 2))
            guided["since_s"] = t_s           # once per rego_s while it stays stopped

    run.app.after_tick.append(sample)
    run.app.after_tick.append(rego)
    report = run.run()
    after = [s for s in samples if s["t_min"] >= args.warmup_min and s["tick_ms_p50"] is not None]
    if len(after) < 2:
        print("too short for a verdict: run longer than the warm-up plus two samples")
        return 1
    growth_mb = after[-1]["rss_mb"] - after[0]["rss_mb"]
    tick_ratio = after[-1]["tick_ms_p50"] / after[0]["tick_ms_p50"]
    # the same ratio over the median of the first and last thirds of the windows: less noisy
    third = max(1, len(after) // 3)
    thirds_ratio = (float(np.median([s["tick_ms_p50"] for s in after[-third:]]))
                    / float(np.median([s["tick_ms_p50"] for s in after[:third]])))
    cpu_ratio = after[-1]["cpu_ms_per_tick"] / after[0]["cpu_ms_per_tick"]
    verdict = {"minutes": args.minutes, "warmup_min": args.warmup_min, "scenario": report["scenario"],
               "sim_records_bounded": bool(bounded),
               "rss_growth_after_warmup_mb": round(growth_mb, 2),
               "rss_max_after_warmup_mb": round(max(s["rss_mb"] for s in after) - after[0]["rss_mb"], 2),
               "rss_ok": growth_mb < RSS_GROWTH_LIMIT_MB,
               "tick_p50_last_over_first": round(tick_ratio, 3),
               "tick_p50_last_third_over_first_third": round(thirds_ratio, 3),
               "cpu_per_tick_last_over_first": round(cpu_ratio, 3),
               "tick_ms_p50": report["loop"]["tick_ms_median"], "tick_ms_p99": report["loop"]["tick_ms_p99"],
               "overruns": report["loop"]["overruns"],
               "collisions": report["outcome"]["collisions"],
               "collision_list": report["outcome"]["collision_list"],
               "user_said_go_again_s": regos[:50], "user_said_go_again": len(regos),
               "distance_m": report["outcome"]["distance_m"], "wall_time_s": report["wall_time_s"]}
    print(json.dumps(verdict))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"samples": samples, "verdict": verdict}, f, indent=2)
    return 0
