"""Replay devices: deliver a recording's samples at their recorded times on a virtual clock.

The clock jumps from one recorded tick time to the next at each sleep, so the loop ticks
exactly when it ticked on the walk; an input device returns the last state the robot read
at or before now (a sample, None, or the recorded DeviceError raised again). Output devices
keep every command in one ordered list (ctx.shared["replay_outputs"]), encoded as the
recorder encodes them, for `robotapp replay --check` to compare; a command whose recorded
twin failed fails the same way, so error handling replays too.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from hal.errors import ConfigError
from hal.interfaces import CameraInfo, Frame, HapticPattern, PRIORITY_INFO
from hal.replay import format as fmt
from hal.replay.reader import Recording, load

log = logging.getLogger("hal.replay")


def recording_for(settings, ctx) -> Recording:
    """The recording the caller passed (options["recording"]) or the board's `file`, loaded once."""
    rec = ctx.options.get("recording")
    if rec is not None:
        return rec
    cache = ctx.shared.setdefault("replay_recordings", {})
    file = getattr(settings, "file", "")
    if not file:
        raise ConfigError(ctx.board_path, "file", "a replay device needs the recording: file = \"walk.mcap\"")
    path = Path(file)
    if not path.is_absolute():
        path = Path(ctx.board_path).parent / path
    key = str(path.resolve())
    if key not in cache:
        cache[key] = load(path)
    return cache[key]


def _outputs(ctx) -> list:
    return ctx.shared.setdefault("replay_outputs", [])


class ReplayClock:
    """Virtual time that advances only to the recorded tick times, one per sleep."""

    def __init__(self, settings=None, ctx=None, recording: Recording | None = None):
        rec = recording if recording is not None else recording_for(settings, ctx)
        self.ticks = rec.tick_times()
        self._now_ns = int(rec.meta.get("start_ns", self.ticks[0] if self.ticks else 0))
        self._next = 0
        self._listeners = []

    @property
    def ticks_left(self) -> int:
        return len(self.ticks) - self._next

    def now_ns(self) -> int:
        return self._now_ns

    def on_advance(self, fn) -> None:
        self._listeners.append(fn)

    def sleep_until_ns(self, t_ns: int) -> None:
        # The loop's own deadline is ignored while recorded ticks remain: the walk's tick
        # times (jitter, skipped deadlines and all) are the schedule.
        if self._next < len(self.ticks):
            target = self.ticks[self._next]
            self._next += 1
        else:
            target = t_ns
        if target > self._now_ns:
            self._now_ns = target
            for fn in self._listeners:
                fn(target)


class _ReplayInput:
    role = "device"

    def __init__(self, settings, ctx, role: str | None = None):
        self.role = role or self.role
        self.clock = ctx.clock
        self.recording = recording_for(settings, ctx)
        self._track = self.recording.states(self.role)
        self._cache: tuple[int, object] = (-2, None)
        self.closed = False

    def _state(self):
        if self.closed:
            from hal.errors import DeviceError
            raise DeviceError(self.role, "read after close")
        i, state = self._track.at(self.clock.now_ns())
        if state is None or state["state"] == "none":
            return None
        if state["state"] == "error":
            raise fmt.decode_error(state["error"])
        if self._cache[0] != i:
            self._cache = (i, self._decode(state))
        return self._cache[1]

    def _decode(self, state):
        return fmt.decode_sample(fmt.SAMPLE_CLASSES[self.role], state["sample"])

    def close(self) -> None:
        self.closed = True


class _ReplayOutput:
    """Commands go to the shared output list; the n-th command of a kind raises the recorded
    error when its recorded twin did."""

    topic = ""

    def _init_outputs(self, ctx) -> None:
        self._out = _outputs(ctx)
        self._clock = ctx.clock
        self._recorded = [p for t, _lt, p in self.recording.outputs(fmt.OUTPUT_TOPICS) if t == self.topic]
        self._n = 0

    def _command(self, action: str, **args) -> None:
        recorded = self._recorded[self._n] if self._n < len(self._recorded) else None
        self._n += 1
        error = fmt.decode_error(recorded["error"]) if recorded and "error" in recorded else None
        self._out.append((self.topic, self._clock.now_ns(), fmt.output_payload(action, error=error, **args)))
        if error is not None:
            raise error


class ReplayCamera(_ReplayInput):
    role = "camera"

    def __init__(self, settings, ctx, role: str = "camera"):
        super().__init__(settings, ctx, role)
        raw = self.recording.meta.get(f"{self.role}_info")
        if raw is None:
            raise ConfigError(ctx.board_path, self.role, "the recording has no camera info for this role")
        d = json.loads(raw)
        d["distortion"] = tuple(d.get("distortion", ()))
        self._info = CameraInfo(**d)

    @property
    def info(self) -> CameraInfo:
        return self._info

    def latest(self) -> Frame | None:
        return self._state()

    def _decode(self, state) -> Frame:
        import cv2
        arrays = {}
        for ch, blob in state["_images"].items():
            if blob is None:
                from hal.errors import DeviceBadData
                raise DeviceBadData(self.role, f"recording lacks the {ch} image of frame {state['sample']['seq']}")
            arrays[ch] = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
        s = state["sample"]
        return Frame(t_ns=s["t_ns"], seq=s["seq"], gray=arrays["gray"], color=arrays.get("color"),
                     right_gray=arrays.get("right_gray"))


class ReplayDrive(_ReplayInput, _ReplayOutput):
    role = "drive"
    topic = fmt.DRIVE_TOPIC

    def __init__(self, settings, ctx):
        super().__init__(settings, ctx)
        self.settings = settings
        self._init_outputs(ctx)

    def read_encoders(self):
        return self._state()

    def set_wheel_velocities(self, left_rps: float, right_rps: float) -> None:
        self._command("set_wheel_velocities", left_rps=left_rps, right_rps=right_rps)

    def set_velocity(self, v_mps: float, omega_rps: float) -> None:
        self._command("set_velocity", v_mps=v_mps, omega_rps=omega_rps)

    def stop(self) -> None:
        self._command("stop")


class ReplayGyro(_ReplayInput):
    role = "gyro"

    def read(self):
        return self._state()


class ReplayCane(_ReplayInput):
    role = "cane"

    def read(self):
        return self._state()


class ReplayGps(_ReplayInput):
    role = "gps"

    def read(self):
        return self._state()


class ReplayBattery(_ReplayInput):
    role = "battery"

    def read(self):
        return self._state()


class ReplayHaptic(_ReplayOutput):
    role = "haptic"
    topic = fmt.HAPTIC_TOPIC

    def __init__(self, settings, ctx):
        self.recording = recording_for(settings, ctx)
        self._init_outputs(ctx)
        self.closed = False

    def set_intensity(self, level: float) -> None:
        self._command("set_intensity", level=level)

    def play(self, pattern: HapticPattern) -> None:
        self._command("play", **fmt.pattern_args(pattern))

    def off(self) -> None:
        self._command("off")

    def close(self) -> None:
        self.closed = True


class ReplaySpeechOut(_ReplayInput, _ReplayOutput):
    """is_speaking() is an input (the recorded answers); say and cancel are outputs."""

    role = "speech_out"
    topic = fmt.SPEECH_OUT_TOPIC

    def __init__(self, settings, ctx):
        super().__init__(settings, ctx)
        self._init_outputs(ctx)

    def _decode(self, state):
        return bool(state["sample"]["speaking"])

    def is_speaking(self) -> bool:
        return bool(self._state())

    def say(self, text: str, priority: int = PRIORITY_INFO) -> None:
        self._command("say", text=text, priority=priority)

    def cancel(self) -> None:
        self._command("cancel")

    def set_volume(self, level: float) -> None:
        self._command("set_volume", level=level)

    def texts(self) -> list[str]:
        return [p["text"] for t, _lt, p in self._out if t == self.topic and p["action"] == "say"]


class ReplaySpeechIn:
    """Each recorded poll result is returned once, by the first poll at or after its time."""

    role = "speech_in"

    def __init__(self, settings, ctx):
        self.clock = ctx.clock
        self._polls = recording_for(settings, ctx).utterances()
        self._next = 0
        self.closed = False

    def poll(self):
        now = self.clock.now_ns()
        out = []
        while self._next < len(self._polls) and self._polls[self._next][0] <= now:
            data = self._polls[self._next][1]
            self._next += 1
            if data["state"] == "error":
                raise fmt.decode_error(data["error"])
            out.extend(fmt.decode_utterance(u) for u in data["utterances"])
        return out

    def close(self) -> None:
        self.closed = True
