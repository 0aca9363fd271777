"""JSON schemas of the recorded topics (message encoding "json", schema encoding
"jsonschema"), so Foxglove can open a walk: Foxglove's own schemas for images and logs,
ours for the rest (sample schemas are derived from the HAL dataclasses, so they cannot drift).
"""
from __future__ import annotations

import dataclasses
import json
import typing

from hal.interfaces import Utterance
from hal.replay import format as fmt

TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0},
    "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}

# Foxglove's schemas (github.com/foxglove/schemas, schemas/jsonschema), as they define them.
COMPRESSED_IMAGE = {
    "title": "foxglove.CompressedImage", "description": "A compressed image", "type": "object",
    "properties": {
        "timestamp": dict(TIME, description="Timestamp of image"),
        "frame_id": {"type": "string", "description": "Frame of reference for the image."},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format (jpeg, png, webp, avif)"},
    }}
LOG = {
    "title": "foxglove.Log", "description": "A log message", "type": "object",
    "properties": {
        "timestamp": dict(TIME, description="Timestamp of log message"),
        "level": {"title": "foxglove.LogLevel", "description": "Log level", "oneOf": [
            {"title": name, "const": i} for i, name in
            enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    }}

ERROR = {"type": ["object", "null"], "description": "the DeviceError the read raised",
         "properties": {"type": {"type": "string"}, "device": {"type": "string"},
                        "message": {"type": "string"}}}
STATE = {"type": "string", "enum": ["sample", "none", "error"],
         "description": "what the read returned: a sample, nothing yet, or an error"}


def _json_type(tp) -> dict:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType")):
        inner = [a for a in args if a is not type(None)]
        d = _json_type(inner[0])
        t = d["type"]
        return dict(d, type=(t if isinstance(t, list) else [t]) + ["null"])
    if origin is tuple:
        item = args[0] if args else float
        return {"type": "array", "items": _json_type(item)}
    return {"type": {bool: "boolean", int: "integer", float: "number", str: "string"}[tp]}


def dataclass_schema(cls, title: str, description: str) -> dict:
    hints = typing.get_type_hints(cls)
    return {"title": title, "description": description, "type": "object",
            "properties": {f.name: _json_type(hints[f.name]) for f in dataclasses.fields(cls)}}


def state_schema(role: str, cls) -> dict:
    sample = dataclass_schema(cls, cls.__name__, "")
    sample["type"] = ["object", "null"]
    return {"title": f"robotapp.{cls.__name__}State",
            "description": f"what the robot read from its {role} (recorded when it changed)",
            "type": "object",
            "properties": {"state": STATE, "sample": sample, "error": ERROR}}


FRAME_STATE = {
    "title": "robotapp.FrameState", "description": "a camera frame the robot read; its images are on the image topics",
    "type": "object", "properties": {
        "state": STATE, "error": ERROR,
        "sample": {"type": ["object", "null"], "properties": {
            "t_ns": {"type": "integer", "description": "capture time, HAL clock ns"},
            "seq": {"type": "integer"}}},
        "channels": {"type": "array", "items": {"type": "string", "enum": list(fmt.IMAGE_CHANNELS)}}}}
SPEAKING_STATE = {
    "title": "robotapp.SpeakingState", "description": "what speech_out.is_speaking() answered",
    "type": "object", "properties": {
        "state": STATE, "error": ERROR,
        "sample": {"type": ["object", "null"], "properties": {"speaking": {"type": "boolean"}}}}}
SPEECH_IN = {
    "title": "robotapp.SpeechIn", "description": "utterances one poll of speech_in returned",
    "type": "object", "properties": {
        "state": STATE, "error": ERROR,
        "utterances": {"type": "array", "items": dataclass_schema(Utterance, "robotapp.Utterance", "")}}}


def _command(title: str, description: str, actions: list[str], **props) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": {
        "action": {"type": "string", "enum": actions}, "error": ERROR, **props}}


DRIVE_COMMAND = _command(
    "robotapp.DriveCommand", "a command given to the drive", ["set_velocity", "set_wheel_velocities", "stop"],
    v_mps={"type": "number"}, omega_rps={"type": "number"},
    left_rps={"type": "number"}, right_rps={"type": "number"})
HAPTIC_COMMAND = _command(
    "robotapp.HapticCommand", "a command given to the handle's vibration motor", ["set_intensity", "play", "off"],
    level={"type": "number", "minimum": 0, "maximum": 1}, pattern={"type": "string"},
    steps={"type": "array", "items": {"type": "array", "items": {"type": "number"}},
           "description": "(intensity, duration ns) steps"})
SPEECH_OUT = _command(
    "robotapp.SpeechOut", "a message given to the speaker", ["say", "cancel", "set_volume"],
    text={"type": "string"}, priority={"type": "integer", "description": "0 info, 1 navigation, 2 safety"},
    level={"type": "number", "minimum": 0, "maximum": 1})

DECISION = {
    "title": "robotapp.Decision", "description": "one tick: what the robot decided and why",
    "type": "object", "properties": {
        "tick": {"type": "integer"}, "now_ns": {"type": "integer"},
        "overran": {"type": "boolean", "description": "the loop overran before this tick"},
        "mode": {"type": "string", "enum": ["idle", "guiding", "stopped", "fault"]},
        "v_mps": {"type": "number"}, "omega_rps": {"type": "number"}, "reason": {"type": "string"},
        "verdict": {"type": ["string", "null"], "enum": ["go", "slow", "stop", "fault", None]},
        "speed_cap_mps": {"type": ["number", "null"]},
        "causes": {"type": "array", "items": {"type": "string"}},
        "needs_go": {"type": "boolean"}, "wants_guiding": {"type": "boolean"},
        "stop_reason": {"type": "string"}}}
_NUM = {"type": ["number", "null"]}
FLOW = {
    "title": "robotapp.FlowStatistics", "description": "optical flow statistics of one frame",
    "type": "object", "properties": {"frame_seq": {"type": "integer"}, "stats": {
        "type": "object", "additionalProperties": True, "properties": {
            "t_ns": {"type": "integer"}, "flow_method": {"type": "string"}, "n_vectors": {"type": "integer"},
            "median_flow_px": _NUM, "foe_x_px": _NUM, "foe_y_px": _NUM, "foe_source": {"type": "string"},
            "foe_quality": _NUM, "speed_mps": {"type": "number"}, "depth_trusted": {"type": "boolean"},
            "obstacle_points": {"type": "integer"}, "memory_points": {"type": "integer"},
            "min_ttc_s": _NUM, "timings_ms": {"type": "object", "additionalProperties": True}}}}}
HISTOGRAM = {
    "title": "robotapp.SafetyHistogram",
    "description": "the safety histogram of one frame (seed 000 fig. 7): free range per angular column",
    "type": "object", "properties": {"frame_seq": {"type": "integer"}, "fields": {
        "type": "object", "additionalProperties": True, "properties": {
            "column_angle_rad": {"type": "array", "items": {"type": "number"}},
            "column_range_m": {"type": "array", "items": {"type": "number"}},
            "counts": {"type": "array", "items": {"type": "array", "items": {"type": "integer"}},
                       "description": "depth bin x column"},
            "depth_edges_m": {"type": "array", "items": {"type": "number"}},
            "max_range_m": {"type": "number"}}}}}
END = {
    "title": "robotapp.RecordEnd", "description": "the recorder finished this recording",
    "type": "object", "properties": {"clean": {"type": "boolean"}, "ticks": {"type": "integer"},
                                     "dropped": {"type": "integer"}, "reason": {"type": "string"}}}


def schema_for(topic: str) -> dict:
    if "/image" in topic:
        return COMPRESSED_IMAGE
    for role, t in fmt.STATE_TOPICS.items():
        if t == topic:
            if role in ("camera", "ground_camera"):
                return FRAME_STATE
            if role == "speech_out":
                return SPEAKING_STATE
            return state_schema(role, fmt.SAMPLE_CLASSES[role])
    fixed = {fmt.SPEECH_IN_TOPIC: SPEECH_IN, fmt.DRIVE_TOPIC: DRIVE_COMMAND, fmt.HAPTIC_TOPIC: HAPTIC_COMMAND,
             fmt.SPEECH_OUT_TOPIC: SPEECH_OUT, fmt.DECISION_TOPIC: DECISION, fmt.FLOW_TOPIC: FLOW,
             fmt.HISTOGRAM_TOPIC: HISTOGRAM, fmt.EVENTS_TOPIC: LOG, fmt.LOG_TOPIC: LOG, fmt.END_TOPIC: END}
    return fixed[topic]


def schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
