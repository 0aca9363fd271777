"""GuideRobot.tick(): one pass of sense -> guard -> perceive -> decide -> act.

The robot's modes: IDLE (waiting for "go"), GUIDING, STOPPED (the supervisor or the user
holds it), FAULT (a latched fault; guiding resumes only after the cause is gone and the user
says go). Whatever the stage code does, the drive gets zero speed unless the supervisor's
verdict allows motion.
"""
from __future__ import annotations

import collections
import enum
import logging
from dataclasses import dataclass

from hal.errors import DeviceError
from hal.interfaces import PRIORITY_INFO, PRIORITY_NAVIGATION, PRIORITY_SAFETY, Hal
from robotapp.config import BoardConfig
from robotapp.guidance.core import Guidance
from robotapp.interaction.core import Interaction
from robotapp.perception.pipeline import Perception
from robotapp.safety import Assessment, MotionState, Supervisor, Verdict
from robotapp.snapshot import Snapshot

log = logging.getLogger("robotapp.robot")

EVENTS_MAXLEN = 20_000


class Mode(str, enum.Enum):
    IDLE = "idle"
    GUIDING = "guiding"
    STOPPED = "stopped"
    FAULT = "fault"


@dataclass(frozen=True)
class MotionCommand:
    v_mps: float
    omega_rps: float
    reason: str = ""

    @property
    def is_zero(self) -> bool:
        return self.v_mps == 0.0 and self.omega_rps == 0.0


ZERO = MotionCommand(0.0, 0.0, "hold")


class GuideRobot:
    def __init__(self, hal: Hal, config: BoardConfig):
        self.hal = hal
        self.config = config
        self.now_ns = hal.clock.now_ns()
        self.start_ns = self.now_ns
        self.events: collections.deque = collections.deque(maxlen=EVENTS_MAXLEN)
        drive = config.settings("drive")
        self.supervisor = Supervisor(config.safety, self.now_ns, wheel_limit_rps=drive.max_wheel_rps,
                                     track_width_m=drive.track_width_m, wheel_radius_m=drive.wheel_radius_m)
        self.interaction = Interaction(hal, config, self.emit)
        self.mode = Mode.IDLE
        self.wants_guiding = config.guide.autostart
        self.stop_reason = "not started"
        self.command = ZERO
        self.wheel_cmd_rps = (0.0, 0.0)
        self.assessment: Assessment | None = None
        self._frame_seq: int | None = None
        self._ground_seq: int | None = None
        self._last_causes: tuple[str, ...] = ()
        self.last_snapshot: Snapshot | None = None
        self.ticks = 0
        # perception and guidance (issue 5); last_percept is what the sim scores and draws
        cam = config.settings("camera")
        self.perception = Perception.from_config(config)
        self.guidance = Guidance(config.guide, config.settings("drive"), (cam.width, cam.height), self.interaction)
        self.last_percept = None

    # ------------------------------------------------------------------ events
    def emit(self, kind: str, **fields) -> None:
        t_s = round((self.now_ns - self.start_ns) / 1e9, 4)
        self.events.append({"t_s": t_s, "kind": kind, **fields})
        log.info("%s %s", kind, " ".join(f"{k}={v!r}" for k, v in fields.items()))

    # ------------------------------------------------------------------ the tick
    def tick(self, now_ns: int) -> None:
        self.now_ns = now_ns
        snap = self.sense(now_ns)
        self.last_snapshot = snap          # what this tick sensed (the recorder reads it)
        self.assessment = self.supervisor.assess(snap, self.motion_state())
        self.handle_commands(self.interaction.hear(snap.utterances, now_ns))
        self.guard(self.assessment)
        command = self.decide(snap, self.assessment)
        self.act(command)
        self.interaction.step(now_ns)
        self.ticks += 1

    def start(self) -> None:
        self.interaction.say("ready. say go to start", PRIORITY_INFO, self.now_ns, key="ready")
        self.interaction.vibrate("start", self.now_ns)
        self.emit("ready")

    def motion_state(self) -> MotionState:
        """What the robot commanded and estimates, for the supervisor's plausibility checks."""
        ground = getattr(getattr(self, "last_percept", None), "ground_speed_mps", None)
        return MotionState(wheel_cmd_rps=self.wheel_cmd_rps, ground_speed_mps=ground)

    # ------------------------------------------------------------------ sense
    def _read(self, snap: Snapshot, role: str, fn):
        try:
            return fn()
        except DeviceError as exc:
            if role not in snap.errors:
                snap.errors[role] = exc
            return None

    def sense(self, now_ns: int) -> Snapshot:
        hal = self.hal
        snap = Snapshot(now_ns=now_ns)
        snap.frame = self._read(snap, "camera", hal.camera.latest)
        if snap.frame is not None:
            snap.new_frame = snap.frame.seq != self._frame_seq
            self._frame_seq = snap.frame.seq
        if hal.ground_camera is not None:
            snap.ground_frame = self._read(snap, "ground_camera", hal.ground_camera.latest)
            if snap.ground_frame is not None:
                snap.new_ground_frame = snap.ground_frame.seq != self._ground_seq
                self._ground_seq = snap.ground_frame.seq
        snap.encoders = self._read(snap, "drive", hal.drive.read_encoders)
        snap.gyro = self._read(snap, "gyro", hal.gyro.read)
        snap.cane = self._read(snap, "cane", hal.cane.read)
        snap.utterances = self._read(snap, "speech_in", hal.speech_in.poll) or []
        if hal.gps is not None:
            snap.gps = self._read(snap, "gps", hal.gps.read)
        if hal.battery is not None:
            snap.battery = self._read(snap, "battery", hal.battery.read)
        for role, exc in snap.errors.items():
            log.warning("device error on %s: %s", role, exc)
        return snap

    # ------------------------------------------------------------------ guard and commands
    def handle_commands(self, commands) -> None:
        for cmd in commands:
            self.emit("command", name=cmd.name)
            if cmd.name == "go":
                cleared = self.supervisor.user_said_go()
                self.wants_guiding = True
                if cleared:
                    self.emit("cleared", causes=cleared)
                self.interaction.vibrate("ack", self.now_ns)
            elif cmd.name in ("stop", "wait"):
                self.wants_guiding = False
                self.stop_reason = "you said stop" if cmd.name == "stop" else "you said wait"
                if cmd.name == "stop":
                    self.supervisor.emergency_stop()
                self.interaction.say("stopping", PRIORITY_SAFETY, self.now_ns, key="user-stop")
                self.interaction.vibrate("stop", self.now_ns)
            elif cmd.name == "why_stop":
                self.interaction.say(self.stop_reason, PRIORITY_INFO, self.now_ns, key="why")
            elif cmd.name == "repeat":
                if self.interaction.last_message:
                    self.interaction.say(self.interaction.last_message, PRIORITY_INFO, self.now_ns, key="repeat")
            elif cmd.name == "battery":
                b = self.hal.battery.read() if self.hal.battery is not None else None
                text = "battery level unknown" if b is None else f"battery {round(b.fraction * 100)} percent"
                self.interaction.say(text, PRIORITY_INFO, self.now_ns, key="battery")
            elif cmd.name == "help":
                self.interaction.say("say go, stop, wait, faster, slower, turn left, turn right, "
                                     "where am i, why did we stop, battery, or repeat", PRIORITY_INFO, self.now_ns)

    def guard(self, a: Assessment) -> None:
        """Announce every change of the supervisor's causes: spoken, vibrated, logged."""
        codes = tuple(sorted(c.code for c in a.causes))
        if codes == self._last_causes:
            return
        new = [c for c in a.causes if c.code not in self._last_causes]
        self._last_causes = codes
        self.emit("safety", verdict=a.verdict.name.lower(), causes=list(codes), needs_go=a.needs_go)
        for cause in new:
            if cause.code.endswith("-waiting") or cause.code in ("starting", "user-stop"):
                continue
            if cause.verdict >= Verdict.STOP:
                self.stop_reason = cause.text
                pattern = "fault" if cause.verdict == Verdict.FAULT else "stop"
                text = cause.text + (". say go when ready" if cause.verdict == Verdict.FAULT else "")
                self.interaction.say(text, PRIORITY_SAFETY, self.now_ns, key=cause.code)
                self.interaction.vibrate(pattern, self.now_ns)
            else:
                self.interaction.say(cause.text, PRIORITY_NAVIGATION, self.now_ns, key=cause.code)

    # ------------------------------------------------------------------ decide and act
    def decide(self, snap: Snapshot, a: Assessment) -> MotionCommand:
        if a.verdict == Verdict.FAULT or a.needs_go and any(c.verdict == Verdict.FAULT for c in a.causes):
            self.mode = Mode.FAULT
        elif not self.wants_guiding:
            self.mode = Mode.IDLE if self.ticks == 0 or self.mode == Mode.IDLE else Mode.STOPPED
        elif not a.may_move:
            self.mode = Mode.STOPPED
        else:
            self.mode = Mode.GUIDING
        self.perception.update_motion(snap)
        if snap.new_frame and snap.frame is not None:
            self.last_percept = self.perception.process(snap.frame)
        if self.mode != Mode.GUIDING:
            self.guidance.hold()
            return ZERO
        d = self.guidance.step(self.now_ns, self.last_percept, self.perception.pose_now(self.now_ns),
                               snap.cane, self.perception.ego.speed_mps)
        return MotionCommand(d.v_mps, d.omega_rps, d.reason)

    def act(self, command: MotionCommand) -> None:
        cap = self.assessment.speed_cap_mps if self.assessment else 0.0
        if cap is not None:
            command = MotionCommand(max(-cap, min(cap, command.v_mps)), command.omega_rps if cap > 0 else 0.0,
                                    command.reason)
        self.command = command
        try:
            if command.is_zero:
                self.hal.drive.stop()
                self.wheel_cmd_rps = (0.0, 0.0)
            else:
                self.wheel_cmd_rps = self.config.settings("drive").wheel_velocities(command.v_mps, command.omega_rps)
                self.hal.drive.set_wheel_velocities(*self.wheel_cmd_rps)
        except DeviceError as exc:
            log.error("drive command failed: %s", exc)
            self.emit("device-error", role="drive", error=str(exc))

    def safe_stop(self) -> None:
        """Drive stopped, haptic off. Called in the loop's finally before devices close."""
        for what, fn in (("drive", self.hal.drive.stop), ("haptic", self.hal.haptic.off)):
            try:
                fn()
            except Exception as exc:
                log.error("safe stop: %s failed: %s", what, exc)
