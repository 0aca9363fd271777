"""Board file (TOML) -> frozen, typed BoardConfig. Errors name the file, the key and what
was expected.

A board file has a section per device role, each naming its `driver` and that driver's
settings (validated against the driver's settings dataclass from hal's registry), plus the
behaviour sections below, each owned by the module that uses it. Every behaviour tunable
has a default in code; a board file overrides only what it names.
"""
from __future__ import annotations

import dataclasses
import importlib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hal.board import KIND_OF_ROLE, DeviceConfig, settings_class
from hal.errors import ConfigError
from hal.interfaces import DEVICE_ROLES, OPTIONAL_ROLES
from hal.schema import from_dict, setting

BOARDS_DIR = Path(__file__).resolve().parent.parent / "boards"


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = setting(30.0, gt=0, le=1000, doc="tick rate of the fixed-rate loop")
    stats_window: int = setting(4096, ge=16, le=1_000_000, doc="ticks kept for percentiles (ring buffer)")


# Behaviour sections: table name -> "module:Class". Each class is a frozen dataclass of
# tunables with defaults; its module owns its meaning.
BEHAVIOUR_SECTIONS = {
    "loop": "robotapp.config:LoopConfig",
    "safety": "robotapp.safety:SafetyConfig",
    "perception": "robotapp.perception.params:PerceptionConfig",
    "guide": "robotapp.guidance.params:GuideConfig",
    "interaction": "robotapp.interaction.params:InteractionConfig",
}
TOP_LEVEL_KEYS = {"name": str, "description": str}


def _load_class(ref: str) -> type:
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class BoardConfig:
    path: str
    name: str
    description: str
    devices: dict[str, DeviceConfig]
    sections: dict[str, Any] = field(default_factory=dict)

    def __getattr__(self, name: str) -> Any:
        # cfg.loop, cfg.safety, cfg.guide ... ; dataclass fields resolve before this is called
        sections = object.__getattribute__(self, "sections")
        if name in sections:
            return sections[name]
        raise AttributeError(name)

    def device(self, role: str) -> DeviceConfig | None:
        return self.devices.get(role)

    def settings(self, role: str) -> Any:
        cfg = self.devices.get(role)
        return None if cfg is None else cfg.settings


def _parse_device(file: str, role: str, table: Any) -> DeviceConfig:
    if not isinstance(table, dict):
        raise ConfigError(file, role, f"expected a table [{role}], got {table!r}")
    driver = table.get("driver")
    if not isinstance(driver, str):
        raise ConfigError(file, f"{role}.driver", f"missing required key (a driver name string), got {driver!r}")
    cls = settings_class(KIND_OF_ROLE[role], driver, file, f"{role}.driver")
    body = {k: v for k, v in table.items() if k != "driver"}
    return DeviceConfig(driver, from_dict(cls, body, file, role))


def parse_board(data: dict, file: str = "<board>") -> BoardConfig:
    devices: dict[str, DeviceConfig] = {}
    sections: dict[str, Any] = {}
    roles = ("clock",) + DEVICE_ROLES
    for key, value in data.items():
        if key in roles:
            devices[key] = _parse_device(file, key, value)
        elif key in BEHAVIOUR_SECTIONS:
            sections[key] = from_dict(_load_class(BEHAVIOUR_SECTIONS[key]), value, file, key)
        elif key in TOP_LEVEL_KEYS:
            if not isinstance(value, TOP_LEVEL_KEYS[key]):
                raise ConfigError(file, key, f"expected a string, got {value!r}")
        else:
            known = ", ".join(list(TOP_LEVEL_KEYS) + list(roles) + list(BEHAVIOUR_SECTIONS))
            raise ConfigError(file, key, f"unknown section or key; known: {known}")
    for role in DEVICE_ROLES:
        if role not in devices and role not in OPTIONAL_ROLES:
            raise ConfigError(file, f"[{role}]", "missing device section (the robot cannot guide without it)")
    for key, ref in BEHAVIOUR_SECTIONS.items():
        if key not in sections:
            sections[key] = _load_class(ref)()
    return BoardConfig(path=file, name=data.get("name", Path(file).stem), description=data.get("description", ""),
                       devices=devices, sections=sections)


def resolve_board_path(name_or_path: str) -> Path:
    """A path, or the name of a shipped board ("sim" -> boards/sim.toml)."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml" or "/" in name_or_path:
        return p
    return BOARDS_DIR / f"{name_or_path}.toml"


def load_board(name_or_path: str | Path) -> BoardConfig:
    path = resolve_board_path(str(name_or_path))
    file = str(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(file, "(file)", f"cannot read the board file: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(file, "(file)", f"expected UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(file, "(syntax)", f"expected valid TOML: {exc}") from None
    return parse_board(data, file)


def replace_section(cfg: BoardConfig, name: str, **changes: Any) -> BoardConfig:
    """A copy of cfg with some tunables of one behaviour section changed (tests, CLI overrides)."""
    sections = dict(cfg.sections)
    sections[name] = dataclasses.replace(sections[name], **changes)
    return dataclasses.replace(cfg, sections=sections)
