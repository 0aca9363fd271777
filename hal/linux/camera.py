"""Camera: a V4L2 device (USB UVC camera) through cv2.VideoCapture(dev, cv2.CAP_V4L2).

A capture thread reads frames as they come and keeps only the newest (with the HAL-clock time
it was read and a sequence number); latest() never waits. A device that stops giving frames
is DeviceDisconnected for the loop while the thread reopens it with backoff. A side-by-side
stereo camera (stereo = true) delivers 2*width x height; the halves are the left and right
images. Tests inject a capture object through `capture_factory` (hal.mock.emulators.v4l2).
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Literal

from hal.errors import DeviceBadData, DeviceDisconnected, DeviceError
from hal.interfaces import CameraInfo, Frame
from hal.backoff import Backoff
from hal.linux._common import Newest
from hal.schema import setting
from hal.settings import CameraSettings, camera_info

log = logging.getLogger("hal.linux.camera")


@dataclass(frozen=True)
class V4L2CameraSettings(CameraSettings):
    device: str = setting("/dev/video0", doc="V4L2 device (a /dev/v4l/by-id/... path survives re-plugging)")
    pixel_format: Literal["MJPG", "YUYV"] = setting("MJPG", doc="MJPG for high rates over USB 2, YUYV uncompressed")
    capture_width: int | None = setting(None, ge=16, le=8192, doc="size asked of the camera; frames are resized to width x height")
    capture_height: int | None = setting(None, ge=16, le=8192)
    exposure_us: float | None = setting(None, gt=0, le=1_000_000, doc="manual exposure; none = the camera's auto exposure")
    max_failed_reads: int = setting(5, ge=1, doc="failed reads in a row that mean the camera is gone")
    keep_color: bool = setting(False, doc="also deliver the BGR image")


class V4L2Camera:
    def __init__(self, settings: V4L2CameraSettings, ctx, role: str = "camera", capture_factory=None):
        import cv2
        self._cv2 = cv2
        self.role = role
        self.settings = settings
        self.clock = ctx.clock
        self._info = camera_info(settings)
        self._factory = capture_factory or (lambda dev, api: cv2.VideoCapture(dev, api))
        self._slot = Newest()
        self._seq = 0
        self.negotiated: dict = {}
        self.reopens = 0
        self._cap = self._open()          # the first open fails the board loudly
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{role}-capture", daemon=True)
        self._thread.start()

    @property
    def info(self) -> CameraInfo:
        return self._info

    def _want_size(self) -> tuple[int, int]:
        s = self.settings
        w = s.capture_width or s.width * (2 if s.stereo else 1)
        h = s.capture_height or s.height
        return w, h

    def _open(self):
        cv2, s = self._cv2, self.settings
        cap = self._factory(s.device, cv2.CAP_V4L2)
        if cap is None or not cap.isOpened():
            raise DeviceDisconnected(self.role, f"cannot open {s.device}")
        w, h = self._want_size()
        # FOURCC before the size: the driver picks sizes per format
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*s.pixel_format))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
        cap.set(cv2.CAP_PROP_FPS, s.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)           # fewer driver buffers: a fresher newest frame
        if s.exposure_us is None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 3)     # V4L2_EXPOSURE_APERTURE_PRIORITY (auto)
        else:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)     # V4L2_EXPOSURE_MANUAL
            cap.set(cv2.CAP_PROP_EXPOSURE, s.exposure_us / 100.0)   # exposure_time_absolute: 100 us units
        got_w, got_h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        code = int(cap.get(cv2.CAP_PROP_FOURCC))
        fourcc = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
        self.negotiated = {"device": s.device, "fourcc": fourcc, "width": got_w, "height": got_h,
                           "fps": cap.get(cv2.CAP_PROP_FPS)}
        if (got_w, got_h) != (w, h) or fourcc != s.pixel_format:
            cap.release()
            raise DeviceBadData(self.role, f"{s.device} gives {fourcc} {got_w}x{got_h}, the board asks "
                                           f"{s.pixel_format} {w}x{h}; pick a mode `v4l2-ctl --list-formats-ext` lists")
        return cap

    def _convert(self, image) -> Frame:
        cv2, s = self._cv2, self.settings
        t_ns = self.clock.now_ns()
        if image is None or image.ndim not in (2, 3):
            raise DeviceBadData(self.role, "capture returned no image")
        full_w = s.width * (2 if s.stereo else 1)
        if image.shape[1] != full_w or image.shape[0] != s.height:
            image = cv2.resize(image, (full_w, s.height), interpolation=cv2.INTER_AREA)
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        color = image if (s.keep_color and image.ndim == 3) else None
        right = None
        if s.stereo:
            gray, right = gray[:, :s.width].copy(), gray[:, s.width:].copy()
            if color is not None:
                color = color[:, :s.width].copy()
        self._seq += 1
        return Frame(t_ns, self._seq, gray, color, right)

    def _run(self) -> None:
        backoff = Backoff()
        failed = 0
        while not self._stop.is_set():
            if self._cap is None:
                if self._stop.wait(backoff.failed()):
                    return
                try:
                    self._cap = self._open()
                    self.reopens += 1
                    log.info("%s reopened %s", self.role, self.settings.device)
                except DeviceError as exc:
                    self._slot.fail(exc)
                    continue
            try:
                ok, image = self._cap.read()
            except Exception as exc:   # cv2.error from the driver
                ok, image = False, None
                log.debug("%s read: %s", self.role, exc)
            if ok and image is not None:
                failed = 0
                backoff.reset()
                try:
                    self._slot.put(self._convert(image))
                except DeviceError as exc:
                    self._slot.fail(exc)
                continue
            failed += 1
            if failed >= self.settings.max_failed_reads or not self._cap.isOpened():
                self._slot.fail(DeviceDisconnected(self.role, f"{self.settings.device}: no frames ({failed} failed reads)"))
                self._cap.release()
                self._cap = None
                failed = 0

    def latest(self) -> Frame | None:
        return self._slot.get()

    def probe(self) -> dict:
        return dict(self.negotiated, stereo=self.settings.stereo)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._cap is not None:
            self._cap.release()
            self._cap = None
