"""The supervisor: the one authority that may veto motion.

Each tick it looks at the age of every sample, every device error, the plausibility of the
data (a frozen or garbage camera, an encoder jump, a gyro stuck or disagreeing with the
wheels, a tilt, a bump, a stalled wheel, wheel slip against the ground speed), the grip,
the battery and the loop's overruns, and gives a verdict: GO, SLOW, STOP or FAULT, with the
causes. Guidance may only move within the verdict's speed cap.

Latching: a STOP lasts while its cause is present (a released grip, an empty battery). A
FAULT, and the user's own "stop", are latched: they hold the robot after the cause is gone,
until the user says "go" (a blind user must know the robot is whole again before it pulls).
"""
from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from hal.schema import setting
from robotapp.snapshot import Snapshot

log = logging.getLogger("robotapp.safety")


@dataclass(frozen=True)
class SafetyConfig:
    camera_stale_ms: float = setting(200.0, gt=0, doc="a frame older than this is a fault")
    encoder_stale_ms: float = setting(100.0, gt=0)
    gyro_stale_ms: float = setting(100.0, gt=0)
    startup_grace_ms: float = setting(1500.0, ge=0, doc="time devices get to deliver a first sample")
    grip_release_ms: float = setting(500.0, gt=0, doc="grip released this long stops the robot")
    battery_warn_fraction: float = setting(0.20, ge=0, le=1)
    battery_critical_fraction: float = setting(0.07, ge=0, le=1)
    slow_speed_mps: float = setting(0.4, gt=0, doc="speed cap of a SLOW verdict")
    overrun_streak: int = setting(5, ge=1, doc="this many overrunning ticks in a row is a fault")
    frozen_frames: int = setting(6, ge=2, doc="bit-identical frames in a row: the camera is frozen")
    garbage_min_std: float = setting(1.5, ge=0, doc="a frame flatter than this (grey levels) is garbage")
    encoder_jump_factor: float = setting(3.0, gt=1, doc="an encoder step this many times the wheel limit is a glitch")
    gyro_stuck_ms: float = setting(300.0, gt=0, doc="bit-identical gyro samples this long (a live sensor always "
                                                   "shows noise in its last bits)")
    gyro_disagree_rps: float = setting(0.8, gt=0, doc="mean gyro - wheel yaw rate that is a fault")
    gyro_noise_rps: float = setting(0.3, gt=0, doc="rms of gyro - wheel yaw rate that is a fault")
    gyro_residual_tau_ms: float = setting(300.0, gt=0, doc="time constant of the gyro residual statistics")
    tilt_limit_deg: float = setting(25.0, gt=0, lt=90, doc="the body tilted more than this: fall or kerb")
    bump_mps2: float = setting(12.0, gt=0, doc="horizontal acceleration spike that is a collision")
    stall_ms: float = setting(400.0, gt=0, doc="a wheel commanded but not turning this long is a stall")
    stall_min_command_rps: float = setting(1.0, gt=0, doc="commands slower than this are not judged for stall")
    slip_ratio: float = setting(0.15, gt=0, lt=1, doc="|wheel - ground| / wheel speed that is slip")
    slip_min_speed_mps: float = setting(0.05, gt=0, doc="slower than this, slip is not judged")
    slip_ms: float = setting(150.0, gt=0, doc="the slip ratio held this long is slip (both speeds are low-passed alike already)")
    gps_stale_ms: float = setting(3000.0, gt=0, doc="no fix this long: position unknown (degrades only)")

    def __post_init__(self):
        if self.battery_critical_fraction > self.battery_warn_fraction:
            raise ValueError("battery_critical_fraction must not exceed battery_warn_fraction")


class Verdict(enum.IntEnum):
    GO = 0       # GO causes are notices: said, never limiting
    SLOW = 1
    STOP = 2
    FAULT = 3


@dataclass(frozen=True)
class Cause:
    """One reason the supervisor holds the robot. `code` is stable (for tests and events),
    `text` is what the user hears."""
    code: str
    text: str
    verdict: Verdict


@dataclass
class Assessment:
    verdict: Verdict
    speed_cap_mps: float | None            # None: no cap beyond guidance's own limits
    causes: list[Cause] = field(default_factory=list)
    needs_go: bool = False                 # a latched fault or stop waits for the user's "go"

    @property
    def may_move(self) -> bool:
        return self.verdict <= Verdict.SLOW and not self.needs_go


@dataclass(frozen=True)
class MotionState:
    """What the robot itself commanded and estimated, for the plausibility checks."""
    wheel_cmd_rps: tuple[float, float] = (0.0, 0.0)
    ground_speed_mps: float | None = None     # from the ground-speed estimator, when there is one
    # the wheels' speed through the estimator's own low-pass, so the two compare without lag
    ground_encoder_speed_mps: float | None = None


_ROLE_TEXT = {
    "camera": "camera", "ground_camera": "ground camera", "drive": "wheels", "gyro": "gyro",
    "cane": "handle sensor", "haptic": "vibration motor", "speech_in": "microphone",
    "speech_out": "speaker", "gps": "GPS", "battery": "battery monitor", "people_detector": "people detector",
    "ground_speed": "ground speed",
}
# Roles the robot can guide safely without: their loss only degrades. Every other role is
# needed to guide safely or to talk with the user (a dead microphone cannot hear "stop").
_SLOW_ON_ERROR = {"ground_camera", "ground_speed"}   # ground speed lost: slip can no longer be seen
_NOTICE_ON_ERROR = {"gps", "battery"}   # no position / no charge reading: said, guiding goes on


class Supervisor:
    def __init__(self, config: SafetyConfig, start_ns: int, *, wheel_limit_rps: float = 40.0,
                 track_width_m: float = 0.3, wheel_radius_m: float = 0.05):
        self.config = config
        self.start_ns = start_ns
        self.wheel_limit_rps = wheel_limit_rps
        self.track_width_m = track_width_m
        self.wheel_radius_m = wheel_radius_m
        self._latched: dict[str, Cause] = {}
        self._overrun_streak = 0
        self._grip_lost_since: int | None = None
        self._frame_sig: bytes | None = None
        self._frame_seq: int | None = None
        self._same_frames = 0
        self._enc_prev = None
        self._enc_glitch = False
        self._gyro_prev: tuple | None = None
        self._gyro_seq: int | None = None
        self._gyro_same_since = 0
        self._gyro_same_ms = 0.0
        self._gyro_res_mean = 0.0
        self._gyro_res_sq = 0.0
        self._gyro_res_t_ns: int | None = None
        self._stall_since: int | None = None
        self._slip_since: int | None = None
        self.last = Assessment(Verdict.STOP, 0.0, [Cause("starting", "starting", Verdict.STOP)])

    # ---------------------------------------------------------------- inputs from the robot
    def note_overrun(self, overran: bool) -> None:
        self._overrun_streak = self._overrun_streak + 1 if overran else 0

    def user_said_go(self) -> list[str]:
        """Release the latched causes; a cause still present is latched again on the next tick."""
        cleared = sorted(self._latched)
        self._latched.clear()
        return cleared

    def emergency_stop(self) -> None:
        self._latched["user-stop"] = Cause("user-stop", "you said stop", Verdict.STOP)

    # ---------------------------------------------------------------- checks
    def _in_grace(self, now_ns: int) -> bool:
        return (now_ns - self.start_ns) / 1e6 < self.config.startup_grace_ms

    def _stale(self, snap: Snapshot, role: str, sample, limit_ms: float) -> Cause | None:
        if sample is None:
            if self._in_grace(snap.now_ns):
                return Cause(f"{role}-waiting", f"waiting for the {_ROLE_TEXT[role]}", Verdict.STOP)
            return Cause(f"{role}-stale", f"the {_ROLE_TEXT[role]} is not sending", Verdict.FAULT)
        if (snap.now_ns - sample.t_ns) / 1e6 > limit_ms:
            return Cause(f"{role}-stale", f"the {_ROLE_TEXT[role]} stopped sending", Verdict.FAULT)
        return None

    def _check_frame(self, snap: Snapshot) -> Cause | None:
        f = snap.frame
        if f is None or not snap.new_frame:
            return None
        g = f.gray
        if g.dtype != np.uint8 or g.ndim != 2 or g.size == 0:
            return Cause("camera-garbage", "the camera image is broken", Verdict.FAULT)
        sub = g[:: max(1, g.shape[0] // 24), :: max(1, g.shape[1] // 32)]
        if float(sub.std()) < self.config.garbage_min_std:
            return Cause("camera-garbage", "the camera image is blank", Verdict.FAULT)
        sig = sub.tobytes()
        # A live image sensor never repeats an image bit for bit: its noise alone changes it.
        if sig == self._frame_sig:
            self._same_frames += 1
        else:
            self._same_frames = 0
        self._frame_sig = sig
        if self._same_frames + 1 >= self.config.frozen_frames:
            return Cause("camera-frozen", "the camera image froze", Verdict.FAULT)
        return None

    def _check_encoders(self, snap: Snapshot) -> Cause | None:
        self._enc_glitch = False
        e = snap.encoders
        if e is None:
            return None
        prev, self._enc_prev = self._enc_prev, e
        if prev is not None and e.seq != prev.seq:
            dt = max((e.t_ns - prev.t_ns) / 1e9, 1e-3)
            limit = self.wheel_limit_rps * self.config.encoder_jump_factor * dt + 0.05
            bad = any(not math.isfinite(v) for v in (e.left_rad, e.right_rad, e.left_rps, e.right_rps))
            too_fast = max(abs(e.left_rps), abs(e.right_rps)) > self.config.encoder_jump_factor * self.wheel_limit_rps
            if bad or too_fast or abs(e.left_rad - prev.left_rad) > limit or abs(e.right_rad - prev.right_rad) > limit:
                self._enc_glitch = True
                return Cause("encoder-glitch", "the wheel sensors jumped", Verdict.FAULT)
        return None

    def _check_gyro(self, snap: Snapshot) -> Cause | None:
        g, c = snap.gyro, self.config
        if g is None:
            return None
        if not math.isfinite(g.yaw_rate_rps):
            return Cause("gyro-bad", "the gyro sends bad data", Verdict.FAULT)
        if g.seq == self._gyro_seq:
            return self._gyro_verdict()
        key = (g.yaw_rate_rps, g.rates_rps, g.accel_mps2)
        if key != self._gyro_prev:
            self._gyro_same_since = g.t_ns      # the first sample of a (possibly) repeating run
        self._gyro_prev, self._gyro_seq = key, g.seq
        self._gyro_same_ms = (g.t_ns - self._gyro_same_since) / 1e6
        wheel_yaw = self._wheel_yaw_rate(snap)
        if wheel_yaw is not None:
            # Exponential mean and mean square of the residual against the wheels: a bias shows
            # in the mean, a noisy sensor in the spread.
            dt_ms = 0.0 if self._gyro_res_t_ns is None else (g.t_ns - self._gyro_res_t_ns) / 1e6
            self._gyro_res_t_ns = g.t_ns
            a = 1.0 - math.exp(-max(dt_ms, 0.0) / c.gyro_residual_tau_ms)
            r = g.yaw_rate_rps - wheel_yaw
            self._gyro_res_mean += a * (r - self._gyro_res_mean)
            self._gyro_res_sq += a * (r * r - self._gyro_res_sq)
        return self._gyro_verdict()

    def _gyro_verdict(self) -> Cause | None:
        c = self.config
        if self._gyro_same_ms >= c.gyro_stuck_ms:
            return Cause("gyro-stuck", "the gyro is stuck", Verdict.FAULT)
        if abs(self._gyro_res_mean) > c.gyro_disagree_rps:
            return Cause("gyro-disagrees", "the gyro disagrees with the wheels", Verdict.FAULT)
        spread = math.sqrt(max(0.0, self._gyro_res_sq - self._gyro_res_mean ** 2))
        if spread > c.gyro_noise_rps:
            return Cause("gyro-noisy", "the gyro is noisy", Verdict.FAULT)
        return None

    def _wheel_yaw_rate(self, snap: Snapshot) -> float | None:
        """Yaw rate from the wheels, or None when the encoders' reading is not believable
        (a glitch must not poison the gyro's residual statistics for seconds)."""
        e = snap.encoders
        if e is None or self._enc_glitch:
            return None
        if not (abs(e.left_rps) <= 1.5 * self.wheel_limit_rps and abs(e.right_rps) <= 1.5 * self.wheel_limit_rps):
            return None
        return self.wheel_radius_m * (e.right_rps - e.left_rps) / self.track_width_m

    def _check_body(self, snap: Snapshot, motion: MotionState) -> list[Cause]:
        c = self.config
        out = []
        g = snap.gyro
        if g is not None and g.accel_mps2 is not None:
            ax, ay, az = g.accel_mps2
            norm = math.sqrt(ax * ax + ay * ay + az * az)
            if norm > 3.0:   # a free fall or a dead sensor reads ~0: not a tilt reading
                tilt = math.degrees(math.acos(max(-1.0, min(1.0, az / norm))))
                if tilt > c.tilt_limit_deg:
                    out.append(Cause("tilt", "the robot is tilted", Verdict.FAULT))
            if math.hypot(ax, ay) > c.bump_mps2:
                out.append(Cause("bump", "the robot hit something", Verdict.FAULT))
        e = snap.encoders
        if e is not None:
            cmd_l, cmd_r = motion.wheel_cmd_rps
            stalled = any(abs(cmd) >= c.stall_min_command_rps and abs(meas) < 0.1 * abs(cmd)
                          for cmd, meas in ((cmd_l, e.left_rps), (cmd_r, e.right_rps)))
            if stalled:
                self._stall_since = self._stall_since or snap.now_ns
                if (snap.now_ns - self._stall_since) / 1e6 >= c.stall_ms:
                    out.append(Cause("wheel-stall", "a wheel is blocked", Verdict.FAULT))
            else:
                self._stall_since = None
            v_wheels = (motion.ground_encoder_speed_mps if motion.ground_encoder_speed_mps is not None
                        else self.wheel_radius_m * (e.left_rps + e.right_rps) / 2)
            if motion.ground_speed_mps is not None and abs(v_wheels) >= c.slip_min_speed_mps:
                if abs(v_wheels - motion.ground_speed_mps) / abs(v_wheels) > c.slip_ratio:
                    self._slip_since = self._slip_since or snap.now_ns
                    if (snap.now_ns - self._slip_since) / 1e6 >= c.slip_ms:
                        out.append(Cause("slip", "the wheels are slipping", Verdict.SLOW))
                else:
                    self._slip_since = None
            else:
                self._slip_since = None
        return out

    def _check_grip(self, snap: Snapshot) -> Cause | None:
        cane = snap.cane
        if "cane" in snap.errors:
            return None
        if cane is not None and cane.grip:
            self._grip_lost_since = None
            return None
        if self._grip_lost_since is None:
            self._grip_lost_since = snap.now_ns
        if cane is None or (snap.now_ns - self._grip_lost_since) / 1e6 >= self.config.grip_release_ms:
            return Cause("grip-released", "handle released", Verdict.STOP)
        return None

    # ---------------------------------------------------------------- the verdict
    def assess(self, snap: Snapshot, motion: MotionState = MotionState()) -> Assessment:
        c = self.config
        causes: list[Cause] = []
        for role, err in snap.errors.items():
            verdict = (Verdict.GO if role in _NOTICE_ON_ERROR else
                       Verdict.SLOW if role in _SLOW_ON_ERROR else Verdict.FAULT)
            causes.append(Cause(f"{role}-error", f"{_ROLE_TEXT.get(role, role)} fault", verdict))
        for role, sample, limit in (("camera", snap.frame, c.camera_stale_ms),
                                    ("drive", snap.encoders, c.encoder_stale_ms),
                                    ("gyro", snap.gyro, c.gyro_stale_ms)):
            if role not in snap.errors:
                cause = self._stale(snap, role, sample, limit)
                if cause:
                    causes.append(cause)
        for check in (self._check_frame, self._check_encoders, self._check_gyro, self._check_grip):
            cause = check(snap)
            if cause:
                causes.append(cause)
        causes.extend(self._check_body(snap, motion))
        if snap.battery is not None:
            if snap.battery.fraction <= c.battery_critical_fraction:
                causes.append(Cause("battery-critical", "battery empty, stopping", Verdict.STOP))
            elif snap.battery.fraction <= c.battery_warn_fraction:
                causes.append(Cause("battery-low", f"battery low, {round(snap.battery.fraction * 100)} percent",
                                    Verdict.GO))
        if snap.gps is not None and (snap.now_ns - snap.gps.t_ns) / 1e6 > c.gps_stale_ms:
            causes.append(Cause("gps-lost", "no GPS position", Verdict.GO))
        if self._overrun_streak >= c.overrun_streak:
            causes.append(Cause("loop-overrun", "the computer is too slow", Verdict.FAULT))

        for cause in causes:
            if cause.verdict == Verdict.FAULT:
                self._latched.setdefault(cause.code, cause)
        active = {cause.code for cause in causes}
        held = [cause for code, cause in self._latched.items() if code not in active]
        verdict = max([cause.verdict for cause in causes + held], default=Verdict.GO)
        needs_go = bool(self._latched)
        cap = 0.0 if (verdict >= Verdict.STOP or needs_go) else (c.slow_speed_mps if verdict == Verdict.SLOW else None)
        self.last = Assessment(verdict, cap, causes + held, needs_go)
        return self.last
