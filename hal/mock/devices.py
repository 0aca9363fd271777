"""Mock devices: deterministic, scriptable, with timestamped output histories.

Samples are produced lazily from the clock: a device with rate r delivers, at time t, the
sample of the last period boundary <= t, so a test that advances a virtual clock sees exactly
the samples a real device would have delivered by then. Faults are scheduled windows:
`inject_fault(start_ns, end_ns, exc)` makes every read in the window raise exc, and
`hold(start_ns, end_ns)` freezes the sample (stale data, same seq) during the window.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hal.errors import DeviceError
from hal.interfaces import (BatterySample, CaneSample, CameraInfo, EncoderSample, Frame, GpsFix,
                            GyroSample, HapticPattern, Utterance, PRIORITY_INFO)
from hal.schema import setting
from hal.settings import (BatterySettings, CameraSettings, CaneSettings, DriveSettings, GyroSettings,
                          HapticSettings, SpeechInSettings, SpeechOutSettings, GpsSettings, camera_info)

HISTORY_LEN = 100_000   # bounded: a mock must not grow without limit in a soak run


class History:
    """A bounded, timestamped record of one output: [(t_ns, value), ...]."""

    def __init__(self, maxlen: int = HISTORY_LEN):
        self._items: collections.deque = collections.deque(maxlen=maxlen)

    def append(self, t_ns: int, value: Any) -> None:
        self._items.append((t_ns, value))

    def __iter__(self):
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, i):
        return list(self._items)[i] if isinstance(i, slice) else self._items[i]

    def values(self) -> list:
        return [v for _, v in self._items]

    def between(self, start_ns: int, end_ns: int) -> list:
        return [(t, v) for t, v in self._items if start_ns <= t < end_ns]

    def last(self, default=None):
        return self._items[-1] if self._items else default


class _Scripted:
    """Fault windows and hold (stale) windows on a periodic sample source."""

    role = "device"

    def __init__(self, clock, rate_hz: float):
        self.clock = clock
        self.period_ns = int(round(1e9 / rate_hz))
        self._faults: list[tuple[int, int, DeviceError]] = []
        self._holds: list[tuple[int, int]] = []
        self._start_ns = clock.now_ns()
        self.closed = False

    def inject_fault(self, start_ns: int, end_ns: int, exc: DeviceError | None = None) -> None:
        self._faults.append((start_ns, end_ns, exc or DeviceError(self.role, "injected fault")))

    def hold(self, start_ns: int, end_ns: int) -> None:
        self._holds.append((start_ns, end_ns))

    def _check(self) -> None:
        if self.closed:
            raise DeviceError(self.role, "read after close")
        now = self.clock.now_ns()
        for start, end, exc in self._faults:
            if start <= now < end:
                raise exc

    def _sample_index(self) -> int:
        """Index of the newest sample delivered by now, honouring hold windows."""
        now = self.clock.now_ns()
        for start, end in self._holds:
            if start <= now < end:
                now = start - 1
                break
        return max(0, (now - self._start_ns) // self.period_ns)

    def _sample_t_ns(self, index: int) -> int:
        return self._start_ns + index * self.period_ns

    def close(self) -> None:
        self.closed = True


# ---------------------------------------------------------------- camera

@dataclass(frozen=True)
class MockCameraSettings(CameraSettings):
    drift_px_per_frame: tuple[float, float] = setting((0.0, 0.0), doc="texture translation per frame")
    texture_seed: int = setting(1, ge=0)


def textured_image(height: int, width: int, seed: int) -> np.ndarray:
    """Multi-scale smooth noise (sum of upsampled random octaves): trackable, not white noise."""
    import cv2
    rng = np.random.default_rng(seed)
    acc = np.zeros((height, width), np.float32)
    for octave in range(1, 7):
        cells = 2 ** octave
        small = rng.standard_normal((cells * height // width + 2, cells + 2)).astype(np.float32)
        acc += cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC) / octave
    acc -= acc.min()
    return (acc * (235.0 / max(float(acc.max()), 1e-6)) + 10).astype(np.uint8)


class MockCamera(_Scripted):
    """Delivers the newest frame of a drifting texture, or frames a test injected."""

    def __init__(self, settings: MockCameraSettings, ctx, role: str = "camera"):
        super().__init__(ctx.clock, settings.fps)
        self.role = role
        self.settings = settings
        self._info = camera_info(settings)
        pad = 64
        self._texture = textured_image(settings.height + 2 * pad, settings.width + 2 * pad, settings.texture_seed)
        self._pad = pad
        self._injected: collections.deque = collections.deque(maxlen=8)
        self._cache: Frame | None = None
        rng = np.random.default_rng(settings.texture_seed + 1)
        self._noise = [rng.integers(0, 2, (settings.height, settings.width), dtype=np.uint8) for _ in range(7)]

    @property
    def info(self) -> CameraInfo:
        return self._info

    def inject_frame(self, gray: np.ndarray) -> None:
        """The next frames delivered are these (one per period from now)."""
        self._injected.append(np.ascontiguousarray(gray, dtype=np.uint8))

    def latest(self) -> Frame | None:
        import cv2
        self._check()
        idx = self._sample_index()
        if self._cache is not None and self._cache.seq == idx:
            return self._cache
        if self._injected:
            gray = self._injected.popleft()
        else:
            dx, dy = self.settings.drift_px_per_frame
            ox = int(round(self._pad + (dx * idx) % self._pad))
            oy = int(round(self._pad + (dy * idx) % self._pad))
            h, w = self.settings.height, self.settings.width
            gray = self._texture[oy:oy + h, ox:ox + w].copy()
        # sensor noise of one grey level, as every live camera has (so no two frames are equal)
        gray = cv2.add(gray, self._noise[idx % len(self._noise)])
        self._cache = Frame(t_ns=self._sample_t_ns(idx), seq=idx, gray=gray)
        return self._cache


# ---------------------------------------------------------------- drive

class MockDrive(_Scripted):
    """Ideal wheels: the encoders integrate the commanded wheel speeds exactly."""

    role = "drive"

    def __init__(self, settings: DriveSettings, ctx):
        super().__init__(ctx.clock, 100.0)
        self.settings = settings
        self.commands = History()          # (t_ns, (left_rps, right_rps))
        self._cmd = (0.0, 0.0)
        self._angle = [0.0, 0.0]
        self._t_ns = ctx.clock.now_ns()
        self._seq = 0

    def _integrate(self) -> None:
        now = self.clock.now_ns()
        dt = (now - self._t_ns) / 1e9
        if dt > 0:
            self._angle[0] += self._cmd[0] * dt
            self._angle[1] += self._cmd[1] * dt
            self._t_ns = now

    def set_wheel_velocities(self, left_rps: float, right_rps: float) -> None:
        self._check()
        lim = self.settings.max_wheel_rps
        self._integrate()
        self._cmd = (max(-lim, min(lim, left_rps)), max(-lim, min(lim, right_rps)))
        self.commands.append(self.clock.now_ns(), self._cmd)

    def set_velocity(self, v_mps: float, omega_rps: float) -> None:
        self.set_wheel_velocities(*self.settings.wheel_velocities(v_mps, omega_rps))

    def stop(self) -> None:
        self._integrate()
        self._cmd = (0.0, 0.0)
        self.commands.append(self.clock.now_ns(), self._cmd)

    def read_encoders(self) -> EncoderSample | None:
        self._check()
        idx = self._sample_index()
        if idx != self._seq or self._seq == 0:
            self._integrate()
            self._seq = idx
            self._last = EncoderSample(self._sample_t_ns(idx), idx, self._angle[0], self._angle[1],
                                       self._cmd[0], self._cmd[1])
        return self._last


# ---------------------------------------------------------------- gyro, cane, battery, gps

@dataclass(frozen=True)
class MockGyroSettings(GyroSettings):
    rate_hz: float = setting(100.0, gt=0)
    yaw_rate_rps: float = setting(0.0)


class MockGyro(_Scripted):
    role = "gyro"

    def __init__(self, settings: MockGyroSettings, ctx):
        super().__init__(ctx.clock, settings.rate_hz)
        self.yaw_rate_rps = settings.yaw_rate_rps

    def read(self) -> GyroSample | None:
        self._check()
        idx = self._sample_index()
        # A live MEMS gyro is never bit-for-bit constant: a few LSB of noise (about 1e-4 rad/s).
        yaw = self.yaw_rate_rps + 1e-4 * math.sin(idx * 2.399963)
        return GyroSample(self._sample_t_ns(idx), idx, yaw, (0.0, 0.0, yaw), (0.0, 0.0, 9.81))


@dataclass(frozen=True)
class MockCaneSettings(CaneSettings):
    rate_hz: float = setting(100.0, gt=0)
    grip: bool = setting(True, doc="a hand is on the handle at start")


class MockCane(_Scripted):
    role = "cane"

    def __init__(self, settings: MockCaneSettings, ctx):
        super().__init__(ctx.clock, settings.rate_hz)
        self.upper = False
        self.lower = False
        self.grip = settings.grip
        self._script: list[tuple[int, dict]] = []

    def set_state(self, at_ns: int, **state: bool) -> None:
        """From at_ns on, the given switches (upper, lower, grip) take these values."""
        self._script.append((at_ns, state))
        self._script.sort(key=lambda item: item[0])

    def read(self) -> CaneSample | None:
        self._check()
        now = self.clock.now_ns()
        while self._script and self._script[0][0] <= now:
            for key, value in self._script.pop(0)[1].items():
                setattr(self, key, bool(value))
        idx = self._sample_index()
        return CaneSample(self._sample_t_ns(idx), idx, self.upper, self.lower, self.grip)


@dataclass(frozen=True)
class MockBatterySettings(BatterySettings):
    fraction: float = setting(0.9, ge=0, le=1)
    full_v: float = setting(12.6, gt=0)
    empty_v: float = setting(10.5, gt=0)


class MockBattery(_Scripted):
    role = "battery"

    def __init__(self, settings: MockBatterySettings, ctx):
        super().__init__(ctx.clock, 2.0)
        self.settings = settings
        self.fraction = settings.fraction

    def read(self) -> BatterySample | None:
        self._check()
        idx = self._sample_index()
        s = self.settings
        return BatterySample(self._sample_t_ns(idx), idx, s.empty_v + (s.full_v - s.empty_v) * self.fraction,
                             self.fraction, 1.2)


class MockGps(_Scripted):
    role = "gps"

    def __init__(self, settings: GpsSettings, ctx):
        super().__init__(ctx.clock, 1.0)
        self.fix: tuple[float, float] | None = None

    def read(self) -> GpsFix | None:
        self._check()
        if self.fix is None:
            return None
        idx = self._sample_index()
        return GpsFix(self._sample_t_ns(idx), idx, self.fix[0], self.fix[1], 0.0, 1.0, 1, 8)


# ---------------------------------------------------------------- haptic, speech

class MockHaptic:
    role = "haptic"

    def __init__(self, settings: HapticSettings, ctx):
        self.clock = ctx.clock
        self.levels = History()     # (t_ns, intensity 0..1)
        self.patterns = History()   # (t_ns, pattern name)
        self.closed = False

    def set_intensity(self, level: float) -> None:
        level = min(1.0, max(0.0, float(level)))
        last = self.levels.last()
        if last is None or last[1] != level:
            self.levels.append(self.clock.now_ns(), level)

    def play(self, pattern: HapticPattern) -> None:
        self.patterns.append(self.clock.now_ns(), pattern.name)

    def off(self) -> None:
        self.set_intensity(0.0)

    def close(self) -> None:
        self.off()
        self.closed = True


class MockSpeechOut:
    """Records what was said; 'speaks' for as long as the words take at the set rate."""

    role = "speech_out"

    def __init__(self, settings: SpeechOutSettings, ctx):
        self.clock = ctx.clock
        self.settings = settings
        self.spoken = History()     # (t_ns, (text, priority))
        self.volumes = History()    # (t_ns, volume 0..1)
        self.volume = settings.volume
        self._until_ns = 0
        self._priority = PRIORITY_INFO
        self.closed = False

    def say(self, text: str, priority: int = PRIORITY_INFO) -> None:
        now = self.clock.now_ns()
        words = max(1, len(text.split()))
        self.spoken.append(now, (text, priority))
        self._until_ns = now + int(words * 60e9 / self.settings.rate_wpm) + 200_000_000
        self._priority = priority

    def is_speaking(self) -> bool:
        return self.clock.now_ns() < self._until_ns

    def set_volume(self, level: float) -> None:
        self.volume = min(1.0, max(0.0, float(level)))
        self.volumes.append(self.clock.now_ns(), self.volume)

    def cancel(self) -> None:
        self._until_ns = 0

    def close(self) -> None:
        self.closed = True

    def texts(self) -> list[str]:
        return [text for text, _ in self.spoken.values()]


class MockSpeechIn:
    """Utterances a test scheduled; poll() returns those whose time has come."""

    role = "speech_in"

    def __init__(self, settings: SpeechInSettings, ctx):
        self.clock = ctx.clock
        self._pending: list[tuple[int, str, float]] = []
        self._seq = 0
        self._faults: list[tuple[int, int, DeviceError]] = []
        self.closed = False

    def say(self, at_ns: int, text: str, confidence: float = 0.95) -> None:
        self._pending.append((at_ns, text, confidence))
        self._pending.sort(key=lambda item: item[0])

    def inject_fault(self, start_ns: int, end_ns: int, exc: DeviceError | None = None) -> None:
        self._faults.append((start_ns, end_ns, exc or DeviceError(self.role, "injected fault")))

    def poll(self) -> list[Utterance]:
        now = self.clock.now_ns()
        for start, end, exc in self._faults:
            if start <= now < end:
                raise exc
        out = []
        while self._pending and self._pending[0][0] <= now:
            at, text, conf = self._pending.pop(0)
            self._seq += 1
            out.append(Utterance(at, self._seq, text, conf))
        return out

    def close(self) -> None:
        self.closed = True
