"""Tunables of guidance (the [guide] table of a board file)."""
from __future__ import annotations

from dataclasses import dataclass

from hal.schema import setting


@dataclass(frozen=True)
class GuideConfig:
    max_speed_mps: float = setting(1.2, gt=0, le=2.5, doc="top guiding speed")
    min_speed_mps: float = setting(0.2, ge=0, doc="slowest guiding speed while moving")
    start_speed_mps: float = setting(0.6, gt=0, doc="pace at start, before the cane says otherwise")
    max_accel_mps2: float = setting(0.6, gt=0, doc="linear acceleration limit")
    max_decel_mps2: float = setting(1.5, gt=0, doc="braking limit (stops use the larger)")
    max_omega_rps: float = setting(1.2, gt=0, doc="turn rate limit")
    max_alpha_rps2: float = setting(3.0, gt=0, doc="angular acceleration limit")
    flow_method: str = setting("seed", doc="the flow source of perception: seed | corners | lk")
    autostart: bool = setting(False, doc="start guiding without waiting for 'go'")

    def __post_init__(self):
        if self.flow_method not in ("seed", "corners", "lk"):
            raise ValueError(f"flow_method: expected one of seed, corners, lk, got {self.flow_method!r}")
        if self.min_speed_mps > self.max_speed_mps:
            raise ValueError("min_speed_mps must not exceed max_speed_mps")
