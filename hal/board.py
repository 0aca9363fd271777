"""Builds a Hal from a board's device sections: driver name -> backend, by registry.

The only place that knows backends by name. Each backend package publishes a DRIVERS table
of strings ("module:attribute"), so nothing here imports a vendor library until a board
actually asks for that driver.
"""
from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass, field
from typing import Any, Mapping

from hal.errors import ConfigError
from hal.interfaces import DEVICE_ROLES, OPTIONAL_ROLES, Hal
from hal.settings import SETTINGS_BY_KIND

log = logging.getLogger("hal.board")

# Which device kind a role is: the ground camera is a camera.
KIND_OF_ROLE = {role: ("camera" if role == "ground_camera" else role) for role in DEVICE_ROLES}
KIND_OF_ROLE["clock"] = "clock"

_PACKAGES = ("hal.mock", "hal.sim", "hal.linux", "hal.linux.speech", "hal.replay")


@dataclass(frozen=True)
class DriverSpec:
    kind: str
    driver: str
    factory: str            # "module:callable(settings, ctx) -> device"
    settings: str | None    # "module:SettingsClass", or None for the kind's shared settings


@dataclass(frozen=True)
class DeviceConfig:
    driver: str
    settings: Any           # an instance of the driver's settings dataclass


@dataclass
class BuildContext:
    """What factories get besides their settings: the clock, a dict backends of one family
    share (the sim world), caller options (scenario, seed) and the board file's path."""
    board_path: str
    options: Mapping[str, Any] = field(default_factory=dict)
    clock: Any = None
    shared: dict = field(default_factory=dict)


def _load(ref: str) -> Any:
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def registry() -> dict[tuple[str, str], DriverSpec]:
    table: dict[tuple[str, str], DriverSpec] = {}
    for pkg in _PACKAGES:
        try:
            drivers = importlib.import_module(pkg).DRIVERS
        except (ImportError, AttributeError):
            continue
        for (kind, driver), (factory, settings) in drivers.items():
            table[(kind, driver)] = DriverSpec(kind, driver, factory, settings)
    return table


def driver_names(kind: str) -> list[str]:
    return sorted(d for (k, d) in registry() if k == kind)


def settings_class(kind: str, driver: str, file: str = "<board>", key: str = "") -> type:
    spec = registry().get((kind, driver))
    if spec is None:
        raise ConfigError(file, key or f"{kind}.driver",
                          f"unknown driver {driver!r}; known: {', '.join(driver_names(kind)) or '(none)'}")
    return _load(spec.settings) if spec.settings else SETTINGS_BY_KIND[kind]


def build_hal(devices: Mapping[str, DeviceConfig], board_path: str = "<board>",
              options: Mapping[str, Any] | None = None) -> Hal:
    """Open every device of the board in start order. A missing required device is a
    ConfigError; a device that fails to open closes the ones already open, then re-raises."""
    for role in DEVICE_ROLES:
        if role not in devices and role not in OPTIONAL_ROLES:
            raise ConfigError(board_path, f"[{role}]", "missing device section; the robot cannot guide without it")
    ctx = BuildContext(board_path=board_path, options=dict(options or {}))
    table = registry()
    clock_cfg = devices.get("clock", DeviceConfig("monotonic", SETTINGS_BY_KIND["clock"]()))
    ctx.clock = _load(table[("clock", clock_cfg.driver)].factory)(clock_cfg.settings, ctx)
    opened: dict[str, Any] = {}
    try:
        for role in DEVICE_ROLES:
            cfg = devices.get(role)
            if cfg is None:
                continue
            spec = table.get((KIND_OF_ROLE[role], cfg.driver))
            if spec is None:
                raise ConfigError(board_path, f"{role}.driver", f"unknown driver {cfg.driver!r}")
            factory = _load(spec.factory)
            opened[role] = factory(cfg.settings, ctx) if role != "ground_camera" else factory(cfg.settings, ctx, role="ground_camera")
            log.info("opened %s (%s)", role, cfg.driver)
    except BaseException:
        for dev in reversed(list(opened.values())):
            try:
                dev.close()
            except Exception as exc:
                log.error("close after failed start: %s", exc)
        raise
    return Hal(clock=ctx.clock, extras=ctx.shared, **opened)
