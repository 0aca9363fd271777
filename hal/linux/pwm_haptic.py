"""Vibration motor on a plain PWM pin (a transistor driving an ERM), through Linux sysfs PWM:
/sys/class/pwm/pwmchipN/{export, pwmM/{period, duty_cycle, enable}} (nanoseconds)."""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

from hal.errors import DeviceDisconnected, DeviceTimeout
from hal.interfaces import HapticPattern
from hal.linux._common import os_error
from hal.linux._haptic import PatternPlayer
from hal.schema import setting
from hal.settings import HapticSettings


@dataclass(frozen=True)
class PwmHapticSettings(HapticSettings):
    sysfs_root: str = setting("/sys/class/pwm", doc="where the pwmchipN directories are")
    chip: int = setting(0, ge=0, doc="pwmchipN (the Pi's hardware PWM with dtoverlay=pwm)")
    channel: int = setting(0, ge=0, doc="pwmM on the chip (0 = GPIO18 with the default overlay)")
    frequency_hz: float = setting(200.0, gt=1, le=100_000, doc="PWM frequency; ERMs like 100-1000 Hz")
    min_duty: float = setting(0.25, ge=0, lt=1, doc="duty below which the motor stalls; level 0+ maps here")
    export_timeout_s: float = setting(2.0, gt=0, doc="wait for udev to make the exported channel writable")


class PwmHaptic:
    role = "haptic"

    def __init__(self, settings: PwmHapticSettings, ctx):
        self.settings = settings
        self.clock = ctx.clock
        self._lock = threading.Lock()
        self.chip_dir = os.path.join(settings.sysfs_root, f"pwmchip{settings.chip}")
        self.dir = os.path.join(self.chip_dir, f"pwm{settings.channel}")
        self.period_ns = int(round(1e9 / settings.frequency_hz))
        self._duty_ns = None
        self._export()
        self._write("duty_cycle", 0)                 # duty first: the kernel refuses period < duty
        self._write("period", self.period_ns)
        self._write("enable", 1)
        self._player = PatternPlayer(ctx.clock, self._level)

    def _export(self) -> None:
        if not os.path.isdir(self.chip_dir):
            raise DeviceDisconnected(self.role, f"{self.chip_dir} not found (enable the PWM overlay)")
        if not os.path.isdir(self.dir):
            try:
                with open(os.path.join(self.chip_dir, "export"), "w") as f:
                    f.write(str(self.settings.channel))
            except OSError as exc:
                raise os_error(self.role, exc, f"export channel {self.settings.channel}") from exc
        deadline = time.monotonic() + self.settings.export_timeout_s
        # the kernel creates pwmM at once; udev then fixes its permissions, so wait for writable
        while not (os.path.isdir(self.dir) and os.access(os.path.join(self.dir, "enable"), os.W_OK)):
            if time.monotonic() > deadline:
                raise DeviceTimeout(self.role, f"{self.dir} did not appear writable after export")
            time.sleep(0.005)

    def _write(self, name: str, value: int) -> None:
        path = os.path.join(self.dir, name)
        try:
            with open(path, "w") as f:
                f.write(str(value))
        except OSError as exc:
            raise os_error(self.role, exc, f"write {path}") from exc

    def _level(self, level: float) -> None:
        level = min(1.0, max(0.0, float(level)))
        duty = 0.0 if level == 0 else self.settings.min_duty + (1 - self.settings.min_duty) * level
        duty_ns = int(round(duty * self.period_ns))
        with self._lock:
            if duty_ns != self._duty_ns:
                self._write("duty_cycle", duty_ns)
                self._duty_ns = duty_ns

    def set_intensity(self, level: float) -> None:
        self._player.raise_error()
        self._player.cancel()
        self._level(level)

    def play(self, pattern: HapticPattern) -> None:
        self._player.raise_error()
        self._player.start(pattern)

    def off(self) -> None:
        self._player.cancel()
        self._level(0.0)

    def probe(self) -> dict:
        with open(os.path.join(self.dir, "period")) as f:
            period = int(f.read().strip())
        return {"pwm": self.dir, "period_ns": period, "frequency_hz": round(1e9 / period, 1)}

    def close(self) -> None:
        self._player.close()
        try:
            self._level(0.0)
            self._write("enable", 0)
        finally:
            try:
                with open(os.path.join(self.chip_dir, "unexport"), "w") as f:
                    f.write(str(self.settings.channel))
            except OSError:
                pass  # already unexported: nothing holds the channel
