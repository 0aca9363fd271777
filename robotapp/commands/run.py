"""`robotapp run --board FILE [--ticks N] [--record FILE.mcap] [--rt-priority P]`: run the
robot; print the loop statistics on exit.

Under systemd (Type=notify) it says READY after the first tick, STATUS now and then,
WATCHDOG from the loop and STOPPING when the loop ends; SIGTERM ends the loop at the next
tick boundary and the robot is stopped before the devices close.
"""
from __future__ import annotations

import logging
import sys

from hal.board import build_hal
from hal.errors import ConfigError, DeviceError
from robotapp.app import App
from robotapp.config import load_board
from robotapp.service import ServiceNotifier, setup_realtime

log = logging.getLogger("robotapp.run")


def add_record_arguments(p) -> None:
    """--record and its bounds; `robotapp sim` adds the same."""
    p.add_argument("--record", metavar="FILE.mcap", default=None,
                   help="record the walk as MCAP (a directory: one walk-<UTC time>.mcap per run)")
    p.add_argument("--record-segment-mib", type=int, default=256, metavar="MIB",
                   help="start a new segment file at this size (default 256)")
    p.add_argument("--record-total-mib", type=int, default=2048, metavar="MIB",
                   help="delete the oldest segments beyond this total (default 2048)")


def record_options(args):
    from robotapp.record import RecordOptions
    mib = 1 << 20
    return RecordOptions(max_segment_bytes=max(1, args.record_segment_mib) * mib,
                         max_total_bytes=max(1, args.record_total_mib) * mib)


def add_arguments(p) -> None:
    p.add_argument("--board", required=True, help="board file (path, or a name in boards/)")
    p.add_argument("--ticks", type=int, default=None, help="stop after N ticks (default: until SIGTERM)")
    add_record_arguments(p)
    p.add_argument("--rt-priority", type=int, default=0, metavar="P",
                   help="run the loop thread with SCHED_FIFO priority P (1-99; default 0: normal)")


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
    service = ServiceNotifier()
    app = App(hal, config, watchdog_kick=service.watchdog_kick)
    service.attach(app)
    if args.record:
        from robotapp.record import attach
        try:
            attach(app, args.record, record_options(args))
        except OSError as exc:
            print(f"robotapp: cannot record to {args.record}: {exc}", file=sys.stderr)
            hal.close()
            return 1
    restore = app.stop.install_signal_handlers()
    # After the HAL's and the recorder's threads exist: only the loop thread goes real-time.
    setup_realtime(args.rt_priority)
    try:
        report = app.run(args.ticks)
    except Exception:
        return 1
    finally:
        restore()
        service.notifier.close()
    print(report.summary())
    return 0
