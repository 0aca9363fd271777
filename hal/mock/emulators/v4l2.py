"""A V4L2 capture device behind the cv2.VideoCapture API, to inject into V4L2Camera.

It behaves like a UVC camera through OpenCV's V4L2 backend: a list of modes (FOURCC, width,
height, max fps); set() of FOURCC/size negotiates to the closest mode the camera has (the
driver adjusts, it does not refuse), get() returns what was negotiated; read() waits for the
next frame period (the camera's clock, real time) and returns a BGR image of a drifting
texture; a manual exposure darkens or brightens it. unplug() makes reads fail (OpenCV returns
False) and reopening fail until replug().
"""
from __future__ import annotations

import threading
import time

import numpy as np

CAP_PROP_FRAME_WIDTH, CAP_PROP_FRAME_HEIGHT, CAP_PROP_FPS, CAP_PROP_FOURCC = 3, 4, 5, 6
CAP_PROP_EXPOSURE, CAP_PROP_BUFFERSIZE, CAP_PROP_AUTO_EXPOSURE = 15, 38, 21


def fourcc(code: str) -> int:
    return sum(ord(c) << (8 * i) for i, c in enumerate(code))


DEFAULT_MODES = (("MJPG", 640, 480, 30.0), ("MJPG", 320, 240, 30.0), ("MJPG", 1280, 480, 30.0),
                 ("MJPG", 640, 240, 30.0), ("YUYV", 640, 480, 30.0), ("YUYV", 320, 240, 30.0))


class FakeV4L2Device:
    """One camera; open() is the capture_factory: open(dev, api) -> capture."""

    def __init__(self, path: str = "/dev/video0", modes=DEFAULT_MODES, seed: int = 3):
        self.path = path
        self.modes = list(modes)
        self.plugged = True
        self.frames_served = 0
        self.opens = 0
        rng = np.random.default_rng(seed)
        import cv2
        small = rng.integers(0, 255, (60, 80), dtype=np.uint8)
        self.texture = cv2.resize(small, (1600, 1200), interpolation=cv2.INTER_CUBIC)
        self.captures: list["FakeCapture"] = []

    def open(self, dev, api=None) -> "FakeCapture":
        self.opens += 1
        cap = FakeCapture(self, opened=self.plugged and dev == self.path)
        self.captures.append(cap)
        return cap

    def unplug(self) -> None:
        self.plugged = False

    def replug(self) -> None:
        self.plugged = True


class FakeCapture:
    def __init__(self, device: FakeV4L2Device, opened: bool):
        self.device = device
        self._opened = opened
        self.mode = device.modes[0]
        self.auto_exposure = 3
        self.exposure = 166.0          # 16.6 ms, in 100 us units
        self.buffers = 4
        self._next_t = time.monotonic()
        self._lock = threading.Lock()
        self.fps = self.mode[3]

    def isOpened(self) -> bool:
        return self._opened

    def _negotiate(self, fmt: str, w: int, h: int) -> None:
        same_fmt = [m for m in self.device.modes if m[0] == fmt] or self.device.modes
        self.mode = min(same_fmt, key=lambda m: abs(m[1] - w) + abs(m[2] - h))
        self.fps = min(self.fps, self.mode[3])

    def set(self, prop: int, value: float) -> bool:
        if not self._opened:
            return False
        fmt, w, h, max_fps = self.mode
        if prop == CAP_PROP_FOURCC:
            code = int(value)
            self._negotiate("".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)), w, h)
        elif prop == CAP_PROP_FRAME_WIDTH:
            self._negotiate(fmt, int(value), h)
        elif prop == CAP_PROP_FRAME_HEIGHT:
            self._negotiate(fmt, w, int(value))
        elif prop == CAP_PROP_FPS:
            self.fps = min(float(value), self.mode[3])
        elif prop == CAP_PROP_AUTO_EXPOSURE:
            self.auto_exposure = int(value)
        elif prop == CAP_PROP_EXPOSURE:
            if self.auto_exposure != 1:
                return False           # V4L2 refuses exposure_time_absolute while auto exposure is on
            self.exposure = float(value)
        elif prop == CAP_PROP_BUFFERSIZE:
            self.buffers = int(value)
        else:
            return False
        return True

    def get(self, prop: int) -> float:
        if not self._opened:
            return 0.0
        return {CAP_PROP_FRAME_WIDTH: float(self.mode[1]), CAP_PROP_FRAME_HEIGHT: float(self.mode[2]),
                CAP_PROP_FPS: float(self.fps), CAP_PROP_FOURCC: float(fourcc(self.mode[0])),
                CAP_PROP_AUTO_EXPOSURE: float(self.auto_exposure), CAP_PROP_EXPOSURE: self.exposure,
                CAP_PROP_BUFFERSIZE: float(self.buffers)}.get(prop, -1.0)

    def read(self):
        if not self._opened or not self.device.plugged:
            time.sleep(0.005)          # the driver's select() timing out, shortened
            return False, None
        now = time.monotonic()
        if self._next_t > now:
            time.sleep(self._next_t - now)
        self._next_t = max(self._next_t, now) + 1.0 / self.fps
        n = self.device.frames_served
        self.device.frames_served += 1
        _, w, h, _ = self.mode
        ox, oy = (n * 2) % 200, (n // 3) % 100
        gray = self.device.texture[oy:oy + h, ox:ox + w]
        if gray.shape != (h, w):
            gray = np.resize(gray, (h, w))
        gain = 1.0 if self.auto_exposure != 1 else min(3.0, self.exposure / 166.0)
        gray = np.clip(gray.astype(np.float32) * gain, 0, 255).astype(np.uint8)
        return True, np.repeat(gray[:, :, None], 3, axis=2)

    def release(self) -> None:
        self._opened = False
