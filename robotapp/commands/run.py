"""`robotapp run --board FILE [--ticks N]`: run the robot; print the loop statistics on exit."""
from __future__ import annotations

import logging
import sys

from hal.board import build_hal
from hal.errors import ConfigError, DeviceError
from robotapp.app import App
from robotapp.config import load_board

log = logging.getLogger("robotapp.run")


def add_arguments(p) -> None:
    p.add_argument("--board", required=True, help="board file (path, or a name in boards/)")
    p.add_argument("--ticks", type=int, default=None, help="stop after N ticks (default: until SIGTERM)")


def main(args) -> int:
    try:
        config = load_board(args.board)
        hal = build_hal(config.devices, config.path)
    except ConfigError as exc:
        print(f"robotapp: {exc}", file=sys.stderr)
        return 2
    except DeviceError as exc:
        print(f"robotapp: cannot open a device: {exc}", file=sys.stderr)
        return 1
    app = App(hal, config)
    restore = app.stop.install_signal_handlers()
    try:
        report = app.run(args.ticks)
    except Exception:
        return 1
    finally:
        restore()
    print(report.summary())
    return 0
