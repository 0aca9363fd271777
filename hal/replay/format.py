"""The walk recording (MCAP, JSON messages): topic names and the codec of HAL samples.

Written by robotapp.record, read back here by the replay backend, so both sides share one
definition. Every input device is recorded as a *state*: a message whenever what the robot
read changed (a new sample, "none", or a DeviceError), logged at the tick time it was first
read. A replay device returns, at time t, the last state logged at or before t; ticks run at
the recorded tick times, so the robot reads exactly what it read on the walk.
"""
from __future__ import annotations

import dataclasses
import typing

from hal import errors as hal_errors
from hal.interfaces import BatterySample, CaneSample, EncoderSample, GpsFix, GyroSample, Utterance

FORMAT = "robotapp-walk/1"
METADATA_NAME = "robotapp"

# Input state topics, by HAL role.
STATE_TOPICS = {
    "camera": "/camera/frame",
    "ground_camera": "/ground_camera/frame",
    "drive": "/drive/encoders",
    "gyro": "/gyro",
    "cane": "/cane",
    "gps": "/gps",
    "battery": "/battery",
    "speech_out": "/speech/speaking",
}
SPEECH_IN_TOPIC = "/speech/in"
SAMPLE_CLASSES = {"drive": EncoderSample, "gyro": GyroSample, "cane": CaneSample, "gps": GpsFix,
                  "battery": BatterySample}
# Frame arrays recorded as lossless PNG (foxglove.CompressedImage), one topic each.
IMAGE_CHANNELS = ("gray", "color", "right_gray")


def image_topic(role: str, channel: str) -> str:
    return f"/{role}/image" if channel == "gray" else f"/{role}/image_{channel}"


# Outputs: what the robot commanded. --check compares these.
DRIVE_TOPIC = "/drive/command"
HAPTIC_TOPIC = "/haptic/command"
SPEECH_OUT_TOPIC = "/speech/out"
OUTPUT_TOPICS = (DRIVE_TOPIC, HAPTIC_TOPIC, SPEECH_OUT_TOPIC)
CHECKED_TOPICS = (DRIVE_TOPIC, SPEECH_OUT_TOPIC)

DECISION_TOPIC = "/robot/decision"     # one per tick: the replay's schedule
FLOW_TOPIC = "/perception/flow"
HISTOGRAM_TOPIC = "/perception/safety_histogram"
EVENTS_TOPIC = "/events"
LOG_TOPIC = "/log"
END_TOPIC = "/record/end"


def _plain(value):
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def encode_sample(sample) -> dict:
    return {f.name: _plain(getattr(sample, f.name)) for f in dataclasses.fields(sample)}


def decode_sample(cls, data: dict):
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        v = data.get(f.name)
        if isinstance(v, list):
            v = tuple(v)
        elif isinstance(v, int) and not isinstance(v, bool) and hints[f.name] is float:
            v = float(v)
        kwargs[f.name] = v
    return cls(**kwargs)


def encode_utterance(u: Utterance) -> dict:
    return encode_sample(u)


def decode_utterance(d: dict) -> Utterance:
    return decode_sample(Utterance, d)


def encode_error(exc: BaseException) -> dict:
    return {"type": type(exc).__name__, "device": getattr(exc, "device", ""),
            "message": getattr(exc, "message", str(exc))}


def decode_error(d: dict) -> hal_errors.DeviceError:
    cls = getattr(hal_errors, d.get("type", ""), None)
    if not (isinstance(cls, type) and issubclass(cls, hal_errors.DeviceError)):
        cls = hal_errors.DeviceError
    return cls(d.get("device", ""), d.get("message", ""))


def stamp(t_ns: int) -> dict:
    """Foxglove time from nanoseconds, exactly."""
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _num(v):
    # numpy scalars (float32, int64) are not JSON; float()/int() convert them exactly
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, (list, tuple)):
        return [_num(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (int, float)):
        return v.item()
    return v


def output_payload(action: str, error: BaseException | None = None, **args) -> dict:
    """One command given to an output device, as recorded and as compared by --check."""
    d = {"action": action, **{k: _num(v) for k, v in args.items()}}
    if error is not None:
        d["error"] = encode_error(error)
    return d


def pattern_args(pattern) -> dict:
    return {"pattern": pattern.name, "steps": [[float(a), int(b)] for a, b in pattern.steps]}
