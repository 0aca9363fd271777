"""Reads a walk recording back: every segment of it, tolerating a truncated last chunk.

A recording is FILE.mcap plus FILE.001.mcap, FILE.002.mcap, ... when it rotated; naming any
one segment finds the others. A process killed while writing leaves a file without its
summary and with a partial last chunk: reading goes on record by record up to the last
complete one (mcap's stream reader, not the seeking one that needs the footer).
"""
from __future__ import annotations

import base64
import bisect
import json
import logging
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from hal.errors import ConfigError
from hal.replay import format as fmt

log = logging.getLogger("hal.replay")

_STATE_TOPICS = frozenset(fmt.STATE_TOPICS.values())
_SEGMENT = re.compile(r"^(?P<stem>.+?)(?:\.(?P<num>\d{3,}))?\.mcap$")


def segment_files(path: str | Path) -> list[Path]:
    """All segments of the recording that `path` belongs to, oldest first."""
    p = Path(path)
    m = _SEGMENT.match(p.name)
    if not m:
        raise ConfigError(str(p), "(file)", "expected a .mcap recording")
    stem = m.group("stem")
    found = []
    for q in p.parent.glob(f"{glob_escape(stem)}*.mcap"):
        mq = _SEGMENT.match(q.name)
        if mq and mq.group("stem") == stem:
            found.append((int(mq.group("num") or 0), q))
    if not found:
        raise ConfigError(str(p), "(file)", "no such recording")
    return [q for _, q in sorted(found)]


def glob_escape(s: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", s)


@dataclass
class Message:
    topic: str
    log_time: int
    data: dict | None       # None for images (their bytes are in `blob`)
    blob: bytes | None = None


@dataclass
class Recording:
    paths: list[Path]
    meta: dict = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    truncated: list[str] = field(default_factory=list)   # "file: reason" per truncated segment
    first_segment: int | None = None
    end: dict | None = None

    # -------------------------------------------------------------- derived views
    @property
    def complete(self) -> bool:
        """Starts at the beginning of the run (rotation has not deleted the first segment)."""
        return self.first_segment == 0

    @property
    def clean(self) -> bool:
        """The recorder finished it: the outputs after the last tick (the safe stop) are in."""
        return self.end is not None and not self.truncated

    @property
    def dropped(self) -> int:
        return int((self.end or {}).get("dropped", 0))

    def decisions(self) -> list[dict]:
        return [m.data for m in self.messages if m.topic == fmt.DECISION_TOPIC]

    def tick_times(self) -> list[int]:
        return [d["now_ns"] for d in self.decisions()]

    def outputs(self, topics=fmt.CHECKED_TOPICS) -> list[tuple]:
        """(topic, log_time, payload) of the commands the robot gave, in order; for a
        recording that was not finished, only those before its last complete tick."""
        out, upto = [], []
        for m in self.messages:
            if m.topic == fmt.DECISION_TOPIC:
                upto = list(out)
            elif m.topic in topics:
                out.append((m.topic, m.log_time, m.data))
        return out if self.clean else upto

    def states(self, role: str) -> "StateTrack":
        topic = fmt.STATE_TOPICS[role]
        images: dict[tuple[str, int], bytes] = {}
        if role in ("camera", "ground_camera"):
            names = {fmt.image_topic(role, ch): ch for ch in fmt.IMAGE_CHANNELS}
            for m in self.messages:
                if m.topic in names:
                    images[(names[m.topic], m.log_time)] = m.blob
        track = StateTrack()
        for m in self.messages:
            if m.topic == topic:
                track.add(m.log_time, m.data, images)
        return track

    def utterances(self) -> list[tuple[int, dict]]:
        return [(m.log_time, m.data) for m in self.messages if m.topic == fmt.SPEECH_IN_TOPIC]


class StateTrack:
    """(log_time, state) in time order; `at(t)` is the last state logged at or before t."""

    def __init__(self):
        self.times: list[int] = []
        self.states: list[dict] = []

    def add(self, t: int, state: dict, images: dict) -> None:
        if images and state.get("state") == "sample":
            state = dict(state, _images={ch: images.get((ch, t)) for ch in state.get("channels", [])})
        if self.times and t < self.times[-1]:
            i = bisect.bisect_right(self.times, t)
            self.times.insert(i, t)
            self.states.insert(i, state)
        else:
            self.times.append(t)
            self.states.append(state)

    def at(self, t: int) -> tuple[int, dict | None]:
        i = bisect.bisect_right(self.times, t) - 1
        return (i, self.states[i]) if i >= 0 else (-1, None)


def _read_segment(path: Path, rec: Recording, seen: set) -> None:
    from mcap.stream_reader import StreamReader
    from mcap.records import Channel, Message as McapMessage, Metadata

    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata) and record.name == fmt.METADATA_NAME:
                    meta = dict(record.metadata)
                    seg = int(meta.get("segment", "0"))
                    if rec.first_segment is None:
                        rec.first_segment = seg
                        rec.meta = meta
                elif isinstance(record, McapMessage):
                    topic = channels.get(record.channel_id)
                    if topic is None:
                        continue
                    image = "/image" in topic
                    if image or topic in _STATE_TOPICS:
                        # a state (and its images) is repeated at the start of each segment
                        key = (topic, record.log_time, len(record.data), zlib.crc32(record.data))
                        if key in seen:
                            continue
                        seen.add(key)
                    if image:
                        payload = json.loads(record.data)
                        rec.messages.append(Message(topic, record.log_time, None,
                                                    base64.b64decode(payload["data"])))
                    else:
                        data = json.loads(record.data)
                        if topic == fmt.END_TOPIC:
                            rec.end = data
                        rec.messages.append(Message(topic, record.log_time, data))
        except Exception as exc:  # a killed writer: keep everything up to the last whole record
            rec.truncated.append(f"{path.name}: {type(exc).__name__} {exc}".strip())
            log.warning("%s ends early (%s: %s): reading up to its last complete chunk",
                        path, type(exc).__name__, exc)


def load(path: str | Path) -> Recording:
    paths = segment_files(path)
    rec = Recording(paths)
    seen: set = set()
    for p in paths:
        _read_segment(p, rec, seen)
    if rec.meta.get("format") != fmt.FORMAT:
        raise ConfigError(str(path), "(metadata)", f"expected a {fmt.FORMAT} recording, "
                          f"found {rec.meta.get('format')!r}")
    return rec
