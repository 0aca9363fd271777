"""(v, omega) -> what the wheels can do: acceleration, braking and turn-rate limits, and the
motors' wheel speed limit (both scaled together so the path's curvature is kept)."""
from __future__ import annotations

from hal.settings import DriveSettings


def _toward(current: float, target: float, up: float, down: float) -> float:
    """Step current toward target; `up` bounds growth of |value|, `down` its decrease."""
    if target == current:
        return current
    growing = abs(target) > abs(current) and (target * current >= 0)
    step = up if growing else down
    if target > current:
        return min(target, current + step)
    return max(target, current - step)


class DriveLimiter:
    def __init__(self, gc, drive: DriveSettings):
        self.gc = gc
        self.drive = drive
        self.v_mps = 0.0
        self.omega_rps = 0.0

    def reset(self, v_mps: float = 0.0, omega_rps: float = 0.0) -> None:
        self.v_mps, self.omega_rps = v_mps, omega_rps

    def step(self, v_mps: float, omega_rps: float, dt_s: float) -> tuple[float, float]:
        gc = self.gc
        v_mps = max(-gc.max_speed_mps, min(gc.max_speed_mps, v_mps))
        omega_rps = max(-gc.max_omega_rps, min(gc.max_omega_rps, omega_rps))
        v = _toward(self.v_mps, v_mps, gc.max_accel_mps2 * dt_s, max(gc.max_decel_mps2, gc.max_accel_mps2) * dt_s)
        a = gc.max_alpha_rps2 * dt_s
        w = _toward(self.omega_rps, omega_rps, a, a)
        left, right = self.drive.wheel_velocities(v, w)
        peak = max(abs(left), abs(right))
        if peak > self.drive.max_wheel_rps:
            k = self.drive.max_wheel_rps / peak
            v, w = v * k, w * k
        self.v_mps, self.omega_rps = v, w
        return v, w

    def wheels(self) -> tuple[float, float]:
        return self.drive.wheel_velocities(self.v_mps, self.omega_rps)
