"""`robotapp sim [--scenario NAME|FILE] [--duration S] [--seed N] [--out DIR] [--realtime]
[--video] [--fault KIND@T[:DURATION]]...`: the whole app on the sim board, scored."""
from __future__ import annotations

import sys

from hal.errors import ConfigError, DeviceError


def add_arguments(p) -> None:
    p.add_argument("--board", default="boards/sim.toml", help="a board with the sim drivers (default boards/sim.toml)")
    p.add_argument("--scenario", default="doorway", help="a shipped scenario name or a scenario file (default doorway)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--out", default=None, help="output directory (default sim-out/<scenario>)")
    p.add_argument("--realtime", action="store_true", help="pace the sim to the wall clock")
    p.add_argument("--video", action="store_true", help="also write camera.mp4")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@T[:DURATION]",
                   help="inject a fault at T s for DURATION s (default 2); repeatable")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--speech", choices=("recogniser", "text"), default=None,
                   help="the user's phrases through espeak-ng and the recogniser, or as text "
                        "(default: the board's [speech_in] recognise)")


def main(args) -> int:
    from hal.sim.scenario import parse_fault_arg
    from robotapp.simrun import SimOptions, SimRun, summary
    try:
        if args.duration is not None and args.duration <= 0:
            raise ConfigError("--duration", str(args.duration), "expected a positive number of seconds")
        faults = tuple(parse_fault_arg(f) for f in args.fault)
        run = SimRun(SimOptions(board=args.board, scenario=args.scenario, duration_s=args.duration, seed=args.seed,
                                out_dir=args.out, realtime=args.realtime, video=args.video, faults=faults,
                                progress=not args.quiet, speech=args.speech))
    except ConfigError as exc:
        print(f"robotapp: {exc}", file=sys.stderr)
        return 2
    except DeviceError as exc:
        print(f"robotapp: cannot open a device: {exc}", file=sys.stderr)
        return 1
    try:
        report = run.run()
    except Exception as exc:
        print(f"robotapp: the run failed: {exc}", file=sys.stderr)
        return 1
    print(summary(report))
    files = ["report.json", "trajectory.png"] + (["camera.mp4"] if args.video else [])
    print(f"written to {run.out}/: {', '.join(files)}")
    return 0
