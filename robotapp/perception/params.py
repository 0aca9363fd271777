"""Tunables of perception (the [perception] table of a board file)."""
from __future__ import annotations

from dataclasses import dataclass

from hal.schema import setting


@dataclass(frozen=True)
class PerceptionConfig:
    pass
