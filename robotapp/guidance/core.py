"""Guidance: from the percept, the pose and the cane to (v, omega), and what to tell the user.

Modes: `free` (free roving, seed 000) and `corridor` (flow balancing, seed 002); a commanded
turn (voice) sets a goal heading; a turn around is done on the spot. The supervisor keeps
its authority: GuideRobot.act() caps what this returns."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.interfaces import PRIORITY_NAVIGATION, PRIORITY_SAFETY
from robotapp.guidance.backing import BackingUp
from robotapp.guidance.corridor import balance, grid_ttt
from robotapp.guidance.free import FreeRoving
from robotapp.guidance.kinematics import DriveLimiter
from robotapp.guidance.pace import Pace
from robotapp.guidance.sweep import BodySweep
from robotapp.perception.egomotion import wrap_angle


@dataclass
class Decision:
    v_mps: float
    omega_rps: float
    reason: str


class Guidance:
    def __init__(self, gc, drive, image_size: tuple[int, int], interaction=None):
        self.gc = gc
        self.image_size = image_size
        self.drive = drive
        self.interaction = interaction
        half = drive.footprint_width_m / 2 + gc.clearance_margin_m
        self.free = FreeRoving(gc, half, drive.footprint_length_m / 2, drive.footprint_width_m / 2 + gc.tight_margin_m,
                               drive.footprint_width_m / 2)
        self.pace = Pace(gc)
        self.limiter = DriveLimiter(gc, drive)
        self.sweep = BodySweep(drive.footprint_length_m, drive.footprint_width_m,
                               getattr(drive, "footprint_offset_m", 0.0), gc.sweep_margin_m, gc.sweep_horizon_s,
                               math.radians(gc.sweep_min_turn_deg), max_omega_rps=gc.max_omega_rps)
        self.backing = BackingUp(gc)
        self._obstacles = np.zeros((0, 2))             # the newest percept's remembered obstacles, robot frame
        self._free_points: np.ndarray | None = None    # ... and the floor it remembers seen free
        self._xy = (0.0, 0.0)                          # odometry position of this tick
        self._handle_pushed = False                    # the cane's lower limit switch this tick
        self._handle_pulled = False                    # ... and its upper one
        self._percept = None                           # this tick's
        self.mode = gc.mode
        self.goal_heading_rad: float | None = None     # odometry frame
        self.target_heading_rad: float | None = None
        self._spin = False                             # turning on the spot to the goal
        self._aside_line: tuple[float, float, float] | None = None   # (x, y, heading): the way before a step aside
        # the goal while its way was last open (odometry frame), and where the robot was when
        # its way opened again (None: still blocked); with [guide] goal_hold
        self._goal_before_block: float | None = None
        self._goal_open_xy: tuple[float, float] | None = None
        self._last_ns: int | None = None
        self._blocked_since: int | None = None
        self._block_say_ns: int | None = None           # when this block is to be said, if it holds
        self._blocked_turned = False
        self._vetoed_since: int | None = None          # what guidance wanted, the sweep has vetoed since then
        self._veto_look = False                        # looking because of that veto, until the look is done
        self._look_side: float | None = None           # the side the last look turned to
        self._look_until_ns: int | None = None         # ... kept until then
        self._look_flips = 0                           # looks a settled obstacle turned back, this blocked spell
        self._flip_headings: list[float] = []          # the headings of the last looks turned back, this spell
        self._spell_ns: int | None = None              # when this blocked spell began (looks included)
        self._walk_heading_rad: float | None = None    # the heading it last walked forward along
        self._unturn_to: float | None = None           # a back-off waits until it has turned back to this
        self._now_ns = 0
        self._pace_bound = False                       # last tick wanted the full pace (no obstacle, no turn)
        self._pending: tuple[float, int] | None = None  # (target heading, start time) of an announced turn
        self._warned: dict[str, bool] = {}
        self._ttt = np.array([np.nan, np.nan, np.nan])
        self.last_reason = ""
        self.last_limits = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------ commands (voice hooks)
    def set_mode(self, mode: str, now_ns: int = 0) -> None:
        if mode not in ("free", "corridor"):
            raise ValueError(f"unknown guidance mode {mode!r}")
        self.mode = mode
        self.free.reset()
        self._say(f"{mode} mode", PRIORITY_NAVIGATION, now_ns, "mode")

    def adjust_pace(self, steps: int, now_ns: int = 0) -> float:
        return self.pace.adjust(steps)

    def turn(self, direction: str, heading_rad: float, now_ns: int = 0) -> None:
        """'left' / 'right' (90 degrees) or 'around' (180, on the spot)."""
        delta = {"left": math.pi / 2, "right": -math.pi / 2, "around": math.pi}[direction]
        base = self.goal_heading_rad if self.goal_heading_rad is not None else heading_rad
        self.goal_heading_rad = wrap_angle(base + delta)
        self._spin = direction == "around"
        self._aside_line = None
        self._goal_before_block = self._goal_open_xy = None
        self.free.reset()
        self._say(f"turning {direction}", PRIORITY_NAVIGATION, now_ns, "turn")
        self._vibrate("turn", now_ns)

    def back_off(self, heading_rad: float) -> None:
        """After a contact, on the user's go: announce, back off back_max_m, then guide on.
        If it had turned on the spot since it last walked (a stall while turning to look), it
        first turns back to the heading it walked along: straight back from there is the way
        it came, known free; straight back from the turned heading is where it never looked
        (soak-hall, 591 s: it backed into the bare wall behind it, and its rear contacts then
        kept it from backing at all)."""
        walk = self._walk_heading_rad
        if walk is not None and abs(wrap_angle(walk - heading_rad)) > math.radians(10):
            self._unturn_to = walk
            self._say("turning back, then backing up", PRIORITY_SAFETY, self._now_ns, "unturn")   # before it turns
            self._vibrate("turn", self._now_ns)
        else:
            self.backing.request()

    def hold(self) -> None:
        """Not guiding: the drive is stopped by the robot; start again from rest."""
        self.limiter.reset()
        self._last_ns = None
        self._pending = None
        self._blocked_since = None
        self._block_say_ns = None
        self._new_spell()
        self._vetoed_since = None
        self._veto_look = False
        self._unturn_to = None
        self.backing.reset()

    # ------------------------------------------------------------ helpers
    def _say(self, text, priority, now_ns, key):
        if self.interaction is not None:
            self.interaction.say(text, priority, now_ns, key=key)

    def _vibrate(self, name, now_ns):
        if self.interaction is not None:
            self.interaction.vibrate(name, now_ns)

    def _warn_obstacles(self, percept, now_ns: int) -> None:
        """'obstacle on your left' when the obstacle map's nearest level first rises in a sector."""
        gc = self.gc
        ang, prox = percept.om_angle_rad, percept.om_prox
        third = (ang.max() - ang.min()) / 6 if ang.size else 0
        for name, sel in (("left", ang > third), ("right", ang < -third), ("ahead", np.abs(ang) <= third)):
            level = float(prox[sel].max()) if sel.any() else 0.0
            hot = level >= gc.obstacle_warn_prox and level > percept.pc.om_unknown
            if hot and not self._warned.get(name):
                text = "obstacle ahead" if name == "ahead" else f"obstacle on your {name}"
                self._say(text, PRIORITY_NAVIGATION, now_ns, f"obstacle-{name}")
            self._warned[name] = hot

    # ------------------------------------------------------------ the decision
    def step(self, now_ns: int, percept, pose: tuple[float, float, float], cane, v_meas_mps: float,
             goal_offset_rad: float = 0.0) -> Decision:
        """goal_offset_rad: the way on is shifted by this for now (stepping aside for a person,
        aside.py); the goal itself does not follow the shift."""
        gc = self.gc
        dt = 1 / 30 if self._last_ns is None else max(1e-3, (now_ns - self._last_ns) / 1e9)
        self._last_ns = now_ns
        self._now_ns = now_ns
        self._obstacles = percept.memory_points if percept is not None else np.zeros((0, 2))
        self._percept = percept
        self._xy = (pose[0], pose[1])
        self._handle_pushed = bool(getattr(cane, "lower", False))
        self._handle_pulled = bool(getattr(cane, "upper", False))
        self._free_points = getattr(percept, "free_points", None) if percept is not None else None
        heading = pose[2]
        if v_meas_mps > gc.min_speed_mps * 0.75:
            self._walk_heading_rad = heading
        if self.goal_heading_rad is None:
            self.goal_heading_rad = heading
        if self.target_heading_rad is None:
            self.target_heading_rad = heading
        # the pace rises while the robot walks at it, or ramps up to it as commanded (only the
        # acceleration limit holds it back, which no push should be blamed on); not while an
        # obstacle, a turn or a safety stop holds it back
        # (the measured speed trails the command by the motors' lag while it accelerates)
        trail_mps = gc.max_accel_mps2 * gc.ramp_lag_s
        ramping = (self._pace_bound and self.limiter.v_mps > 0.0
                   and v_meas_mps >= 0.9 * self.limiter.v_mps - trail_mps)
        self._pace_bound = False
        pace = self.pace.update(cane, dt, moving_at_pace=v_meas_mps >= 0.9 * self.pace.pace_mps or ramping)
        if pace <= 0.0:
            return self._out(0.0, 0.0, dt, "no grip")
        if percept is None:
            return self._out(0.0, 0.0, dt, "waiting for vision")
        if self._unturn_to is not None:
            err = wrap_angle(self._unturn_to - heading)
            omega = math.copysign(min(gc.turn_rate_rps, gc.heading_gain_per_s * abs(err)), err)
            if abs(err) > math.radians(5) and not self.sweep.hits(self._obstacles, 0.0, omega):
                return self._out(0.0, omega, dt, "turning back before backing off")
            self._unturn_to = None                # turned back (or that turn is not clear): back off now
            self.backing.request()
        goal_rel = wrap_angle(self.goal_heading_rad + goal_offset_rad + self._rejoin(goal_offset_rad) - heading)
        if self._spin:
            if abs(goal_rel) < math.radians(12):
                self._spin = False
                self.target_heading_rad = self.goal_heading_rad
            else:
                omega = math.copysign(gc.turn_rate_rps, goal_rel)
                if self.sweep.hits(self._obstacles, 0.0, omega) and not self.sweep.hits(self._obstacles, 0.0, -omega):
                    omega = -omega            # the other way round: that way swings the body into something
                return self._out(0.0, omega, dt, "turning on the spot")
        if self.mode == "free":
            self._warn_obstacles(percept, now_ns)
        prev_rel = wrap_angle(self.target_heading_rad - heading)
        omega_extra = 0.0
        reason = "free"
        choice = None
        if self.mode == "corridor":
            sig = self._corridor(percept)
            clear_ahead = self.free.clearance(percept.memory_points, 0.0)
            if sig is not None and not sig.wall_ahead and clear_ahead >= self.free.safe_clearance_m() + 0.5:
                self.target_heading_rad = heading
                omega_extra = -gc.balance_gain * sig.control
                rel, clear, reason = 0.0, clear_ahead, "corridor"
                seen = self.free.seen(getattr(percept, "free_points", None), 0.0)
                seen = clear if seen is None else min(clear, seen)
                self.free.reset()
            else:
                choice = self.free.choose(percept, goal_rel, prev_rel, v_meas_mps)
                reason = "corridor: wall ahead"
        else:
            choice = self.free.choose(percept, goal_rel, prev_rel, v_meas_mps)
        if self._veto_look or (self._vetoed_since is not None
                               and (now_ns - self._vetoed_since) / 1e9 >= gc.blocked_wait_s):
            # the way guidance chose needs a turn the body's sweep has vetoed for a while (it
            # would swing a corner into something), and standing there helps no one: stop and
            # look, the way the sweep allows (soak-hall, 221 s: it stood for ever wanting a left
            # turn, with the right turn clear)
            self._veto_look = True
            return self._blocked(now_ns, dt, percept, heading)
        if choice is not None:
            # truly blocked; and once blocked, blocked until a way is safe again or has
            # unblock_room_m more room to creep into (hysteresis: a flickering view must not reset
            # the wait-and-look every other frame; but turning on the spot to look teaches no
            # depth, so a way free of obstacles with its floor unseen is only learnt by creeping)
            creep_m = gc.stop_distance_m + gc.creep_room_m
            if not choice.safe and (choice.clearance_m < creep_m or (
                    self._blocked_since is not None and choice.clearance_m < creep_m + gc.unblock_room_m)):
                return self._blocked(now_ns, dt, percept, heading)
            rel, clear, seen = choice.heading_rel_rad, choice.clearance_m, choice.speed_clearance_m
            new_target = wrap_angle(heading + rel)
            if choice.safe:
                rel = self._announce(now_ns, new_target, heading, prev_rel, percept)
            else:                                 # tight: keep moving slowly toward the most open way
                self._pending = None
                self.target_heading_rad = new_target
                reason = "creeping"
        if v_meas_mps > gc.min_speed_mps * 0.75 and (choice is None or choice.safe) and self._aside_line is None:
            self._relax_goal(percept, heading, dt)     # only while it walks: turning on the spot is no new 'straight on'
        self._blocked_since = None
        self._block_say_ns = None
        self._blocked_turned = False
        self._new_spell()
        if (choice is None or choice.safe) and (self._look_until_ns is None or now_ns >= self._look_until_ns):
            self._look_side = None
        err = rel
        omega = gc.heading_gain_per_s * err + omega_extra
        room = max(0.0, clear - gc.stop_distance_m)              # to the first obstacle
        reach = max(0.0, min(clear, seen) - gc.stop_distance_m)  # ... or to the end of the floor seen free
        # slow as the time to the stop distance falls (seed 000), and never faster than the
        # robot could stop comfortably within the floor it has seen free
        v = min(pace, room / gc.slow_ttc_s, math.sqrt(2 * gc.max_decel_mps2 * room),
                math.sqrt(2 * gc.comfort_decel_mps2 * reach))
        self.last_limits = (pace, room, reach)
        if choice is not None and choice.tight:
            v = min(v, gc.tight_speed_mps)                        # a narrow way: slowly, so small errors stay small
        v *= max(0.3, math.cos(min(abs(err), math.pi / 2)))      # slow while turning hard
        self._pace_bound = v >= 0.9 * pace                       # the user's pace is what limits it
        if v < gc.min_speed_mps:
            # keep moving slowly (flow needs motion to see) while there is room at all
            # (creeping along a heading with no floor seen free is allowed where the view has
            # texture: free.choose returns a clearance of 0 for a heading it has not looked along)
            v = gc.min_speed_mps if room >= gc.creep_room_m - 1e-9 else 0.0
        return self._out(v, omega, dt, reason)

    def _rejoin(self, goal_offset_rad: float) -> float:
        """Stepping aside is no new way on: the robot returns to the line it walked before (a
        guide dog does), aiming at it aside_rejoin_m ahead, and the goal does not relax to the
        step's heading meanwhile (in `sidewalk` it did, and after the step the robot walked its
        user along the road, 2.2 m to the right). Returns the goal's correction (rad)."""
        gc = self.gc
        x, y = self._xy
        if goal_offset_rad:
            if self._aside_line is None:
                self._aside_line = (x, y, self.goal_heading_rad)
            return 0.0
        if self._aside_line is None:
            return 0.0
        x0, y0, g = self._aside_line
        off = -math.sin(g) * (x - x0) + math.cos(g) * (y - y0)      # left of the line, m
        along = math.cos(g) * (x - x0) + math.sin(g) * (y - y0)
        if abs(off) < gc.aside_rejoin_tolerance_m or along > gc.aside_rejoin_max_m:
            self._aside_line = None                   # back on it (or it is long gone: walk on from here)
            return 0.0
        return -math.atan2(off, gc.aside_rejoin_m)

    def _goal_way_open(self, percept, goal_rad: float, heading: float) -> bool:
        """Nothing seen in the way of goal_rad for goal_hold_clear_m, and its floor seen free
        enough to walk."""
        gc = self.gc
        rel = wrap_angle(goal_rad - heading)
        if self.free.clearance(percept.memory_points, rel) < gc.goal_hold_clear_m:
            return False
        seen = self.free.seen(getattr(percept, "free_points", None), rel)
        return seen is None or seen >= self.free.safe_clearance_m()

    def _relax_goal(self, percept, heading: float, dt: float) -> None:
        """The way the user wants to go follows the way the building lets them go: when the
        robot has turned to follow a corridor or round a corner, that becomes the new
        'straight on' after goal_relax_s (a voice turn sets it at once). With goal_hold it
        relaxes only while its own way is blocked; and when the way it had before the block is
        open again (less than goal_restore_max_deg back, within goal_restore_within_m of where
        the goal's way opened), the block was a passing one (a person, a post) and the goal
        returns to what it was: relaxing toward each avoidance's heading adds up (session 18's
        step aside, on `sidewalk` seed 0, led the user onto the road that way)."""
        gc = self.gc
        if self.goal_heading_rad is None or self._spin:
            return
        goal, before = self.goal_heading_rad, self._goal_before_block
        if gc.goal_hold and self._goal_way_open(percept, goal, heading):
            if before is None:
                return
            if self._goal_open_xy is None:
                self._goal_open_xy = self._xy
            walked = math.dist(self._xy, self._goal_open_xy)
            if abs(wrap_angle(before - goal)) > math.radians(gc.goal_restore_max_deg) or walked > gc.goal_restore_within_m:
                self._goal_before_block = self._goal_open_xy = None       # the new way is the way on
            elif self._goal_way_open(percept, before, heading):
                self.goal_heading_rad = before
                self._goal_before_block = self._goal_open_xy = None
            return
        if gc.goal_hold:
            self._goal_open_xy = None
            if before is None:
                self._goal_before_block = goal
        k = min(1.0, dt / gc.goal_relax_s)
        self.goal_heading_rad = wrap_angle(goal + k * wrap_angle(heading - goal))

    def _announce(self, now_ns: int, new_target: float, heading: float, prev_rel: float, percept) -> float:
        """Turns are announced before they happen: a big new turn is said and vibrated, and
        the robot keeps its heading for announce_lead_s if that way is still clear."""
        gc = self.gc
        turn = wrap_angle(new_target - self.target_heading_rad)
        if self._pending is not None:
            target, t0 = self._pending
            if (now_ns - t0) / 1e9 >= gc.announce_lead_s or abs(wrap_angle(new_target - target)) > math.radians(gc.announce_min_deg):
                self._pending = None
                self.target_heading_rad = new_target
                return wrap_angle(new_target - heading)
            return prev_rel
        if abs(turn) >= math.radians(gc.announce_min_deg):
            side = "left" if turn > 0 else "right"
            self._say(f"turning {side}", PRIORITY_NAVIGATION, now_ns, f"turn-{side}")
            self._vibrate("turn", now_ns)
            still_clear = self.free.open_m(percept, prev_rel) >= self.free.safe_clearance_m() + 0.5
            if gc.announce_lead_s > 0 and still_clear:
                self._pending = (new_target, now_ns)
                return prev_rel
        self.target_heading_rad = new_target
        return wrap_angle(new_target - heading)

    def _blocked(self, now_ns: int, dt: float, percept, heading: float) -> Decision:
        """No section is safe: stop, say so, and after a while turn toward the more open
        side to look again (flow needs motion to see)."""
        gc = self.gc
        if self._spell_ns is None:
            self._spell_ns = now_ns
        if self._blocked_since is None:
            self._blocked_since = now_ns
            self._block_say_ns = now_ns + int(gc.block_say_s * 1e9)
        if self._block_say_ns is not None and now_ns >= self._block_say_ns:
            # it brakes at once, but says so once the block has held: a block of a tick, gone
            # before the walk slowed much, is no stop (two-obstacles with rot_min_vectors: the
            # user heard "stopping" while the robot walked on at 0.7 m/s)
            self._block_say_ns = None
            self._say("no safe way. stopping", PRIORITY_SAFETY, now_ns, "no-way")
            self._vibrate("stop", now_ns)
        if self.hemmed_in:
            # the looks have swung between walls the body would hit on either side: looking on
            # finds nothing new (soak-hall, 623 s: in a corner, facing the wall)
            return self._out(0.0, 0.0, dt, "no safe way: hemmed in")
        if not self._blocked_turned and (now_ns - self._blocked_since) / 1e9 >= gc.blocked_wait_s:
            left, right = self._openness(percept)
            side = 1.0 if left >= right else -1.0
            keep = self._look_until_ns is not None and now_ns < self._look_until_ns
            if self._look_side is not None and (keep or abs(left - right) < 0.2 * max(left + right, 1e-6)):
                # keep looking the same way: what it just turned from it has seen, and sweeping
                # back and forth at a dead end finds nothing new
                side = self._look_side
            off = wrap_angle(heading - self.goal_heading_rad) if self.goal_heading_rad is not None else 0.0
            if abs(off) > math.radians(gc.look_max_off_goal_deg):
                side = -math.copysign(1.0, off)          # do not turn the user around: look back toward the goal
            self._look_side = side
            self._look_until_ns = now_ns + int(gc.look_keep_s * 1e9)
            self.target_heading_rad = wrap_angle(heading + side * math.radians(gc.blocked_turn_deg))
            self._blocked_turned = True
            self._say("turning left to look" if side > 0 else "turning right to look", PRIORITY_NAVIGATION, now_ns, "look")
        if self._blocked_turned:
            err = wrap_angle(self.target_heading_rad - heading)
            if abs(err) > math.radians(5):
                omega = math.copysign(min(gc.turn_rate_rps, gc.heading_gain_per_s * abs(err)), err)
                if self.sweep.hits(self._obstacles, 0.0, omega) and not self.sweep.hits(self._obstacles, 0.0, -omega):
                    # that way swings the body into something beside it: look the other way
                    if self.sweep.hits(percept.settled(), 0.0, omega):
                        self._look_flips += 1             # ... something that stays there, not a passer-by
                    self._flip_headings.append(heading)
                    del self._flip_headings[:-gc.wiggle_flips]     # only the last few count: bounded
                    self._look_side = -math.copysign(1.0, err)
                    self.target_heading_rad = wrap_angle(heading + self._look_side * math.radians(gc.blocked_turn_deg))
                    omega = -omega
                    # the user was told the other way: say the way it turns
                    self._say("turning left to look" if omega > 0 else "turning right to look", PRIORITY_NAVIGATION,
                              now_ns, "look-flip")
                return self._out(0.0, omega, dt, "no safe way: turning to look")
            self._blocked_since = now_ns          # turned; wait and look again
            self._blocked_turned = False
            self._veto_look = False
        return self._out(0.0, 0.0, dt, "no safe way")

    @property
    def hemmed_in(self) -> bool:
        """The looks of this blocked spell were turned back twice by what stays put (walls,
        contacts; not people walking past, whose cells are seen a few frames only): the
        robot can only swing between two things it would hit. Boxed in, like a corner: it
        backs up. So it is too when its looks were turned back `wiggle_flips` times within
        `wiggle_span_deg` of heading, whatever turned them: it can turn neither way, and a
        passer-by would have moved on (soak-hall, 937 s: it wiggled a few degrees for ever
        between obstacles seen too briefly to be settled); and when they were turned back at
        the same two bounds for `wiggle_hold_s`. Turning on the spot teaches no depth, so
        looking again within the same bounds finds nothing new; backing up moves the camera."""
        gc = self.gc
        if self._look_flips >= 2:
            return True
        h = self._flip_headings
        if len(h) < gc.wiggle_flips:
            return False
        span = math.radians(gc.wiggle_span_deg)
        rel = [wrap_angle(a - h[-1]) for a in h]
        if max(rel) - min(rel) <= span:
            return True
        # swinging between the same two bounds, each look turned back where the one before the
        # last was, for longer than a passer-by takes: the sector between them has no way out,
        # however wide (soak-hall, 1637 s: 41 degrees apart, for ever)
        same_bounds = all(abs(wrap_angle(h[i] - h[i - 2])) <= span / 2 for i in range(2, len(h)))
        return same_bounds and self._spell_ns is not None and (self._now_ns - self._spell_ns) / 1e9 >= gc.wiggle_hold_s

    def _new_spell(self) -> None:
        """Walking again (or looking anew after backing up): what turned the looks back is history."""
        self._look_flips = 0
        self._flip_headings = []
        self._spell_ns = None

    def _openness(self, percept) -> tuple[float, float]:
        """How open the left and the right are, over a fan wider than the view (the way round a
        corner is beside the robot): along each heading, to the first remembered obstacle and
        no further than the floor was seen free (a bare wall shows no obstacle, but hides the
        floor behind it)."""
        fan = np.radians(np.arange(10.0, 91.0, 10.0))
        left = sum(self.free.open_m(percept, a) for a in fan)
        right = sum(self.free.open_m(percept, -a) for a in fan)
        return float(left), float(right)

    def _corridor(self, percept):
        gc = self.gc
        res = percept.result
        if res is None or res.n == 0 or not percept.depth_trusted:
            return None
        use = ~res.floor & ~res.inconsistent & np.isfinite(res.ttc_s)
        w, h = self.image_size
        grid = grid_ttt(res.x1_px[use], res.y1_px[use], res.ttc_s[use], w, h,
                        gc.grid_rows, gc.grid_cols, gc.ttt_threshold_s)
        cols = np.array([np.nanmean(grid[:, 0]) if np.isfinite(grid[:, 0]).any() else np.nan,
                         np.nanmin(grid[:, 1:-1]) if np.isfinite(grid[:, 1:-1]).any() else np.nan,
                         np.nanmean(grid[:, -1]) if np.isfinite(grid[:, -1]).any() else np.nan])
        # temporal filter: a missing column keeps its last value (a bare wall gives no points)
        upd = np.isfinite(cols)
        self._ttt = np.where(upd & np.isfinite(self._ttt), self._ttt + gc.ttt_alpha * (cols - self._ttt),
                             np.where(upd, cols, self._ttt))
        filt = np.array([[self._ttt[0], self._ttt[1], self._ttt[2]]])
        third = w / 3
        left_du = res.du_px[use & (res.x1_px < third)]
        right_du = res.du_px[use & (res.x1_px > 2 * third)]
        return balance(filt, float(left_du.mean()) if left_du.size else -1.0,
                       float(right_du.mean()) if right_du.size else 1.0, gc.wall_ttt_s)

    def _limit(self, v: float, omega: float, pts: np.ndarray) -> tuple[float, float, bool]:
        """The body sweep's limit, with its harder turn away taken only toward floor seen free
        (far enough to stop in, along the heading the turn reaches within the sweep's horizon):
        a bare wall there has no points the sweep could know. Else: stop, and turn on the spot
        as wanted if that is clear."""
        v_new, omega_new, limited = self.sweep.limit(pts, v, omega)
        if limited and abs(omega_new) > abs(omega) + 1e-9:
            end_rel = max(-math.pi / 2, min(math.pi / 2, omega_new * self.sweep.horizon(omega_new)))
            seen = self.free.seen(self._free_points, end_rel)
            if seen is None or seen < self.free.safe_clearance_m():
                return (0.0, omega, True) if not self.sweep.hits(pts, 0.0, omega) else (0.0, 0.0, True)
        return v_new, omega_new, limited

    def _out(self, v: float, omega: float, dt: float, reason: str) -> Decision:
        # the turn must not swing the body into what the camera saw and no longer sees. With
        # creep_every_cell, creeping (no way comfortably clear: close to things) it counts the
        # cells seen once too, as the creep's choice of way then does: a painted wall's few
        # vectors rarely confirm a cell (doorway, seed 0 with rot_refine off: a creeping turn
        # brought the body's corner to within a few mm of such a wall, and touched it)
        wanted = v != 0.0 or omega != 0.0
        creeping = self.gc.creep_every_cell and reason == "creeping" and self._percept is not None
        pts = self._percept.all_cells() if creeping else self._obstacles
        spin = self.gc.turn_rate_rps
        v, omega, limited = self._limit(v, omega, pts)
        vetoed = limited and wanted and v == 0.0 and omega == 0.0
        if not vetoed:
            self._vetoed_since = None
        elif self._vetoed_since is None:
            self._vetoed_since = self._now_ns
        # boxed in: what guidance wants is vetoed and neither turn on the spot is clear
        boxed = self.hemmed_in or (vetoed and self.sweep.hits(pts, 0.0, spin) and self.sweep.hits(pts, 0.0, -spin))
        back = None
        was_backing = self.backing.backing
        if boxed or was_backing or self.backing.requested:     # the sweeps below only then: not on every tick
            turn_clear = False
            if self.backing.backing:      # room for a quarter turn on the spot, one way or the other
                quarter_s = math.pi / 2 / spin
                turn_clear = not (self.sweep.hits(pts, 0.0, spin, quarter_s) and self.sweep.hits(pts, 0.0, -spin, quarter_s))
            # the user's pull (after it asked for help) stops only for what stays put behind
            pull_clear = self._handle_pulled and not self.sweep.hits(
                self._percept.settled() if self._percept is not None else pts, -self.gc.back_speed_mps, 0.0)
            back = self.backing.step(self._now_ns, boxed, self._xy, not self.sweep.hits(pts, -self.gc.back_speed_mps, 0.0),
                                     self._handle_pushed, turn_clear, self._handle_pulled, pull_clear)
        else:
            self.backing.reset()
        if was_backing and not self.backing.backing and back is None:
            # backed up until a turn has room: stop, wait and look anew from here
            self._new_spell()
            self._blocked_since = self._now_ns if self._blocked_since is not None else None
            self._blocked_turned = False
        pulled = back is not None and back.pulled
        if back is not None:
            v, omega, reason = back.v_mps, 0.0, back.reason
            if back.say:
                self._say(back.say, PRIORITY_SAFETY, self._now_ns, "boxed")
                if back.buzz:
                    self._vibrate(back.buzz, self._now_ns)
        elif vetoed:
            # neither the walk nor the turn it wanted is clear. Stand, and say so
            self._say("no safe way. stopping", PRIORITY_SAFETY, self._now_ns, "no-way")
            self._vibrate("stop", self._now_ns)
        v_was = self.limiter.v_mps
        v, omega = self.limiter.step(v, omega, dt)
        if not pulled and self.sweep.hits(pts, v, omega):      # the ramp still turns: stop the turn now
            v_new, omega, _ = self._limit(v, omega, pts)
            if v_new < v:
                # the walk must stop too: at the braking limit, unless the braking distance
                # itself sweeps the body into something (then a collision is otherwise certain)
                v_brake = min(v, max(v_new, v_was - self.gc.max_decel_mps2 * dt))
                stop_s = v_brake / (2 * self.gc.max_decel_mps2)
                if v_brake > v_new and not self.sweep.hits(pts, v_brake, omega, stop_s):
                    v_new = v_brake
            v = v_new
            self.limiter.reset(v, omega)
            limited = True
        if limited:
            reason = f"{reason} (turn held: body near an obstacle)"
        self.last_reason = reason
        return Decision(v, omega, reason)
