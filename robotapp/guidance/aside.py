"""Stepping aside for someone walking head-on (issue 6).

Waiting helps against a person crossing the path: they walk on out of it. It does not help
against one walking straight at the robot: they reach a robot that stands as surely as one
that walks, and the user, a cane's length behind on the robot's own path, is in their way too.
So for an oncoming person (a confirmed track whose walk over the ground points at the robot,
faster than `oncoming_min_speed_mps` by `speed_sigmas` of its velocity's uncertainty: a track
just confirmed, or a false one on a wall, knows little of where it goes) whose line may pass
nearer than `clear_m` to the robot or to the user (its offset less `line_sigmas` of its
uncertainty: the track's sideways velocity sigma times the time to meet), the way the user
wants to go is shifted `offset_deg` to the side away from that line (to `default_side`, the
side people keep to, unless the track places the robot on the other side with
`side_confidence`; one side for the whole step, whatever tracks come and go), for free roving
to steer by (it still keeps clear of everything else), until both the robot and the user are
clear of the line or the person has passed the user. The user is
where the robot was `user_trail_m` back along its path (the sim's user and a real one follow
the robot's path), so that point has to leave the line too, not just the robot.

The robot walks on meanwhile (at most `speed_mps`): the sideways distance it gains before the
meeting grows with its speed, and the user only leaves the line once the robot has walked a
cane's length beyond where it turned.
"""
from __future__ import annotations

import collections
import math
import statistics
from dataclasses import dataclass
from typing import Literal

from hal.schema import setting
from robotapp.perception.looming import ID_BASE as LOOMING_ID_BASE

__all__ = ["AsideParams", "StepAside"]


@dataclass(frozen=True)
class AsideParams:
    enabled: bool = setting(True, doc="step aside for a person walking head-on (waiting in their way helps no one)")
    oncoming_min_speed_mps: float = setting(0.4, gt=0, doc="a person walking toward the robot at least this fast over the ground is oncoming")
    oncoming_max_angle_deg: float = setting(35.0, gt=0, le=90, doc="... their walk within this of straight at the robot (its sideways speed less the same sigmas)")
    horizon_s: float = setting(8.0, gt=0, doc="... and the meeting within this time")
    speed_sigmas: float = setting(2.0, ge=0, doc="... that speed toward the robot beyond the least by this many of its sigmas (a track just confirmed knows little of its velocity: no step aside on a guess)")
    looming_speed_sigmas: float = setting(1.0, ge=0, doc="... this many for the looming test's tracks: confirmed only once walking at the robot (looming.py), their speed's sigma loose by design (at two, a walker it tracked from 5.6 m in sidewalk, seed 1, was waited for, and walked into the robot)")
    clear_m: float = setting(0.8, gt=0, doc="the robot and the user keep this far from an oncoming person's line (centre to centre)")
    line_sigmas: float = setting(1.0, ge=0, doc="... the line's offset less this many of its sigmas (the track's sideways velocity sigma times the time to meet)")
    user_trail_m: float = setting(1.2, gt=0, doc="the user is this far back along the robot's path (cane and arm)")
    offset_deg: float = setting(45.0, gt=0, le=80, doc="the way on is shifted this far to the side while stepping aside")
    default_side: Literal["right", "left"] = setting("right", doc="the side to step to when the robot is on the person's line")
    side_confidence: float = setting(0.84, ge=0.5, lt=1, doc="... or when the track's side of the line is right with less than this probability (its sideways velocity is that uncertain)")
    speed_mps: float = setting(0.7, gt=0, doc="top speed while stepping aside")
    path_step_m: float = setting(0.05, gt=0, doc="the robot's path is remembered at this spacing (where the user walks)")


def _side_of_line(px: float, py: float, ux: float, uy: float, qx: float, qy: float) -> tuple[float, float]:
    """Distance of point q from the line through p along the unit vector u, and the sign of
    q's side in robot axes (+1: toward +y, the left), all in the robot frame."""
    dx, dy = qx - px, qy - py
    along = dx * ux + dy * uy
    nx, ny = dx - along * ux, dy - along * uy
    return math.hypot(nx, ny), (1.0 if ny > 0 else -1.0) if abs(ny) > 1e-9 else 0.0


class StepAside:
    def __init__(self, params: AsideParams | None = None):
        self.p = params or AsideParams()
        # the robot's path in the odometry frame, newest last, long enough to hold the user's place
        self._path: collections.deque[tuple[float, float]] = collections.deque(
            maxlen=int(2 * self.p.user_trail_m / self.p.path_step_m) + 2)
        self._side: dict[int, float] = {}        # track id -> the side chosen for it (kept while it lasts)
        self.active_ids: set[int] = set()        # the tracks stepped aside from this tick
        self.offset_rad = 0.0
        self._stepping: float | None = None      # the side of the step aside under way
        self._side_z = statistics.NormalDist().inv_cdf(self.p.side_confidence)

    def reset(self) -> None:
        self._path.clear()
        self._side.clear()
        self._stepping = None
        self.active_ids = set()
        self.offset_rad = 0.0

    def user_point(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """Where the user is, robot frame: user_trail_m back along the path walked (straight
        behind where the path is shorter than that)."""
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        left = self.p.user_trail_m
        qx, qy = x, y
        for px, py in reversed(self._path):
            step = math.hypot(px - qx, py - qy)
            if step >= left:
                k = left / step
                qx, qy = qx + k * (px - qx), qy + k * (py - qy)
                left = 0.0
                break
            left -= step
            qx, qy = px, py
        dx, dy = qx - x, qy - y
        ux, uy = c * dx + s * dy, -s * dx + c * dy
        return ux - left, uy     # the part of the trail not walked yet lies straight behind

    def _remember(self, pose) -> None:
        x, y = pose[0], pose[1]
        if not self._path or math.hypot(x - self._path[-1][0], y - self._path[-1][1]) >= self.p.path_step_m:
            self._path.append((x, y))

    def update(self, tracks, pose: tuple[float, float, float]) -> float:
        """The goal offset (rad, + is left; 0: none) for this tick's tracks (robot frame)."""
        p = self.p
        self._remember(pose)
        self.active_ids = set()
        self.offset_rad = 0.0
        if not p.enabled:
            return 0.0
        ux_user, uy_user = self.user_point(pose)
        cos_max = math.cos(math.radians(p.oncoming_max_angle_deg))
        best = None                               # (time to meet, side) of the nearest encounter
        for tr in tracks or []:
            if not tr.confirmed:
                continue
            x, y = tr.position_m
            vx, vy = tr.velocity_mps
            r, speed = math.hypot(x, y), math.hypot(vx, vy)
            if x <= ux_user or r < 1e-6 or speed < p.oncoming_min_speed_mps:
                self._side.pop(tr.id, None)       # passed the user (or standing): over
                continue
            bx, by = -x / r, -y / r               # the bearing from it to the robot
            toward = vx * bx + vy * by            # its speed toward the robot over the ground
            cov = tr.velocity_cov_m2
            sigma = math.sqrt(max(0.0, bx * bx * cov[0][0] + 2 * bx * by * cov[0][1] + by * by * cov[1][1]))
            k = p.looming_speed_sigmas if tr.id >= LOOMING_ID_BASE else p.speed_sigmas
            # its walk within oncoming_max_angle_deg of straight at the robot, on its sideways
            # speed less the same sigmas: the sideways velocity of a track just confirmed is as
            # uncertain as the rest (sidewalk, seed 3: a walker head-on read 1.5 +- 0.8 m/s
            # sideways, "crossing"; the robot waited in their way and was walked into)
            sideways = abs(vx * by - vy * bx)
            sigma_side = math.sqrt(max(0.0, by * by * cov[0][0] - 2 * bx * by * cov[0][1] + bx * bx * cov[1][1]))
            sideways_least = max(0.0, sideways - k * sigma_side)
            oncoming = (toward - k * sigma >= p.oncoming_min_speed_mps
                        and toward >= cos_max * math.hypot(toward, sideways_least) and r / toward <= p.horizon_s)
            if not (oncoming or tr.id in self._side):
                continue                          # (once stepped aside from, until it has passed the user)
            ux, uy = vx / speed, vy / speed
            d_robot, side_robot = _side_of_line(x, y, ux, uy, 0.0, 0.0)
            d_user, _ = _side_of_line(x, y, ux, uy, ux_user, uy_user)
            t_meet = r / max(toward, p.oncoming_min_speed_mps)
            # the line's offset at the robot is uncertain by the track's sideways velocity sigma
            # times the time to meet (a walker first tracked at 5.7 m read 0.3 +- 0.97 m/s
            # sideways: its line "passed" 1.2 m beside the robot, which waited in its way)
            sigma_off = t_meet * sigma_side
            if min(d_robot, d_user) - p.line_sigmas * sigma_off >= p.clear_m:
                continue                          # both are out of its way
            side = self._side.get(tr.id, self._stepping)
            if side is None:
                # Away from the line only where the track knows well enough which side of it the
                # robot is; otherwise the default side, the one people keep to.
                known = d_robot > max(0.05, self._side_z * sigma_off)
                side = side_robot if known else (-1.0 if p.default_side == "right" else 1.0)
            # one side for the whole step aside: a person's track may be lost and found again
            # under a new id, or a second one start on them, and a step aside that changes its
            # side halfway crosses the line it was leaving
            self._side[tr.id] = side
            self.active_ids.add(tr.id)
            if best is None or t_meet < best[0]:
                best = (t_meet, side)
        live = {tr.id for tr in tracks or []}
        self._side = {i: s for i, s in self._side.items() if i in live}
        self._stepping = best[1] if best is not None else None
        if best is not None:
            self.offset_rad = best[1] * math.radians(p.offset_deg)
        return self.offset_rad
