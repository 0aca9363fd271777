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
from robotapp.guidance.yielding import YieldPolicy
from robotapp.interaction.core import Interaction
from robotapp.perception.moving_stage import MovingStage
from robotapp.perception.ground_speed import GroundSpeed
from robotapp.perception.ground_speed_stage import GroundSpeedStage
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


# latched faults that mean the robot touched something (safety.py's cause codes)
CONTACT_CAUSES = frozenset({"bump", "wheel-stall"})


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
        self.interaction = Interaction(hal, config, self.emit, self._command_failed)
        self.mode = Mode.IDLE
        self.wants_guiding = config.guide.autostart
        self.stop_reason = "not started"
        self.command = ZERO
        self._contact_v_mps: float | None = None    # the forward speed at the last contact
        self._back_off_pending = False               # ... and the user's go after it: back off first
        self.wheel_cmd_rps = (0.0, 0.0)
        self.assessment: Assessment | None = None
        self._frame_seq: int | None = None
        self._ground_seq: int | None = None
        self._last_causes: tuple[str, ...] = ()
        self.last_snapshot: Snapshot | None = None
        self.command_errors: dict[str, DeviceError] = {}     # role -> error raised by a command
        ground_cam = config.settings("ground_camera")
        pc = config.perception
        self.ground_speed_stage = GroundSpeedStage(*((ground_cam, "ground") if ground_cam is not None
                                                     else (config.settings("camera"), "forward")),
                                                   worker=pc.ground_speed_worker, timeout_s=pc.ground_speed_worker_timeout_s)
        self.ground_speed: GroundSpeed | None = None
        self.ticks = 0
        # perception and guidance (issue 5); last_percept is what the sim scores and draws
        cam = config.settings("camera")
        self.perception = Perception.from_config(config)
        self.guidance = Guidance(config.guide, config.settings("drive"), (cam.width, cam.height), self.interaction)
        self.last_percept = None
        # moving people (issue 6, seed 004): the detector and the yield policy
        self.moving = MovingStage(hal.camera.info, cam, config.perception.moving, config.perception)
        self.yielding = YieldPolicy(config.guide.yielding, self.interaction)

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
        self.update_ground_speed(snap)
        self.assessment = self.supervisor.assess(snap, self.motion_state())
        self.handle_commands(self.interaction.hear(snap.utterances, now_ns))
        self.guard(self.assessment)
        mode_before = self.mode
        command = self.decide(snap, self.assessment)
        if self.mode != mode_before:
            self.emit("mode", mode=self.mode.value, was=mode_before.value)
        self.act(command)
        self.interaction.step(now_ns)
        self.ticks += 1

    def start(self) -> None:
        self.interaction.say("ready. say go to start", PRIORITY_INFO, self.now_ns, key="ready")
        self.interaction.vibrate("start", self.now_ns)
        self.emit("ready")

    def motion_state(self) -> MotionState:
        """What the robot commanded and estimates, for the supervisor's plausibility checks."""
        gs = self.ground_speed
        if gs is None or gs.encoder_speed_mps is None:
            return MotionState(wheel_cmd_rps=self.wheel_cmd_rps)
        return MotionState(wheel_cmd_rps=self.wheel_cmd_rps, ground_speed_mps=gs.speed_mps,
                           ground_encoder_speed_mps=gs.encoder_speed_mps)

    def update_ground_speed(self, snap: Snapshot) -> None:
        """Seed 003: the speed over the ground from the downward camera (or the floor in the
        forward view), against the wheels' speed through the same filter, for slip."""
        frame, new = ((snap.ground_frame, snap.new_ground_frame) if self.hal.ground_camera is not None
                      else (snap.frame, snap.new_frame))
        stage = self.ground_speed_stage
        if (not new or frame is None) and stage.worker is None:
            return
        enc = snap.encoders
        drive = self.config.settings("drive")
        v_enc = None if enc is None else drive.wheel_radius_m * (enc.left_rps + enc.right_rps) / 2
        yaw = None if snap.gyro is None else snap.gyro.yaw_rate_rps
        estimate = stage.update(snap.now_ns, frame if new else None, v_enc, yaw)
        if stage.error is not None:          # its worker failed: ground speed lost, on the next tick
            self._command_failed(stage.error.device, stage.error)
        if estimate is not None:
            self.ground_speed = estimate
        elif self.ground_speed is not None and (snap.now_ns - self.ground_speed.t_ns) > 500_000_000:
            self.ground_speed = None        # an old estimate says nothing about now

    @property
    def ground_speed_mps(self) -> float | None:
        return None if self.ground_speed is None else self.ground_speed.speed_mps

    def _command_failed(self, role: str, exc: DeviceError) -> None:
        """An output (drive, speech, haptic) failed: the supervisor sees it on the next tick."""
        self.command_errors.setdefault(role, exc)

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
        # errors of the previous tick's commands (drive, speech, haptic) count as this tick's
        snap.errors.update(self.command_errors)
        self.command_errors.clear()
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
        """The user's voice commands. Motion commands only set what the user wants; the
        supervisor's verdict still bounds every motion (decide/act)."""
        snap = getattr(self, "last_snapshot", None)
        if snap is not None:
            self.interaction.sense(snap)          # odometry and GPS for "where am I"
        ia, now = self.interaction, self.now_ns
        # Answers go at navigation priority: the user is waiting for them, unlike
        # unsolicited information; safety messages still come first.
        for cmd in commands:
            self.emit("command", name=cmd.name, text=cmd.text, confidence=round(cmd.confidence, 3))
            name = cmd.name
            if name == "go":
                cleared = self.supervisor.user_said_go()
                self.wants_guiding = True
                if cleared:
                    self.emit("cleared", causes=cleared)
                ia.vibrate("ack", now, again=True)
                ia.say("going", PRIORITY_NAVIGATION, now, key="user-go")
                if CONTACT_CAUSES & set(cleared) and self._contact_v_mps is not None:
                    # it ran into something it did not see (a bare wall, glass): it backs off
                    # first (a turn beside it swings a corner into it), then, if it walked into
                    # it, turns back (straight on is into it again; the way it came was walked).
                    # Not after a stall while turning on the spot: that turn's goal stands, and
                    # a second turn round would face it back at the wall. Not after backing
                    # into something: forward is the way away from it.
                    if self._contact_v_mps > -0.02:
                        self._back_off_pending = True
                    if self._contact_v_mps >= 0.05:
                        self.guidance.turn("around", self.perception.pose_now(now)[2], now)
                    self._contact_v_mps = None
            elif name in ("stop", "wait"):
                self.wants_guiding = False
                self.stop_reason = "you said stop" if name == "stop" else "you said wait"
                if name == "stop":
                    self.supervisor.emergency_stop()
                # the stop is immediate (this tick's decide commands zero): at_ns is now
                ia.announce_stop(self.stop_reason, now, now)
            elif name == "why_stop":
                if self.mode == Mode.GUIDING:
                    text = "we are not stopped"
                else:
                    text = f"we stopped because {self.stop_reason}"
                ia.say(text, PRIORITY_NAVIGATION, now, key="why")
            elif name == "repeat":
                ia.repeat_last(now)
            elif name == "battery":
                b = snap.battery if snap is not None else None
                text = "battery level unknown" if b is None else f"battery {round(b.fraction * 100)} percent"
                ia.say(text, PRIORITY_NAVIGATION, now, key="battery")
            elif name == "where_am_i":
                ia.say(ia.where_am_i(), PRIORITY_NAVIGATION, now, key="where")
            elif name in ("louder", "quieter"):
                ia.change_volume(name == "louder", now)
            elif name in ("faster", "slower"):
                ia.change_pace(name == "faster", now)
                self.guidance.adjust_pace(+1 if name == "faster" else -1, now)
            elif name in ("turn_left", "turn_right", "turn_around"):
                # guidance turns when it is safe and says and vibrates the turn itself
                self.guidance.turn(name[len("turn_"):], self.perception.pose_now(now)[2], now)
            elif name in ("corridor_mode", "free_mode"):
                self.guidance.set_mode(name[: -len("_mode")], now)
            elif name == "help":
                ia.say("say go, stop, wait, faster, slower, turn left, turn right, turn around, corridor mode, "
                       "free mode, where am i, why did we stop, battery, repeat, louder, or quieter",
                       PRIORITY_NAVIGATION, now, key="help")

    def guard(self, a: Assessment) -> None:
        """Announce every change of the supervisor's causes: spoken, vibrated, logged."""
        codes = tuple(sorted(c.code for c in a.causes))
        if codes == self._last_causes:
            return
        new = [c for c in a.causes if c.code not in self._last_causes]
        self._last_causes = codes
        self.emit("safety", verdict=a.verdict.name.lower(), causes=list(codes), needs_go=a.needs_go)
        ia, now = self.interaction, self.now_ns
        for cause in new:
            if cause.code in CONTACT_CAUSES:
                self._contact_v_mps = self.command.v_mps      # what it was doing decides the way out
                # what it ran into is there, seen or not: the next move goes round it
                self.perception.remember_contact(
                    self.guidance.sweep.contact_points(self.command.v_mps, self.command.omega_rps), now)
            if cause.code.endswith("-waiting") or cause.code in ("starting", "user-stop"):
                continue
            if cause.verdict == Verdict.FAULT:
                self.stop_reason = cause.text
                ia.stop_reason = cause.text
                ia.say(cause.text + ". say go when ready", PRIORITY_SAFETY, now, key=cause.code, urgent=True)
                ia.vibrate("fault", now, again=True)
            elif cause.verdict >= Verdict.STOP:
                self.stop_reason = cause.text
                # the supervisor's stop takes effect this tick: no lead is possible
                ia.announce_stop(cause.text, now, now)
            else:
                ia.say(cause.text, PRIORITY_NAVIGATION, now, key=cause.code)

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
            # moving people (issue 6): confirmed tracks of this frame, robot frame (what the sim
            # scores); first, so that perception knows which pixels its last run saw move
            tracks = self.moving.process(snap.frame, self.perception.ego)
            if self.moving.error is not None:       # its worker failed: a fault, on the next tick
                self._command_failed(self.moving.error.device, self.moving.error)
            self.last_percept = self.perception.process(snap.frame, movers=self.moving.movers(snap.frame.t_ns))
            self.last_percept.tracks = tracks
        if self.mode != Mode.GUIDING:
            self.guidance.hold()
            return ZERO
        pose = self.perception.pose_now(self.now_ns)
        if self._back_off_pending:
            self._back_off_pending = False
            self.guidance.back_off(pose[2])
        # someone walking head-on: the way on shifts to the side (waiting in their way helps no one)
        aside = self.yielding.aside_offset(self.now_ns, self.moving.tracks, pose)
        d = self.guidance.step(self.now_ns, self.last_percept, pose, snap.cane, self.perception.ego.speed_mps, aside)
        # moving people (issue 6): a person on a collision course caps guidance's speed (wait / yield)
        y = self.yielding.apply(self.now_ns, self.moving.tracks, d.v_mps, d.omega_rps)
        if y.yielding:
            return MotionCommand(y.v_mps, y.omega_rps, y.reason)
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
            self._command_failed("drive", exc)

    def safe_stop(self) -> None:
        """Drive stopped, haptic off. Called in the loop's finally before devices close."""
        for what, fn in (("drive", self.hal.drive.stop), ("haptic", self.hal.haptic.off)):
            try:
                fn()
            except Exception as exc:
                log.error("safe stop: %s failed: %s", what, exc)

    def close(self) -> None:
        """The robot's own child processes (the perception workers). After safe_stop."""
        self.moving.close()
        self.ground_speed_stage.close()
