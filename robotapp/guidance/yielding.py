"""Giving way to people (issue 6): from the moving-object tracks to a speed cap on what
guidance commands, and what the user hears.

Each confirmed track is assessed (moving.assess_tracks) against the robot going straight at
the speed guidance *wants* (not the capped speed: a robot that waits would otherwise see no
conflict, go, and stop again). A person on a collision course:
- within `wait_time_s` of the closest approach, or nearer than `wait_range_m`: the robot waits
  (cap 0, reached with the braking limit);
- farther off: the robot slows, to a cap that shrinks as the encounter nears;
- a person standing (or not moving enough to be confirmed again) in the path ahead keeps the
  wait until `hold_s` after the last conflict: the robot does not roll into someone who just
  stopped in front of it.
After the conflict the cap rises again with `resume_accel_mps2`. The user hears the label of
the encounter ("person ahead", "person crossing from the left", "... right") when a yield for
it starts, and feels the "stop" pattern when the robot comes to a wait. The supervisor keeps
its authority: GuideRobot.act() still caps what this returns.

Tracks that left the view (MovingStage.tracks with predicted_s > 0: carried at constant
velocity, their covariance growing, for a bounded time) count too, with their uncertainty as
a margin on the collision distance: a person crossing faster than robot speed x tan(half the
field of view) on a collision course drifts out of the view's side before the contact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hal.interfaces import PRIORITY_NAVIGATION
from hal.schema import setting
from robotapp.guidance.aside import AsideParams, StepAside
from robotapp.perception.moving import Encounter, EncounterParams, assess_tracks

__all__ = ["YieldParams", "YieldDecision", "YieldPolicy"]


@dataclass(frozen=True)
class YieldParams:
    enabled: bool = setting(True, doc="give way to people on a collision course")
    wait_time_s: float = setting(3.0, gt=0, doc="a collision course closer than this in time: wait")
    wait_range_m: float = setting(2.5, gt=0, doc="... or a person on it nearer than this: wait")
    slow_speed_mps: float = setting(0.4, ge=0, doc="cap while a farther collision course lasts")
    hold_s: float = setting(1.0, ge=0, doc="keep waiting this long after the last conflict")
    ahead_range_m: float = setting(2.0, gt=0, doc="a person in the path nearer than this is a conflict, moving or not")
    brake_mps2: float = setting(1.5, gt=0, doc="the cap falls no faster than this (user comfort; the drive limits too)")
    resume_accel_mps2: float = setting(0.5, gt=0, doc="the cap rises no faster than this after a yield")
    min_assess_speed_mps: float = setting(0.5, ge=0, doc="assess encounters as if going at least this fast")
    repeat_s: float = setting(6.0, gt=0, doc="the same message is not repeated within this time")
    unseen_sigmas: float = setting(1.0, ge=0, doc="a person predicted out of view (Track.predicted_s > 0) is a collision course when its closest approach is within collision_distance_m plus this many position sigmas")
    unseen_margin_max_m: float = setting(0.8, ge=0, doc="... that margin at most (a long-lost track does not stop the robot for ever)")
    encounter: EncounterParams = field(default_factory=EncounterParams)
    aside: AsideParams = field(default_factory=AsideParams)


@dataclass(frozen=True)
class YieldDecision:
    v_mps: float
    omega_rps: float
    yielding: bool
    reason: str
    encounter: Encounter | None = None


class YieldPolicy:
    def __init__(self, params: YieldParams | None = None, interaction=None):
        self.p = params or YieldParams()
        self.interaction = interaction
        self._cap = math.inf
        self._last_ns: int | None = None
        self._conflict_until_ns: int | None = None
        self._said: dict[str, int] = {}
        self._waiting = False
        self.aside = StepAside(self.p.aside)
        self.last: YieldDecision | None = None

    def reset(self) -> None:
        self._cap = math.inf
        self._last_ns = None
        self._conflict_until_ns = None
        self._waiting = False
        self.aside.reset()

    def aside_offset(self, now_ns: int, tracks, pose: tuple[float, float, float]) -> float:
        """The goal offset (rad, + left) for guidance this tick: stepping aside for a person
        walking head-on (aside.py). Said once as it starts."""
        before = self.aside.active_ids
        offset = self.aside.update(tracks, pose)
        if offset and not (self.aside.active_ids & before):
            self._say_text(f"person ahead, stepping {'left' if offset > 0 else 'right'}", now_ns)
        return offset

    # -------------------------------------------------------------- the target cap
    def target_cap(self, tracks, v_want_mps: float) -> tuple[float, Encounter | None]:
        """The speed cap the encounters call for now (inf: none), and the worst encounter."""
        p = self.p
        v = max(v_want_mps, p.min_assess_speed_mps)
        cap, worst = math.inf, None
        half = p.encounter.path_half_width_m
        for e, tr in zip(assess_tracks(tracks, v, p.encounter), [t for t in tracks if t.confirmed]):
            if tr.id in self.aside.active_ids:
                # walking head-on at the robot: waiting in their way helps no one; walk on, aside
                if p.aside.speed_mps < cap:
                    cap, worst = p.aside.speed_mps, e
                continue
            x, y = tr.position_m
            margin = self._unseen_margin(tr)
            in_path_near = 0 < x < p.ahead_range_m and abs(y) <= half + margin
            # a person out of view is where its prediction says, give or take its uncertainty
            collision = e.collision or (margin > 0 and e.closest_distance_m < p.encounter.collision_distance_m + margin
                                        and x + (tr.velocity_mps[0] - v) * e.time_to_closest_s >= -0.2)
            if not (collision or in_path_near):
                continue
            if in_path_near or e.time_to_closest_s <= p.wait_time_s or math.hypot(x, y) <= p.wait_range_m:
                c = 0.0
            else:
                c = p.slow_speed_mps
            if c < cap or worst is None:
                cap, worst = c, e
        return cap, worst

    def _unseen_margin(self, tr) -> float:
        """0 for a track the camera sees; for one predicted out of view, its position sigma
        (largest axis) times unseen_sigmas, at most unseen_margin_max_m."""
        if getattr(tr, "predicted_s", 0.0) <= 0:
            return 0.0
        sigma = math.sqrt(max(float(np.linalg.eigvalsh(np.asarray(tr.position_cov_m2)).max()), 0.0))
        return min(self.p.unseen_sigmas * sigma, self.p.unseen_margin_max_m)

    # -------------------------------------------------------------- per tick
    def apply(self, now_ns: int, tracks, v_mps: float, omega_rps: float) -> YieldDecision:
        """Cap guidance's (v, omega) for the people around. tracks: confirmed tracks (robot
        frame, at about now)."""
        p = self.p
        dt = 0.0 if self._last_ns is None else max(0.0, (now_ns - self._last_ns) / 1e9)
        self._last_ns = now_ns
        if dt > 0.5:
            self.reset()                      # not guiding for a while: start afresh
            self._last_ns = now_ns
            dt = 0.0
        if not p.enabled:
            return YieldDecision(v_mps, omega_rps, False, "")
        target, enc = self.target_cap(tracks or [], v_mps)
        if target < math.inf:
            until = now_ns + int(p.hold_s * 1e9)
            self._conflict_until_ns = until if target == 0.0 else self._conflict_until_ns
            self._say(enc, now_ns)
        elif self._conflict_until_ns is not None and now_ns < self._conflict_until_ns:
            target = 0.0                      # hold the wait a little after the conflict
        else:
            self._conflict_until_ns = None
        # slew the cap: down with the braking limit from the current speed, up with resume
        current = min(self._cap, max(v_mps, 0.0))
        if target < current:
            self._cap = max(target, current - p.brake_mps2 * dt)
        elif self._cap < math.inf:
            self._cap = min(target, self._cap + p.resume_accel_mps2 * dt)
            if self._cap >= max(v_mps, 0.0) and target == math.inf:
                self._cap = math.inf          # caught up with what guidance wants: released
        if self._cap == math.inf or v_mps <= self._cap:
            self._waiting = False
            d = YieldDecision(v_mps, omega_rps, False, "")
        else:
            v = max(0.0, self._cap)
            if v == 0.0 and not self._waiting:
                self._waiting = True
                if self.interaction is not None:
                    self.interaction.vibrate("stop", now_ns)
            # turning in place toward a person is no escape: keep steering only while rolling
            reason = "waiting for a person" if v == 0.0 else "slowing for a person"
            if v > 0.0 and enc is not None and enc.track_id in self.aside.active_ids:
                reason = "stepping aside for a person"
            d = YieldDecision(v, omega_rps if v > 0 else 0.0, True, reason, enc)
        self.last = d
        return d

    def _say(self, enc: Encounter | None, now_ns: int) -> None:
        if enc is None or enc.track_id in self.aside.active_ids:
            return                            # said as the step aside began
        self._say_text(enc.label or "person ahead", now_ns)

    def _say_text(self, text: str, now_ns: int) -> None:
        if self.interaction is None:
            return
        last = self._said.get(text)
        if last is not None and (now_ns - last) / 1e9 < self.p.repeat_s:
            return
        self._said[text] = now_ns
        self.interaction.say(text, PRIORITY_NAVIGATION, now_ns, key="person")
