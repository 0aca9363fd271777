"""The MCAP side of the recorder: a writer thread, segments with rotation, chunks that reach
the disk.

The loop thread only puts (topic, log_time, payload) on a bounded queue; encoding (PNG,
JSON), compression and disk writes happen on the writer thread. A real-time run never
blocks on the queue (a full queue drops the message and counts it; the count is written at
the end, and `replay --check` refuses a lossy recording); a virtual-clock run (sim, tests,
replay) blocks instead, since it has no deadline to miss.

Chunks: the mcap writer closes a chunk at `chunk_bytes` or, at the latest, every
`flush_every_s` (Writer.flush); each closed chunk is written straight to the file
descriptor (no user-space buffer a SIGKILL could lose) and fsync'ed, so a killed process
leaves a file readable up to its last chunk.

Rotation: a segment that reaches `max_segment_bytes` is finished and the next one starts
(FILE.mcap, FILE.001.mcap, ...); the oldest segments are deleted while the recording (in
directory mode: every recording in that directory) exceeds `max_total_bytes`. Each segment
starts with the metadata and the last state of every input, so it opens on its own.
"""
from __future__ import annotations

import base64
import json
import logging
import os
import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from hal.replay import format as fmt
from robotapp.record.schemas import schema_bytes, schema_for

log = logging.getLogger("robotapp.record")

MiB = 1 << 20


@dataclass(frozen=True)
class RecordOptions:
    max_segment_bytes: int = 256 * MiB
    max_total_bytes: int = 2048 * MiB
    chunk_bytes: int = 512 * 1024
    flush_every_s: float = 1.0
    queue_len: int = 600          # about 20 s of ticks; bounds the memory a slow disk costs
    fsync: bool = True


class _DirectFile:
    """A write-through file for mcap.Writer: every write goes to the fd at once."""

    def __init__(self, path: Path):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o640)
        self.pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
            self.pos += n
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


def segment_path(base: Path, index: int) -> Path:
    return base if index == 0 else base.with_name(f"{base.stem}.{index:03d}{base.suffix}")


_STOP = object()


class McapRecorder:
    """Owns the queue, the writer thread and the segment files of one recording."""

    def __init__(self, base: Path, metadata: dict[str, str], options: RecordOptions, *,
                 blocking: bool, prune_dir: bool = False):
        self.base = base
        self.metadata = metadata
        self.options = options
        self.blocking = blocking
        self.prune_dir = prune_dir
        self.dropped = 0
        self.dropped_logs = 0
        self.segments: list[Path] = []
        self.bytes_written = 0
        self._queue: queue.Queue = queue.Queue(maxsize=options.queue_len)
        self._last_state: dict[str, tuple[int, bytes]] = {}   # topic -> last message (re-emitted per segment)
        self._writer = None
        self._file: _DirectFile | None = None
        self._channels: dict[str, int] = {}
        self._segment = -1
        self._last_flush = time.monotonic()
        self._error: BaseException | None = None
        self._last_drop_log = 0.0
        base.parent.mkdir(parents=True, exist_ok=True)
        self._start_segment()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ loop side
    def put(self, topic: str, log_time: int, payload, *, essential: bool = True) -> None:
        item = (topic, log_time, payload)
        if self.blocking and essential:
            self._queue.put(item)
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            if essential:
                self.dropped += 1
                now = time.monotonic()
                if now - self._last_drop_log > 5.0:
                    self._last_drop_log = now
                    log.warning("recorder falls behind: %d messages dropped so far", self.dropped)
            else:
                self.dropped_logs += 1

    def close(self, end: dict) -> None:
        self._queue.put((fmt.END_TOPIC, end.pop("log_time"), dict(end, dropped=self.dropped)))
        self._queue.put(_STOP)
        self._thread.join()
        if self._error is not None:
            log.error("recording failed: %s", self._error)

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        try:
            while True:
                try:
                    item = self._queue.get(timeout=self.options.flush_every_s)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    self._write(*item)
                if time.monotonic() - self._last_flush >= self.options.flush_every_s:
                    self._flush()
            self._finish_segment()
        except BaseException as exc:   # a full disk must not kill the robot: stop recording, say so
            self._error = exc
            log.error("recorder stopped: %s", exc)
            while True:                # drain so a blocking put never hangs the loop
                if self._queue.get() is _STOP:
                    break

    def _encode(self, topic: str, payload) -> bytes:
        if isinstance(payload, tuple) and payload[0] == "image":
            import cv2
            _, t_ns, role, array = payload
            ok, png = cv2.imencode(".png", array)
            if not ok:
                raise ValueError(f"cannot encode a {array.shape} image of {role} as PNG")
            return json.dumps({"timestamp": fmt.stamp(t_ns), "frame_id": role, "format": "png",
                               "data": base64.b64encode(png.tobytes()).decode()}).encode()
        return json.dumps(payload, separators=(",", ":")).encode()

    def _write(self, topic: str, log_time: int, payload) -> None:
        data = self._encode(topic, payload)
        if topic in _REEMIT:
            self._last_state[topic] = (log_time, data)
        self._add(topic, log_time, data)
        # Rotate only after a non-state message, never between a frame's images and its state.
        if self._file.tell() >= self.options.max_segment_bytes and topic not in _REEMIT:
            self._finish_segment()
            self._start_segment()

    def _add(self, topic: str, log_time: int, data: bytes) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            schema = schema_for(topic)
            sid = self._writer.register_schema(schema["title"], "jsonschema", schema_bytes(schema))
            ch = self._writer.register_channel(topic, "json", sid)
            self._channels[topic] = ch
        self._writer.add_message(ch, log_time=log_time, data=data, publish_time=log_time)

    def _flush(self) -> None:
        self._last_flush = time.monotonic()
        if self._writer is not None:
            self._writer.flush()       # closes the chunk in progress: it is on disk from now on
            if self.options.fsync:
                self._file.fsync()

    def _start_segment(self) -> None:
        from mcap.writer import CompressionType, Writer
        self._segment += 1
        path = segment_path(self.base, self._segment)
        self._file = _DirectFile(path)
        self._writer = Writer(self._file, chunk_size=self.options.chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="robotapp")
        self._channels = {}
        self._writer.add_metadata(fmt.METADATA_NAME, dict(self.metadata, segment=str(self._segment)))
        for topic, (log_time, data) in sorted(self._last_state.items()):
            self._add(topic, log_time, data)
        self.segments.append(path)
        log.info("recording to %s", path)

    def _finish_segment(self) -> None:
        if self._writer is None:
            return
        self._writer.finish()
        if self.options.fsync:
            self._file.fsync()
        self.bytes_written += self._file.tell()
        self._file.close()
        self._writer = None
        self._prune()

    def _prune(self) -> None:
        own = re.compile(re.escape(self.base.stem) + r"(\.\d{3,})?\.mcap$")
        files = []
        for p in self.base.parent.glob("*.mcap"):
            if not (self.prune_dir or own.match(p.name)):
                continue
            try:
                st = p.stat()
            except FileNotFoundError:
                continue
            files.append((st.st_mtime_ns, p, st.st_size))
        files.sort()
        total = sum(size for _, _, size in files)
        current = segment_path(self.base, self._segment + 1)
        for _, p, size in files:
            if total <= self.options.max_total_bytes:
                break
            if p == current:
                continue
            log.info("recording budget %d MiB exceeded: deleting %s", self.options.max_total_bytes // MiB, p)
            p.unlink(missing_ok=True)
            total -= size


# Input states and their images are re-emitted at the start of every segment.
_REEMIT = frozenset(list(fmt.STATE_TOPICS.values()) +
                    [fmt.image_topic(r, ch) for r in ("camera", "ground_camera") for ch in fmt.IMAGE_CHANNELS])
