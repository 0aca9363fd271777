"""`robotapp check --board FILE`: validate a board file and print a short summary."""
from __future__ import annotations

import sys

from hal.errors import ConfigError
from robotapp.config import load_board


def add_arguments(p) -> None:
    p.add_argument("--board", required=True, help="board file (path, or a name in boards/)")


def summary_lines(config) -> list[str]:
    lines = [f"board {config.name}: {config.path}"]
    if config.description:
        lines.append(f"  {config.description}")
    lines.append(f"  loop: {config.loop.rate_hz:g} Hz")
    for role, dev in config.devices.items():
        s = dev.settings
        extra = ""
        if hasattr(s, "width") and hasattr(s, "fx_px"):
            extra = f" {s.width}x{s.height} @ {s.fps:g} fps, fx {s.fx_px:.1f} px, height {s.mount_height_m} m"
        elif hasattr(s, "wheel_radius_m"):
            extra = f" wheel radius {s.wheel_radius_m} m, track {s.track_width_m} m"
        lines.append(f"  {role}: {dev.driver}{extra}")
    try:
        from robotapp.flow import FlowCore, FlowParams
        lines.append(f"  flow core backend: {FlowCore(FlowParams()).backend}")
    except ImportError:
        lines.append("  flow core: not built")
    return lines


def main(args) -> int:
    try:
        config = load_board(args.board)
    except ConfigError as exc:
        print(f"robotapp check: {exc}", file=sys.stderr)
        return 2
    print("\n".join(summary_lines(config)))
    return 0
