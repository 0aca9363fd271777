"""A fake Linux sysfs PWM tree in a temporary directory, with the kernel's part played by a
thread: writing N to pwmchipX/export creates pwmN/{period,duty_cycle,enable,polarity}, unexport
removes it. The sysfs rules the kernel enforces with EINVAL (duty_cycle <= period, a period
set before enabling) are checked on every observed state; violations are recorded in
`violations` and the output the motor sees is `history` [(t_s, enabled, period_ns, duty_ns)].
"""
from __future__ import annotations

import os
import shutil
import threading
import time


class FakeSysfsPwm:
    def __init__(self, root: str, chip: int = 0, npwm: int = 2, poll_s: float = 0.001):
        self.root = root
        self.chip_dir = os.path.join(root, f"pwmchip{chip}")
        os.makedirs(self.chip_dir, exist_ok=True)
        for name, text in (("export", ""), ("unexport", ""), ("npwm", f"{npwm}\n")):
            with open(os.path.join(self.chip_dir, name), "w") as f:
                f.write(text)
        self.npwm = npwm
        self.history: list[tuple[float, bool, int, int]] = []
        self.violations: list[str] = []
        self._stop = threading.Event()
        # One poll at a time: a test's own poll() must not see the kernel thread's half-done
        # unexport (the request taken, the directory not yet removed).
        self._lock = threading.Lock()
        self._poll_s = poll_s
        self._thread = threading.Thread(target=self._run, name="fake-sysfs-pwm", daemon=True)
        self._thread.start()

    def _take(self, name: str) -> str:
        path = os.path.join(self.chip_dir, name)
        with open(path) as f:
            text = f.read().strip()
        if text:
            with open(path, "w"):
                pass
        return text

    def poll(self) -> None:
        with self._lock:
            self._poll_locked()

    def _poll_locked(self) -> None:
        exp = self._take("export")
        if exp:
            n = int(exp)
            if n < self.npwm:
                d = os.path.join(self.chip_dir, f"pwm{n}")
                os.makedirs(d, exist_ok=True)
                for name, val in (("period", "0"), ("duty_cycle", "0"), ("enable", "0"), ("polarity", "normal")):
                    with open(os.path.join(d, name), "w") as f:
                        f.write(val + "\n")
            else:
                self.violations.append(f"export {n}: no such channel")
        unexp = self._take("unexport")
        if unexp:
            shutil.rmtree(os.path.join(self.chip_dir, f"pwm{int(unexp)}"), ignore_errors=True)
        for n in range(self.npwm):
            state = self.state(n)
            if state is None:
                continue
            enabled, period, duty = state
            if duty > period and (period > 0 or enabled):
                self.violations.append(f"pwm{n}: duty_cycle {duty} > period {period}")
            if enabled and period == 0:
                self.violations.append(f"pwm{n}: enabled with period 0")
            if not self.history or self.history[-1][1:] != (enabled, period, duty):
                self.history.append((time.monotonic(), enabled, period, duty))

    def state(self, n: int = 0) -> tuple[bool, int, int] | None:
        d = os.path.join(self.chip_dir, f"pwm{n}")
        try:
            vals = {}
            for name in ("enable", "period", "duty_cycle"):
                with open(os.path.join(d, name)) as f:
                    vals[name] = int(f.read().strip() or 0)
        except (OSError, ValueError):
            return None
        return bool(vals["enable"]), vals["period"], vals["duty_cycle"]

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll()
            except (OSError, ValueError):
                pass  # a file mid-write by the backend: look again next poll
            self._stop.wait(self._poll_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
