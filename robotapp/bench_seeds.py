"""`robotapp bench seeds [--seeds 0,1,2] [SCENARIO ...]`: the scenarios on several seeds.

A scenario's shipped seed is one draw of its randomness (sensor noise, gyro bias, when a
person steps out, the texture details); the closed loop of perception and guidance is
chaotic enough that a small change of any of them moves where and when the robot meets a
wall. This runs every (scenario, seed) as its own `robotapp sim` child process, `--jobs` at
a time, and tabulates each run's collisions (who, what, when), success and least clearance
to a person; then the share of runs with a collision, by the robot and by the user, and the
share that reached their success region. A robot's collision while it stood (a person who
walked into it) is marked and counted apart from one it drove into. It is a robustness
scorecard, not a timing: the figures depend on the code only, not on the machine.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor

from hal.sim.scenario import resolve, shipped

STANDING_MPS, STANDING_RPS = 0.03, 0.05     # the robot's own motion below these: it stood

# the guidance scenarios (terrain and terrain-forward measure ground speed; soak-hall is the
# soak's, 30 minutes long)
DEFAULT_SCENARIOS = ("doorway", "two-obstacles", "corridor", "curve-corridor", "side-door", "crate-gap",
                     "open-space-person", "crossing", "sidewalk")


def run_one(scenario: str, seed: int, board: str, out_root: str) -> dict:
    """One sim run in a child process; its report's outcome, or why there is none."""
    out = os.path.join(out_root, f"{resolve(scenario).stem}-{seed}")
    cmd = [sys.executable, "-m", "robotapp", "sim", "--scenario", scenario, "--seed", str(seed),
           "--board", board, "--out", out, "--quiet", "--speech", "text"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    row = {"scenario": scenario, "seed": seed}
    try:
        with open(os.path.join(out, "report.json")) as f:
            report = json.load(f)
    except (OSError, ValueError):
        row["error"] = (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
        return row
    o = report["outcome"]
    # "standing" is the robot's: a user touching something while the robot stood is no person walking into it
    row.update(collisions=[{"t_s": round(c["t_s"], 2), "who": c["who"], "what": c["what"],
                            "standing": c["who"] == "robot" and standing(c)} for c in o["collision_list"]],
               success=bool(o["success"]), success_s=o.get("success_s"), distance_m=round(o["distance_m"], 2),
               min_person_clearance_m=report["moving"].get("min_person_clearance_m"),
               depth_frames=report["perception"].get("depth_frames") or 0,
               depth_bad_frame_share=report["perception"].get("depth_bad_frame_share"))
    return row


def standing(collision: dict) -> bool:
    """The robot stood when it touched (reports from before the sim recorded its motion: no)."""
    return (collision.get("robot_v_mps") is not None and abs(collision["robot_v_mps"]) < STANDING_MPS
            and abs(collision.get("robot_omega_rps", 0.0)) < STANDING_RPS)


def summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if "error" not in r]
    n = max(len(ok), 1)
    times = [r["success_s"] for r in ok if r["success"]]
    frames = sum(r.get("depth_frames", 0) for r in ok)
    bad = sum(r.get("depth_frames", 0) * (r.get("depth_bad_frame_share") or 0.0) for r in ok)
    return {"runs": len(rows), "errors": len(rows) - len(ok),
            "with_collision": sum(bool(r["collisions"]) for r in ok) / n,
            "robot_collision": sum(any(c["who"] == "robot" for c in r["collisions"]) for r in ok) / n,
            "robot_moving_collision": sum(any(c["who"] == "robot" and not c["standing"] for c in r["collisions"])
                                          for r in ok) / n,
            "user_collision": sum(any(c["who"] == "user" for c in r["collisions"]) for r in ok) / n,
            # on the way: before the run reached its success region (a run goes on after it, roaming)
            "en_route_collision": sum(any(not r["success"] or c["t_s"] < r["success_s"] for c in r["collisions"])
                                      for r in ok) / n,
            "success": len(times) / n,
            "success_s_median": statistics.median(times) if times else None,
            # frames whose depths are as a whole too near or too far, over every run's frames
            "depth_bad_frame_share": bad / frames if frames else None}


def _line(r: dict) -> str:
    if "error" in r:
        return f"{r['scenario']:18} {r['seed']:4}  error: {r['error']}"
    hits = ", ".join(f"{c['who']}@{c['t_s']:.1f}s {c['what']}{' (standing)' if c['standing'] else ''}"
                     for c in r["collisions"][:3]) or "-"
    succ = f"{r['success_s']:.1f} s" if r["success"] else "no"
    pc = r["min_person_clearance_m"]
    return (f"{r['scenario']:18} {r['seed']:4}  success {succ:>7}  {r['distance_m']:6.1f} m"
            f"  person {'-' if pc is None else f'{pc:.2f} m':>6}  collisions: {hits}")


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="robotapp bench seeds", description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=list(DEFAULT_SCENARIOS),
                    help=f"shipped scenario names or files (default: {' '.join(DEFAULT_SCENARIOS)})")
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    ap.add_argument("--board", default="boards/sim.toml")
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time (each also starts its perception workers)")
    ap.add_argument("--out", default=None, help="keep each run's report here (default: a temporary directory)")
    ap.add_argument("--json", default=None, help="write the rows and the summary here")
    args = ap.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--seeds: not a list of integers: {args.seeds!r}")
    for s in args.scenarios:
        if not resolve(s).exists():
            ap.error(f"no such scenario: {s} (shipped: {', '.join(shipped())})")
    jobs = [(s, seed) for s in args.scenarios for seed in seeds]
    with tempfile.TemporaryDirectory(prefix="bench-seeds-") as tmp:
        out_root = args.out or tmp
        with ThreadPoolExecutor(max(1, args.jobs)) as ex:
            rows = list(ex.map(lambda j: run_one(j[0], j[1], args.board, out_root), jobs))
    for r in rows:
        print(_line(r))
    s = summary(rows)
    print(f"{s['runs']} runs ({len(args.scenarios)} scenarios x seeds {args.seeds}): "
          f"{s['with_collision']:.0%} with a collision (robot {s['robot_collision']:.0%}, of them driving "
          f"{s['robot_moving_collision']:.0%}; user {s['user_collision']:.0%}; "
          f"before reaching success {s['en_route_collision']:.0%}), "
          f"{s['success']:.0%} reached success (median {s['success_s_median'] or float('nan'):.1f} s); "
          f"depth: {'-' if s['depth_bad_frame_share'] is None else format(s['depth_bad_frame_share'], '.1%')} of frames bad"
          + (f", {s['errors']} failed to run" if s["errors"] else ""))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"seeds": seeds, "rows": rows, "summary": s}, f, indent=1)
    return 1 if s["errors"] else 0
