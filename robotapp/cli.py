"""robotapp run | check | bench | sim | voice | replay | calibrate.

Each command lives in its own module with `add_arguments(parser)` and `main(args) -> int`;
this file only dispatches. Exit codes: 0 done, 1 the robot could not guide (a device or tick
failure), 2 bad input (board file, arguments).
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from robotapp import __version__

# name -> (module, one-line help). The module provides add_arguments and main.
COMMANDS = {
    "run": ("robotapp.commands.run", "run the robot on a board"),
    "check": ("robotapp.commands.check", "validate a board file and print its summary"),
    "bench": ("robotapp.commands.bench", "benchmarks (flow, tick, ...)"),
    "voice": ("robotapp.commands.voice", "decode a WAV file with the voice recogniser, print the command as JSON"),
    "sim": ("robotapp.commands.sim", "run the robot in the simulated world and score it"),
    "replay": ("robotapp.commands.replay", "run the app on a recorded walk (--check: bit-exact)"),
    "calibrate": ("robotapp.commands.calibrate", "calibrate the camera from chessboard images into a board file"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="robotapp", description="the guide robot")
    parser.add_argument("--version", action="version", version=f"robotapp {__version__}")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod = importlib.import_module(module)
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    return args._main(args)


if __name__ == "__main__":
    sys.exit(main())
