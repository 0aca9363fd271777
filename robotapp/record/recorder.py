"""Records a walk: what the robot read from every device, what it commanded, and what it
decided each tick.

Inputs and outputs are caught at the HAL boundary: `attach` wraps each device of the Hal in
a recording proxy (the robot looks its devices up on the Hal at every call, so wrapping in
place works after the App is built). An input is recorded when what the robot read changed
(the replay needs exactly those reads, errors included), logged at the tick's time; an
output is recorded at every call. An after_tick hook adds the decision, the perception
statistics and the robot's events.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from hal.clocks import MonotonicClock
from hal.errors import DeviceError
from hal.replay import format as fmt
from robotapp.record.writer import McapRecorder, RecordOptions

log = logging.getLogger("robotapp.record")

_LEVELS = {logging.DEBUG: 1, logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4, logging.CRITICAL: 5}


def _plain(value):
    """Perception's statistics as JSON: dataclasses, numpy arrays and scalars, mappings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if hasattr(value, "as_dict"):
        return _plain(value.as_dict())
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist"):
        return _plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None        # NaN is not JSON: Foxglove's parser rejects the whole message
    return value


def flow_stats(p) -> dict:
    """A summary of one Percept (robotapp.perception.pipeline) for plotting."""
    mag = np.hypot(p.u, p.v) if p.u.size else np.zeros(0)
    ttc = p.ttc_s[np.isfinite(p.ttc_s)] if p.ttc_s.size else np.zeros(0)
    foe = p.foe
    return {"t_ns": int(p.t_ns), "flow_method": p.flow_method, "n_vectors": int(p.n_vectors),
            "median_flow_px": float(np.median(mag)) if mag.size else None,
            "foe_x_px": float(foe.x_px) if foe else None, "foe_y_px": float(foe.y_px) if foe else None,
            "foe_source": foe.source if foe else "none", "foe_quality": float(foe.quality) if foe else None,
            "speed_mps": float(p.speed_mps), "depth_trusted": bool(p.depth_trusted),
            "obstacle_points": int(len(p.obstacle_points)), "memory_points": int(len(p.memory_points)),
            "min_ttc_s": float(ttc.min()) if ttc.size else None,
            "timings_ms": {k: float(v) for k, v in p.timings_ms.items()}}


class _Proxy:
    """Forwards everything to the device; subclasses intercept the calls that matter."""

    def __init__(self, dev, rec: "Recorder", role: str):
        self._dev = dev
        self._rec = rec
        self._role = role

    def __getattr__(self, name):
        return getattr(self._dev, name)

    def close(self) -> None:
        self._dev.close()

    def _read(self, fn, *args):
        try:
            value = fn(*args)
        except DeviceError as exc:
            self._rec.input_state(self._role, None, exc)
            raise
        self._rec.input_state(self._role, value, None)
        return value

    def _out(self, topic: str, fn, action: str, *args, **fields):
        try:
            fn(*args)
        except DeviceError as exc:
            self._rec.output(topic, fmt.output_payload(action, error=exc, **fields))
            raise
        self._rec.output(topic, fmt.output_payload(action, **fields))


class _CameraProxy(_Proxy):
    @property
    def info(self):
        return self._dev.info

    def latest(self):
        return self._read(self._dev.latest)


class _DriveProxy(_Proxy):
    def read_encoders(self):
        return self._read(self._dev.read_encoders)

    def set_velocity(self, v_mps, omega_rps):
        self._out(fmt.DRIVE_TOPIC, self._dev.set_velocity, "set_velocity", v_mps, omega_rps,
                  v_mps=v_mps, omega_rps=omega_rps)

    def set_wheel_velocities(self, left_rps, right_rps):
        self._out(fmt.DRIVE_TOPIC, self._dev.set_wheel_velocities, "set_wheel_velocities", left_rps, right_rps,
                  left_rps=left_rps, right_rps=right_rps)

    def stop(self):
        self._out(fmt.DRIVE_TOPIC, self._dev.stop, "stop")


class _ReadProxy(_Proxy):
    def read(self):
        return self._read(self._dev.read)


class _HapticProxy(_Proxy):
    def set_intensity(self, level):
        self._out(fmt.HAPTIC_TOPIC, self._dev.set_intensity, "set_intensity", level, level=level)

    def play(self, pattern):
        self._out(fmt.HAPTIC_TOPIC, self._dev.play, "play", pattern, **fmt.pattern_args(pattern))

    def off(self):
        self._out(fmt.HAPTIC_TOPIC, self._dev.off, "off")


class _SpeechOutProxy(_Proxy):
    def is_speaking(self):
        return self._read(self._dev.is_speaking)

    def say(self, text, priority=0):
        self._out(fmt.SPEECH_OUT_TOPIC, self._dev.say, "say", text, priority, text=text, priority=priority)

    def cancel(self):
        self._out(fmt.SPEECH_OUT_TOPIC, self._dev.cancel, "cancel")

    def set_volume(self, level):
        self._out(fmt.SPEECH_OUT_TOPIC, self._dev.set_volume, "set_volume", level, level=level)


class _SpeechInProxy(_Proxy):
    def poll(self):
        try:
            utts = self._dev.poll()
        except DeviceError as exc:
            self._rec.put(fmt.SPEECH_IN_TOPIC, {"state": "error", "utterances": [], "error": fmt.encode_error(exc)})
            raise
        if utts:
            self._rec.put(fmt.SPEECH_IN_TOPIC, {"state": "sample", "error": None,
                                                "utterances": [fmt.encode_utterance(u) for u in utts]})
        return utts


_PROXIES = {"camera": _CameraProxy, "ground_camera": _CameraProxy, "drive": _DriveProxy,
            "gyro": _ReadProxy, "cane": _ReadProxy, "gps": _ReadProxy, "battery": _ReadProxy,
            "haptic": _HapticProxy, "speech_out": _SpeechOutProxy, "speech_in": _SpeechInProxy}


class _LogHandler(logging.Handler):
    """Python log lines into /log (foxglove.Log); never blocks, never records its own."""

    def __init__(self, rec: "Recorder"):
        super().__init__(logging.INFO)
        self.rec = rec

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith("robotapp.record") or record.threadName == "recorder":
            return
        try:
            t = self.rec.clock.now_ns()
            self.rec.writer.put(fmt.LOG_TOPIC, t, {
                "timestamp": fmt.stamp(t), "level": _LEVELS.get(record.levelno, 0),
                "message": record.getMessage(), "name": record.name,
                "file": record.pathname, "line": record.lineno}, essential=False)
        except Exception:
            self.handleError(record)


def config_dict(config) -> dict:
    """The effective board (after any overrides), as a board-file table: the replay's config."""
    out = {"name": config.name, "description": config.description}
    for role, dev in config.devices.items():
        out[role] = {"driver": dev.driver, **dataclasses.asdict(dev.settings)}
    for name, section in config.sections.items():
        out[name] = dataclasses.asdict(section)
    return out


class Recorder:
    def __init__(self, app, path: str | Path, options: RecordOptions | None = None, *,
                 blocking: bool | None = None):
        self.app = app
        self.robot = app.robot
        self.clock = app.hal.clock
        prune_dir = str(path).endswith("/") or Path(path).is_dir()   # Path() drops the "/"
        path = Path(path)
        if prune_dir:
            path.mkdir(parents=True, exist_ok=True)
            path = path / time.strftime("walk-%Y%m%d-%H%M%S.mcap", time.gmtime())
        if blocking is None:
            # A real-time loop must never wait for the disk; a virtual clock has no deadline.
            blocking = not isinstance(self.clock, MonotonicClock)
        self.path = path
        self.writer = McapRecorder(path, self._metadata(), options or RecordOptions(),
                                   blocking=blocking, prune_dir=prune_dir)
        self._last_input: dict[str, tuple] = {}
        self._last_event = None
        self._last_percept = None
        self._percept_warned = False
        self._closed = False
        self._wrap_devices()
        self._log_handler = _LogHandler(self)
        logging.getLogger().addHandler(self._log_handler)
        app.after_tick.append(self._after_tick)
        app.on_exit.append(self.close)

    def _metadata(self) -> dict[str, str]:
        from robotapp import __version__
        hal, config = self.app.hal, self.app.config
        meta = {"format": fmt.FORMAT, "robotapp": __version__, "start_ns": str(self.robot.start_ns),
                "rate_hz": repr(config.loop.rate_hz), "board_path": str(config.path),
                "roles": ",".join(r for r, _ in hal.devices()), "clock": type(hal.clock).__name__,
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "config_json": json.dumps(config_dict(config))}
        try:
            meta["board_toml"] = Path(config.path).read_text()
        except OSError:
            meta["board_toml"] = ""
        for role in ("camera", "ground_camera"):
            cam = getattr(hal, role)
            if cam is not None:
                info = dataclasses.asdict(cam.info)
                meta[f"{role}_info"] = json.dumps(info)
        return meta

    def _wrap_devices(self) -> None:
        hal = self.app.hal
        for role, dev in hal.devices():
            if not isinstance(dev, _Proxy):
                setattr(hal, role, _PROXIES[role](dev, self, role))

    # ------------------------------------------------------------------ from the proxies
    def put(self, topic: str, payload) -> None:
        self.writer.put(topic, self.robot.now_ns, payload)

    def input_state(self, role: str, value, error: DeviceError | None) -> None:
        if error is not None:
            key = ("error", type(error).__name__, str(error))
        elif value is None:
            key = ("none",)
        elif role in ("camera", "ground_camera"):
            key = ("sample", value.t_ns, value.seq)
        else:
            key = ("sample", value)
        if self._last_input.get(role) == key:
            return
        self._last_input[role] = key
        topic = fmt.STATE_TOPICS[role]
        if error is not None:
            msg = {"state": "error", "sample": None, "error": fmt.encode_error(error)}
        elif value is None:
            msg = {"state": "none", "sample": None, "error": None}
        elif role in ("camera", "ground_camera"):
            channels = [ch for ch in fmt.IMAGE_CHANNELS if getattr(value, ch) is not None]
            for ch in channels:
                self.put(fmt.image_topic(role, ch), ("image", value.t_ns, role, getattr(value, ch)))
            msg = {"state": "sample", "sample": {"t_ns": value.t_ns, "seq": value.seq},
                   "channels": channels, "error": None}
        elif role == "speech_out":
            msg = {"state": "sample", "sample": {"speaking": bool(value)}, "error": None}
        else:
            msg = {"state": "sample", "sample": fmt.encode_sample(value), "error": None}
        self.put(topic, msg)

    def output(self, topic: str, payload: dict) -> None:
        self.put(topic, payload)

    # ------------------------------------------------------------------ each tick
    def _after_tick(self, robot) -> None:
        a = robot.assessment
        cmd = robot.command
        self.put(fmt.DECISION_TOPIC, {
            "tick": robot.ticks, "now_ns": robot.now_ns, "overran": bool(getattr(self.app, "overran", False)),
            "mode": robot.mode.value, "v_mps": float(cmd.v_mps), "omega_rps": float(cmd.omega_rps),
            "reason": cmd.reason, "verdict": a.verdict.name.lower() if a else None,
            "speed_cap_mps": a.speed_cap_mps if a else None,
            "causes": [c.code for c in a.causes] if a else [], "needs_go": bool(a.needs_go) if a else False,
            "wants_guiding": bool(robot.wants_guiding), "stop_reason": robot.stop_reason})
        percept = getattr(robot, "last_percept", None)
        if percept is not None and percept is not self._last_percept:
            self._last_percept = percept
            try:
                self.put(fmt.FLOW_TOPIC, {"frame_seq": int(percept.frame_seq), "stats": _plain(flow_stats(percept))})
                self.put(fmt.HISTOGRAM_TOPIC, {"frame_seq": int(percept.frame_seq),
                                               "fields": _plain(percept.histogram())})
            except Exception as exc:   # perception changed shape: record the rest, say it once
                if not self._percept_warned:
                    self._percept_warned = True
                    log.warning("cannot record perception statistics: %s: %s", type(exc).__name__, exc)
        self._record_events(robot)

    def _record_events(self, robot) -> None:
        new = []
        for e in reversed(robot.events):
            if e is self._last_event:
                break
            new.append(e)
        if not new:
            return
        self._last_event = new[0]
        for e in reversed(new):
            fields = {k: v for k, v in e.items() if k not in ("t_s", "kind")}
            level = 3 if e["kind"] in ("safety", "device-error") else 2
            self.put(fmt.EVENTS_TOPIC, {"timestamp": fmt.stamp(robot.now_ns), "level": level,
                                        "message": f"{e['kind']} {json.dumps(fields, default=str)}",
                                        "name": "robot", "file": "", "line": 0})

    def close(self, reason: str = "finished") -> None:
        if self._closed:
            return
        self._closed = True
        logging.getLogger().removeHandler(self._log_handler)
        self.writer.close({"log_time": self.robot.now_ns, "clean": True, "ticks": self.robot.ticks,
                           "reason": reason})
        log.info("recorded %d ticks to %s (%d segment(s), %.1f MiB%s)", self.robot.ticks, self.path,
                 len(self.writer.segments), self.writer.bytes_written / (1 << 20),
                 f", {self.writer.dropped} messages dropped" if self.writer.dropped else "")


def attach(app, path: str | Path, options: RecordOptions | None = None, *,
           blocking: bool | None = None) -> Recorder:
    """Record `app`'s run to `path` (FILE.mcap, or a directory for walk-<UTC time>.mcap).
    Call after building the App and before app.run(); the recording is finished when the run
    ends (App.on_exit), or by Recorder.close()."""
    return Recorder(app, path, options, blocking=blocking)
