"""The framed protocol between the robot's process and its recogniser child (decoder_child).

A frame is one kind byte, a big-endian uint32 payload length and the payload. The parent
side reads and writes with deadlines (a hung child must never block a thread forever);
the child side blocks, it has nothing else to do.

Kinds, parent -> child: C configure (JSON {"phrases", "tuning"}), D decode (uint64 id + 16 kHz
int16 PCM), Q quit. Child -> parent: K configured, R result (JSON {"id", "text",
"confidence", "cpu_s"}), X error (JSON {"kind": "value" | "error", "message"}).
"""
from __future__ import annotations

import os
import select
import struct
import time

HEADER = struct.Struct(">cI")
MAX_PAYLOAD_BYTES = 64 << 20        # a corrupt length must not make us allocate gigabytes
ID = struct.Struct(">Q")


def pack(kind: bytes, payload: bytes = b"") -> bytes:
    return HEADER.pack(kind, len(payload)) + payload


class FrameTimeout(Exception):
    """The other side did not read or write a whole frame before the deadline."""


class FrameError(Exception):
    """The other side closed its pipe or sent something that is not a frame."""


def write_all(fd: int, data: bytes, deadline_s: float) -> None:
    """Write all of data to a non-blocking fd before time.monotonic() reaches deadline_s."""
    view = memoryview(data)
    while view:
        left = deadline_s - time.monotonic()
        if left <= 0:
            raise FrameTimeout("write timed out")
        _, ready, _ = select.select([], [fd], [], left)
        if not ready:
            continue
        try:
            n = os.write(fd, view)
        except BlockingIOError:
            continue
        except (BrokenPipeError, OSError) as exc:
            raise FrameError(f"pipe closed ({exc})") from None
        view = view[n:]


class FrameReader:
    """Frames from a non-blocking fd, each before a deadline (time.monotonic seconds)."""

    def __init__(self, fd: int):
        self.fd = fd
        self._buf = bytearray()

    def _fill(self, n: int, deadline_s: float) -> None:
        while len(self._buf) < n:
            left = deadline_s - time.monotonic()
            if left <= 0:
                raise FrameTimeout("read timed out")
            ready, _, _ = select.select([self.fd], [], [], left)
            if not ready:
                continue
            try:
                chunk = os.read(self.fd, max(65536, n - len(self._buf)))
            except BlockingIOError:
                continue
            except OSError as exc:
                raise FrameError(f"pipe closed ({exc})") from None
            if not chunk:
                raise FrameError("pipe closed (end of file)")
            self._buf += chunk

    def read(self, deadline_s: float) -> tuple[bytes, bytes]:
        self._fill(HEADER.size, deadline_s)
        kind, length = HEADER.unpack_from(self._buf)
        if length > MAX_PAYLOAD_BYTES:
            raise FrameError(f"frame of {length} bytes")
        self._fill(HEADER.size + length, deadline_s)
        payload = bytes(self._buf[HEADER.size:HEADER.size + length])
        del self._buf[:HEADER.size + length]
        return kind, payload


def read_blocking(f) -> tuple[bytes, bytes] | None:
    """One frame from a blocking binary file; None at end of file."""
    head = _read_exact(f, HEADER.size)
    if head is None:
        return None
    kind, length = HEADER.unpack(head)
    if length > MAX_PAYLOAD_BYTES:
        raise FrameError(f"frame of {length} bytes")
    payload = _read_exact(f, length)
    if payload is None:
        raise FrameError("pipe closed inside a frame")
    return kind, payload


def _read_exact(f, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = f.read(n - len(buf))
        if not chunk:
            return None      # end of file (a partial frame counts as the end too)
        buf += chunk
    return bytes(buf)
