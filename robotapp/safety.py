"""The supervisor: the one authority that may veto motion.

Each tick it looks at the age of every sample and every device error, the grip and the
battery, and gives a verdict: GO, SLOW, STOP or FAULT, with the reasons. A STOP is latched
until its cause is gone; a FAULT (and an emergency stop by voice) until the cause is gone
AND the user says go. Guidance may only move within the verdict's speed cap.
"""
from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, field

from hal.schema import setting
from robotapp.snapshot import Snapshot

log = logging.getLogger("robotapp.safety")


@dataclass(frozen=True)
class SafetyConfig:
    camera_stale_ms: float = setting(200.0, gt=0, doc="a frame older than this stops the robot")
    encoder_stale_ms: float = setting(100.0, gt=0)
    gyro_stale_ms: float = setting(100.0, gt=0)
    startup_grace_ms: float = setting(1500.0, ge=0, doc="time devices get to deliver a first sample")
    grip_release_ms: float = setting(500.0, gt=0, doc="grip released this long stops the robot")
    battery_warn_fraction: float = setting(0.20, ge=0, le=1)
    battery_critical_fraction: float = setting(0.07, ge=0, le=1)
    slow_speed_mps: float = setting(0.4, gt=0, doc="speed cap of a SLOW verdict")
    overrun_streak: int = setting(5, ge=1, doc="this many overrunning ticks in a row is a fault")

    def __post_init__(self):
        if self.battery_critical_fraction > self.battery_warn_fraction:
            raise ValueError("battery_critical_fraction must not exceed battery_warn_fraction")


class Verdict(enum.IntEnum):
    GO = 0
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
    needs_go: bool = False                 # a latched fault waits for the user's "go"

    @property
    def may_move(self) -> bool:
        return self.verdict <= Verdict.SLOW and not self.needs_go


# Which stale or failed role is a FAULT (cannot see, cannot measure motion) and its words.
_ROLE_TEXT = {
    "camera": "camera", "ground_camera": "ground camera", "drive": "wheels", "gyro": "gyro",
    "cane": "handle sensor", "haptic": "vibration motor", "speech_in": "microphone",
    "speech_out": "speaker", "gps": "GPS", "battery": "battery monitor",
}
# Roles whose loss does not stop the robot: it can still guide safely without them.
_DEGRADE_ONLY = {"gps", "battery", "speech_in", "speech_out", "haptic", "ground_camera"}


class Supervisor:
    def __init__(self, config: SafetyConfig, start_ns: int):
        self.config = config
        self.start_ns = start_ns
        self._grip_lost_since: int | None = None
        self._latched: dict[str, Cause] = {}        # faults waiting for "go"
        self._overrun_streak = 0
        self.last = Assessment(Verdict.STOP, 0.0, [Cause("starting", "starting", Verdict.STOP)])

    def note_overrun(self, overran: bool) -> None:
        self._overrun_streak = self._overrun_streak + 1 if overran else 0

    def user_said_go(self) -> list[str]:
        """Clear latched faults whose cause is gone; return the codes still active."""
        cleared = list(self._latched)
        self._latched.clear()
        return cleared

    def emergency_stop(self) -> None:
        self._latched["user-stop"] = Cause("user-stop", "you said stop", Verdict.STOP)

    def _stale(self, snap: Snapshot, role: str, sample, limit_ms: float) -> Cause | None:
        age_ms = None if sample is None else (snap.now_ns - sample.t_ns) / 1e6
        in_grace = (snap.now_ns - self.start_ns) / 1e6 < self.config.startup_grace_ms
        if sample is None and in_grace:
            return Cause(f"{role}-waiting", f"waiting for the {_ROLE_TEXT[role]}", Verdict.STOP)
        if age_ms is None or age_ms > limit_ms:
            return Cause(f"{role}-stale", f"the {_ROLE_TEXT[role]} stopped sending", Verdict.FAULT)
        return None

    def assess(self, snap: Snapshot) -> Assessment:
        c = self.config
        causes: list[Cause] = []
        for role, err in snap.errors.items():
            verdict = Verdict.SLOW if role in _DEGRADE_ONLY else Verdict.FAULT
            causes.append(Cause(f"{role}-error", f"{_ROLE_TEXT.get(role, role)} fault", verdict))
        for role, sample, limit in (("camera", snap.frame, c.camera_stale_ms),
                                    ("drive", snap.encoders, c.encoder_stale_ms),
                                    ("gyro", snap.gyro, c.gyro_stale_ms)):
            if role in snap.errors:
                continue
            cause = self._stale(snap, role, sample, limit)
            if cause:
                causes.append(cause)
        if "cane" not in snap.errors:
            cane = snap.cane
            if cane is None or not cane.grip:
                if self._grip_lost_since is None:
                    self._grip_lost_since = snap.now_ns
                if (snap.now_ns - self._grip_lost_since) / 1e6 >= c.grip_release_ms or cane is None:
                    causes.append(Cause("grip-released", "handle released", Verdict.STOP))
            else:
                self._grip_lost_since = None
        if snap.battery is not None:
            if snap.battery.fraction <= c.battery_critical_fraction:
                causes.append(Cause("battery-critical", "battery empty", Verdict.STOP))
            elif snap.battery.fraction <= c.battery_warn_fraction:
                causes.append(Cause("battery-low", "battery low", Verdict.SLOW))
        if self._overrun_streak >= c.overrun_streak:
            causes.append(Cause("loop-overrun", "computer too slow", Verdict.FAULT))
        for cause in causes:
            if cause.verdict == Verdict.FAULT:
                self._latched.setdefault(cause.code, cause)
        active_codes = {cause.code for cause in causes}
        latched = [cause for code, cause in self._latched.items() if code not in active_codes]
        verdict = max([cause.verdict for cause in causes], default=Verdict.GO)
        needs_go = bool(self._latched)
        cap = None
        if verdict >= Verdict.STOP or needs_go:
            cap = 0.0
        elif verdict == Verdict.SLOW:
            cap = c.slow_speed_mps
        self.last = Assessment(verdict, cap, causes + latched, needs_go)
        return self.last
