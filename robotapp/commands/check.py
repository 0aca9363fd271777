"""`robotapp check --board FILE [--probe]`: validate a board file and print a short summary;
with --probe, open every device and report what answered (chip identities, servo models,
heartbeat, camera formats) or which did not and why."""
from __future__ import annotations

import sys

from hal.errors import ConfigError, DeviceError
from robotapp.config import load_board


def add_arguments(p) -> None:
    p.add_argument("--board", required=True, help="board file (path, or a name in boards/)")
    p.add_argument("--probe", action="store_true",
                   help="open every device of the board and report what answered (needs the hardware)")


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


def _fmt(info: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in info.items())


def probe_devices(config, options=None) -> tuple[list[str], int]:
    """Open each device on its own (one dead device does not hide the others), ask it what it
    is, close it. Returns the report lines and how many devices failed."""
    from hal.board import KIND_OF_ROLE, BuildContext, _load, registry
    from hal.interfaces import DEVICE_ROLES
    from hal.settings import SETTINGS_BY_KIND
    table = registry()
    ctx = BuildContext(board_path=config.path, options=dict(options or {}))
    clock_cfg = config.devices.get("clock")
    clock_driver = clock_cfg.driver if clock_cfg else "monotonic"
    ctx.clock = _load(table[("clock", clock_driver)].factory)(
        clock_cfg.settings if clock_cfg else SETTINGS_BY_KIND["clock"](), ctx)
    lines, failed, opened = ["probe:"], 0, []
    try:
        for role in DEVICE_ROLES:
            cfg = config.devices.get(role)
            if cfg is None:
                continue
            spec = table[(KIND_OF_ROLE[role], cfg.driver)]
            try:
                factory = _load(spec.factory)
                dev = factory(cfg.settings, ctx, role=role) if KIND_OF_ROLE[role] == "camera" else factory(cfg.settings, ctx)
            except (DeviceError, ConfigError, OSError, ImportError) as exc:
                failed += 1
                lines.append(f"  {role} ({cfg.driver}): NO ANSWER: {type(exc).__name__}: {exc}")
                continue
            opened.append(dev)
            probe = getattr(dev, "probe", None)
            try:
                info = probe() if probe is not None else {"opened": True}
                lines.append(f"  {role} ({cfg.driver}): ok: {_fmt(info)}")
            except DeviceError as exc:
                failed += 1
                lines.append(f"  {role} ({cfg.driver}): opened, then failed: {type(exc).__name__}: {exc}")
    finally:
        for dev in reversed(opened):
            try:
                dev.close()
            except Exception as exc:  # report, keep closing the rest
                lines.append(f"  close failed: {exc}")
    lines.append(f"probe: {len(opened)} opened, {failed} failed")
    return lines, failed


def main(args) -> int:
    try:
        config = load_board(args.board)
    except ConfigError as exc:
        print(f"robotapp check: {exc}", file=sys.stderr)
        return 2
    print("\n".join(summary_lines(config)))
    if getattr(args, "probe", False):
        lines, failed = probe_devices(config)
        print("\n".join(lines))
        return 1 if failed else 0
    return 0
