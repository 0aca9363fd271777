"""Tunables of the interaction layer (the [interaction] table of a board file)."""
from __future__ import annotations

from dataclasses import dataclass

from hal.schema import setting


@dataclass(frozen=True)
class InteractionConfig:
    repeat_interval_s: float = setting(4.0, ge=0, doc="the same message is not said again sooner")
