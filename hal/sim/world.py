"""The simulated world: robot kinematics, the user on the cane, people, faults, and the truth.

The world is stepped by the sim clock (every advance) in fixed physics steps. Devices read it
through `sync()` and the interpolated state history, so a sample taken at a period boundary
is the state at that instant, not at the last step. Everything random comes from the seed.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from hal.settings import DriveSettings
from hal.sim import geometry
from hal.sim.render import PERSON_ID0, People
from hal.sim.scenario import Fault, Person, Scenario

LOG_PERIOD_NS = 50_000_000
LOG_MAXLEN = 200_000          # bounded logs: 2.7 h at 20 Hz
GIVE_WAY_AHEAD_M = 0.4        # a person who gives way stops this far short of touching what is in their way
GIVE_WAY_CLEAR_M = 0.15       # ... and walk on once it is clear by this much more
GIVE_WAY_PASS_M = 0.3         # ... and pass beside what stands no nearer than this (personal space)
MAX_WAITS = 64                # a person's waits kept exactly (older ones only as their sum)
HISTORY = 512                 # physics steps kept for interpolation (2.5 s at 5 ms)
_H_T, _H_X, _H_Y, _H_YAW, _H_AL, _H_AR, _H_WL, _H_WR, _H_V, _H_OM = range(10)

# Faults that leave the motors without commands: the controller's own watchdog stops them.
DRIVE_DEAD_FAULTS = ("drive-disconnect", "servo-timeout", "heartbeat-loss", "serial-garbage")


@dataclass
class FaultWindow:
    kind: str
    start_ns: int
    end_ns: int
    announced: bool = False
    slip_fraction: float = 0.5      # kind "slip": share of the wheel speed the ground loses


class PersonPath:
    """A person's position as a function of time: legs walked at a speed, with pauses."""

    def __init__(self, pid: int, spec: Person, start_ns: int, t0_ns: int):
        self.pid = pid
        self.spec = spec
        self.radius_m, self.height_m = spec.radius_m, spec.height_m
        pts = [np.array(w[:2], float) for w in spec.waypoints]
        pauses = [w[2] if len(w) == 3 else 0.0 for w in spec.waypoints]
        self.legs = []          # (t_start_s, t_end_s, p_start, p_end), times from start_ns
        t = pauses[0]
        if t > 0:
            self.legs.append((0.0, t, pts[0], pts[0]))
        for i in range(1, len(pts)):
            dur = float(np.linalg.norm(pts[i] - pts[i - 1])) / spec.speed_mps
            self.legs.append((t, t + dur, pts[i - 1], pts[i]))
            t += dur
            if pauses[i] > 0:
                self.legs.append((t, t + pauses[i], pts[i], pts[i]))
                t += pauses[i]
        if spec.loop and len(pts) > 1:
            dur = float(np.linalg.norm(pts[0] - pts[-1])) / spec.speed_mps
            self.legs.append((t, t + dur, pts[-1], pts[0]))
            t += dur
        self.total_s = t
        self.start_ns = start_ns
        self.first, self.last = pts[0], pts[-1] if not spec.loop else pts[0]
        # the times they stood to give way ([start_ns, end_ns], end None while standing): the
        # path's clock stops meanwhile, so the position stays a function of time
        self.waits: list[list] = []
        self._waited_ns = 0          # the waits dropped from that list (bounded), all before its first

    def _path_s(self, t_ns: int) -> float:
        """Seconds walked along the path by t_ns (its clock less the waits before t_ns)."""
        waited = self._waited_ns
        for a, b in self.waits:
            if a >= t_ns:
                break
            waited += (t_ns if b is None else min(b, t_ns)) - a
        return (t_ns - waited - self.start_ns) / 1e9

    def heading(self, t_ns: int) -> np.ndarray | None:
        """The unit direction of the leg the person is on at t_ns (also while they stand to give
        way); None at a pause of their path, or when absent."""
        t = self._path_s(t_ns)
        if t < 0 or (not self.spec.loop and t >= self.total_s):
            return None
        if self.spec.loop and self.total_s > 0:
            t = t % self.total_s
        for a, b, p, q in self.legs:
            if a <= t < b:
                d = q - p
                n = float(np.hypot(*d))
                return d / n if n > 0 else None
        return None

    def give_way(self, t_ns: int, blocked: bool) -> bool:
        """Stand from t_ns while blocked, walk on when not. Returns whether a wait began."""
        standing = bool(self.waits) and self.waits[-1][1] is None
        if blocked and not standing:
            self.waits.append([t_ns, None])
            return True
        if not blocked and standing:
            self.waits[-1][1] = t_ns
            if len(self.waits) > MAX_WAITS:        # the oldest are long past: folded into a sum
                a, b = self.waits.pop(0)
                self._waited_ns += b - a
        return False

    def position(self, t_ns: int) -> np.ndarray | None:
        """Where the person is at t_ns, or None when absent."""
        t = self._path_s(t_ns)
        if t < 0:
            return None if self.spec.hidden_outside else self.first
        if self.spec.loop and self.total_s > 0:
            t = t % self.total_s
        elif t >= self.total_s:
            return None if self.spec.hidden_outside else self.last
        for a, b, p, q in self.legs:
            if a <= t < b:
                return p + (q - p) * ((t - a) / (b - a))
        return self.last

    def done(self, t_ns: int) -> bool:
        return not self.spec.loop and self._path_s(t_ns) >= self.total_s


class World:
    def __init__(self, scenario: Scenario, seed: int, t0_ns: int, *, step_ns: int = 5_000_000,
                 extra_faults: tuple[Fault, ...] = ()):
        self.sc = scenario
        self.seed = seed
        self.geom = geometry.build(scenario)
        self.t0_ns = t0_ns
        self.t_ns = t0_ns
        self.step_ns = step_ns
        self.rng = np.random.default_rng([seed, 1])
        self.drive = DriveSettings()
        self.motor_lag_s, self.max_wheel_accel_rps2, self.base_slip = 0.08, 40.0, 0.0
        self.footprint_offset_m, self.body_height_m = 0.0, 1.0
        # robot truth
        sx, sy = scenario.robot.start
        self.x, self.y, self.yaw = float(sx), float(sy), math.radians(scenario.robot.yaw_deg)
        self.cmd = (0.0, 0.0)
        self.wl = self.wr = 0.0
        self.al = self.ar = 0.0
        self.v = self.om = 0.0
        self.distance_m = 0.0
        self.drive_connected = True
        # collisions and clearance
        self.collisions: list[dict] = []
        self._contact: dict[str, str | None] = {"robot": None, "user": None}
        self.min_clearance_m = math.inf
        self.user_min_clearance_m = math.inf
        self.reached_success_s: float | None = None
        # people
        self.people: list[PersonPath] = [PersonPath(PERSON_ID0 + i, p, t0_ns + int(p.start_s * 1e9), t0_ns)
                                         for i, p in enumerate(scenario.people)]
        self._next_pid = PERSON_ID0 + len(self.people)
        self._intruder_rng = np.random.default_rng([seed, 2])
        self._next_intruder_ns = (t0_ns + int(scenario.intruders.first_s * 1e9)) if scenario.intruders else None
        # faults and the script
        self.faults = [FaultWindow(f.kind, t0_ns + int(f.at_s * 1e9), t0_ns + int((f.at_s + f.duration_s) * 1e9),
                                   slip_fraction=f.slip_fraction)
                       for f in tuple(scenario.faults) + tuple(extra_faults)]
        self.grip_windows = [(t0_ns + int(g.at_s * 1e9), t0_ns + int((g.at_s + g.duration_s) * 1e9))
                             for g in scenario.grip_releases]
        self.speech_script: list[tuple[int, str, float]] = []
        for sp in scenario.speech:
            self.add_speech(sp.at_s, sp.text, sp.confidence)
        # outputs the robot gave (recorded by the sim devices)
        self.spoken: list[tuple[int, str, int]] = []
        self.haptic_levels: list[tuple[int, float]] = []
        self.haptic_patterns: list[tuple[int, str]] = []
        self.events: collections.deque = collections.deque(maxlen=20_000)
        # the user
        self._init_user()
        # battery
        self.battery_fraction = scenario.battery_fraction
        self.battery_capacity_wh, self.idle_w, self.motor_w_per_rps = 60.0, 12.0, 0.5
        self.power_w = self.idle_w
        # logs and history
        self.log_robot: collections.deque = collections.deque(maxlen=LOG_MAXLEN)   # (t_s, x, y, yaw, v)
        self.log_user: collections.deque = collections.deque(maxlen=LOG_MAXLEN)    # (t_s, x, y, ext, up, lo, grip, v)
        self.log_people: collections.deque = collections.deque(maxlen=LOG_MAXLEN)  # (t_s, pid, x, y)
        self._next_log_ns = t0_ns
        self.stats = collections.Counter()    # seconds with upper, lower, released; user distance
        self._hist = np.zeros((HISTORY, 10))
        self._hist_n = 0
        self._push_history()
        self.cameras: dict[str, object] = {}      # role -> SimCamera (for the truth)
        self._collide_cache()
        self.check_start()

    # ------------------------------------------------------------------ setup from devices
    def attach_drive(self, s) -> None:
        self.drive = s
        self.motor_lag_s = s.motor_lag_s
        self.max_wheel_accel_rps2 = s.max_wheel_accel_rps2
        self.base_slip = s.slip
        self.footprint_offset_m = s.footprint_offset_m
        self.body_height_m = s.body_height_m
        self._init_user()
        self._collide_cache()
        self.check_start()

    def check_start(self) -> None:
        """The robot and the user (behind it on the cane) must start clear of everything."""
        from hal.errors import ConfigError
        people = self._people_now()
        d, what = self._robot_clearance(self.x, self.y, self.yaw, people)
        if d <= 0:
            raise ConfigError(self.sc.path or "<scenario>", "robot.start", f"the robot starts inside {what}")
        segs_a, segs_e, names = self._user_seg
        circ_c = np.concatenate([self.geom.cyl_center, people[0]]) if len(people[0]) else self.geom.cyl_center
        circ_r = np.concatenate([self.geom.cyl_radius, people[1]]) if len(people[0]) else self.geom.cyl_radius
        d, i = geometry.circle_clearance(*self.user_xy, self.sc.user.radius_m, segs_a, segs_e, circ_c, circ_r)
        if d <= 0:
            raise ConfigError(self.sc.path or "<scenario>", "robot.start",
                              f"the user, {self.sc.user.cane_length_m + self.sc.user.start_extension_m:.2f} m behind "
                              f"the robot's handle, starts inside {self._name(i, names, people)}")

    def _collide_cache(self) -> None:
        g = self.geom
        robot = g.zb < self.body_height_m
        user = g.zb < self.sc.user.height_m
        self._robot_seg = (g.p0[robot], g.edge[robot], [g.object_names[o] for o in g.seg_object[robot]])
        self._user_seg = (g.p0[user], g.edge[user], [g.object_names[o] for o in g.seg_object[user]])
        self._cyl_names = [g.object_names[o] for o in g.cyl_object]

    def add_speech(self, at_s: float, text: str, confidence: float = 0.95) -> None:
        """The user says text starting at at_s; the recogniser delivers it at its end."""
        words = max(1, len(text.split()))
        end_ns = self.t0_ns + int((at_s + 0.3 + 0.35 * words) * 1e9)
        self.speech_script.append((end_ns, text.lower(), confidence))
        self.speech_script.sort()

    def event(self, kind: str, **fields) -> None:
        self.events.append({"t_s": round(self.t_s, 4), "kind": kind, "source": "sim", **fields})

    @property
    def t_s(self) -> float:
        return (self.t_ns - self.t0_ns) / 1e9

    # ------------------------------------------------------------------ faults
    def fault_active(self, kind: str, t_ns: int | None = None) -> bool:
        t = self.t_ns if t_ns is None else t_ns
        return any(f.kind == kind and f.start_ns <= t < f.end_ns for f in self.faults)

    def fault_start(self, kind: str, t_ns: int | None = None) -> int | None:
        t = self.t_ns if t_ns is None else t_ns
        for f in self.faults:
            if f.kind == kind and f.start_ns <= t < f.end_ns:
                return f.start_ns
        return None

    def grip(self, t_ns: int | None = None) -> bool:
        t = self.t_ns if t_ns is None else t_ns
        if self.fault_active("grip-release", t):
            return False
        return not any(a <= t < b for a, b in self.grip_windows)

    # ------------------------------------------------------------------ stepping
    def sync(self, t_ns: int) -> None:
        self.advance_to(t_ns)

    def advance_to(self, t_ns: int) -> None:
        while self.t_ns < t_ns:
            dt_ns = min(self.step_ns, t_ns - self.t_ns)
            self._step(dt_ns)

    def command_wheels(self, left_rps: float, right_rps: float) -> None:
        self.cmd = (float(left_rps), float(right_rps))

    def _slip(self) -> float:
        t = self.t_ns
        injected = [f.slip_fraction for f in self.faults if f.kind == "slip" and f.start_ns <= t < f.end_ns]
        return max([self.base_slip, *injected])

    def _step(self, dt_ns: int) -> None:
        dt = dt_ns / 1e9
        t_new = self.t_ns + dt_ns
        for f in self.faults:
            if not f.announced and f.start_ns <= t_new:
                f.announced = True
                self.t_ns = f.start_ns
                self.event("fault-injected", fault=f.kind, duration_s=round((f.end_ns - f.start_ns) / 1e9, 3))
        self.t_ns = t_new
        # motors: first-order lag toward the command, acceleration-limited; a lost bus stops them
        target = self.cmd if (self.drive_connected and not any(self.fault_active(k) for k in DRIVE_DEAD_FAULTS)) \
            else (0.0, 0.0)
        k = 1.0 - math.exp(-dt / max(self.motor_lag_s, 1e-4))
        amax = self.max_wheel_accel_rps2 * dt
        lim = self.drive.max_wheel_rps
        wl = self.wl + max(-amax, min(amax, (max(-lim, min(lim, target[0])) - self.wl) * k))
        wr = self.wr + max(-amax, min(amax, (max(-lim, min(lim, target[1])) - self.wr) * k))
        r, tw = self.drive.wheel_radius_m, self.drive.track_width_m
        grip = 1.0 - self._slip()
        if self.sc.rig is not None:
            # on the carriage: the rig sets the motion, the wheels roll with the ground
            v, om = self.sc.rig.speed_mps(self.t_s - dt / 2), 0.0
            wl = wr = v / (r * grip)
        v = r * (wl + wr) / 2 * grip
        om = r * (wr - wl) / tw * grip
        yaw_mid = self.yaw + om * dt / 2
        nx = self.x + v * dt * math.cos(yaw_mid)
        ny = self.y + v * dt * math.sin(yaw_mid)
        nyaw = self.yaw + om * dt
        people = self._people_now()
        d_new, what = self._robot_clearance(nx, ny, nyaw, people)
        blocked = False
        if d_new <= 0.0:
            d_old, _ = self._robot_clearance(self.x, self.y, self.yaw, people)
            if d_old > 0.0 or d_new < d_old:
                # blocked: the body stops at the obstacle and the wheels stall against it
                nx, ny, nyaw, v, om, wl, wr = self.x, self.y, self.yaw, 0.0, 0.0, 0.0, 0.0
                blocked = True
            d_new = 0.0
        self._contact_update("robot", what, d_new, nx, ny)
        self.min_clearance_m = min(self.min_clearance_m, d_new)
        self.distance_m += math.hypot(nx - self.x, ny - self.y)
        self.x, self.y, self.yaw = nx, ny, nyaw
        self.al += wl * dt
        self.ar += wr * dt
        if self.sc.rig is not None and not blocked:
            v = self.sc.rig.speed_mps(self.t_s)      # the truth at the step's end, not its middle
        self.wl, self.wr, self.v, self.om = wl, wr, v, om
        if self.sc.success is not None and self.reached_success_s is None and self.sc.success.contains(nx, ny):
            self.reached_success_s = self.t_s
            self.event("success-reached")
        self._step_user(dt, people)
        self._step_people_giving_way()
        self._step_intruders()
        # battery: the computer and sensors, plus the motors by wheel speed
        self.power_w = self.idle_w + self.motor_w_per_rps * (abs(wl) + abs(wr))
        self.battery_fraction = max(0.0, self.battery_fraction - self.power_w * dt / (self.battery_capacity_wh * 3600))
        self._push_history()
        if self.t_ns >= self._next_log_ns:
            self._log(people)
            self._next_log_ns += LOG_PERIOD_NS

    def _robot_clearance(self, x, y, yaw, people):
        segs_a, segs_e, seg_names = self._robot_seg
        c, s = math.cos(yaw), math.sin(yaw)
        cx, cy = x + c * self.footprint_offset_m, y + s * self.footprint_offset_m
        circ_c = np.concatenate([self.geom.cyl_center, people[0]]) if len(people[0]) else self.geom.cyl_center
        circ_r = np.concatenate([self.geom.cyl_radius, people[1]]) if len(people[0]) else self.geom.cyl_radius
        d, i = geometry.rect_clearance(cx, cy, yaw, self.drive.footprint_length_m / 2, self.drive.footprint_width_m / 2,
                                       segs_a, segs_e, circ_c, circ_r)
        return d, self._name(i, seg_names, people)

    def _name(self, i, seg_names, people) -> str | None:
        if i < 0:
            return None
        if i < len(seg_names):
            return seg_names[i]
        i -= len(seg_names)
        if i < len(self._cyl_names):
            return self._cyl_names[i]
        return f"person:{people[2][i - len(self._cyl_names)] - PERSON_ID0}"

    def _contact_update(self, who: str, what: str | None, clearance_m: float, x: float, y: float) -> None:
        """A collision is counted when a contact starts; it ends only 2 cm clear (a body held
        against a wall touches and parts by millimetres every step)."""
        prev = self._contact[who]
        if clearance_m <= 0.0 and what is not None and prev != what:
            # the robot's own motion then: a person walking into a robot that stands is not a
            # drive into them (bench seeds tells the two apart)
            self.collisions.append({"t_s": round(self.t_s, 3), "who": who, "what": what, "x": round(x, 3), "y": round(y, 3),
                                    "robot_v_mps": round(self.v, 3), "robot_omega_rps": round(self.om, 3)})
            self.event("collision", who=who, what=what)
            self._contact[who] = what
        elif clearance_m > 0.02:
            self._contact[who] = None

    # ------------------------------------------------------------------ people
    def _people_now(self, t_ns: int | None = None):
        """(centres (P, 2), radii, ids, heights) of the people present at t."""
        t = self.t_ns if t_ns is None else t_ns
        cs, rs, ids, hs = [], [], [], []
        for p in self.people:
            pos = p.position(t)
            if pos is not None:
                cs.append(pos)
                rs.append(p.radius_m)
                ids.append(p.pid)
                hs.append(p.height_m)
        if not cs:
            return np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int32), np.zeros(0)
        return np.array(cs), np.array(rs), np.array(ids, np.int32), np.array(hs)

    def _step_people_giving_way(self) -> None:
        """People with gives_way stand while the robot's body or the user is in their way: ahead
        of them within GIVE_WAY_AHEAD_M of touching, across less than both their widths plus
        GIVE_WAY_PASS_M (a pedestrian passes what stands with some room, not brushing it)."""
        givers = [p for p in self.people if p.spec.gives_way]
        if not givers:
            return
        half_w = self.drive.footprint_width_m / 2
        half_l = self.drive.footprint_length_m / 2
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        fx, fy = self.x + c * self.footprint_offset_m, self.y + s * self.footprint_offset_m
        bodies = [((fx, fy), math.hypot(half_w, half_l)), (self.user_xy, self.sc.user.radius_m)]
        for p in givers:
            # (standing to give way, their path's clock stands on the leg they walk)
            pos, h = p.position(self.t_ns), p.heading(self.t_ns)
            if pos is None or h is None:
                continue
            # standing, they walk on once the way is clear by a margin (no step-by-step inching)
            margin = GIVE_WAY_CLEAR_M if p.waits and p.waits[-1][1] is None else 0.0
            blocked = False
            for (bx, by), br in bodies:
                rx, ry = bx - pos[0], by - pos[1]
                along, across = rx * h[0] + ry * h[1], abs(rx * h[1] - ry * h[0])
                reach = p.radius_m + br
                if 0 < along <= reach + GIVE_WAY_AHEAD_M + margin and across < reach + GIVE_WAY_PASS_M + margin:
                    blocked = True
            if p.give_way(self.t_ns, blocked):
                self.event("person-gives-way", person=p.pid - PERSON_ID0)

    def people_for_render(self, t_ns: int) -> People:
        c, r, ids, h = self._people_now(t_ns)
        # each person's clothes a little brighter or darker (fixed per person)
        shade = np.array([0.65 + 0.5 * ((int(pid) * 2654435761) % 1000) / 1000 for pid in ids])
        return People(c, r, h, ids, shade)

    def person_positions(self, t_ns: int) -> dict[int, np.ndarray]:
        out = {}
        for p in self.people:
            pos = p.position(t_ns)
            if pos is not None:
                out[p.pid] = pos
        return out

    def _step_intruders(self) -> None:
        spec = self.sc.intruders
        if spec is None or self._next_intruder_ns is None or self.t_ns < self._next_intruder_ns:
            return
        rng = self._intruder_rng
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        ahead = float(rng.uniform(*spec.ahead_m))
        side = float(rng.choice([-1.0, 1.0]))
        stand = float(rng.uniform(*spec.stand_s))
        # they step in front of where the robot will be when they get there (its velocity now
        # over their walk in): aimed at where it is now, a walker from the side meets a moving
        # robot on a constant bearing outside the camera's view
        travel_m = self.v * spec.side_m / spec.speed_mps
        lead_m = travel_m + ahead
        # ... but on this side of the first wall or pillar ahead, clear of it: near a hall's end
        # the lead would put them behind it, hidden and never counted
        wall_gap_m, retry_s = 0.3, 1.0
        g = self.geom
        tall = g.zb < spec.height_m
        room_m = geometry.ray_distance(self.x, self.y, self.yaw, g.p0[tall], g.edge[tall],
                                       g.cyl_center, g.cyl_radius) - spec.radius_m - wall_gap_m
        if room_m < travel_m + spec.ahead_m[0]:
            # no room to stop the least ahead_m in front of the robot: try again a little later
            # (it moves, turns or stops), rather than walk into its side
            self._next_intruder_ns = self.t_ns + int(retry_s * 1e9)
            return
        lead_m = min(lead_m, room_m)
        fx, fy = self.x + c * lead_m, self.y + s * lead_m
        lx, ly = -s * side * spec.side_m, c * side * spec.side_m
        person = Person(waypoints=((fx + lx, fy + ly), (fx, fy, stand), (fx - 1.5 * lx, fy - 1.5 * ly)),
                        speed_mps=spec.speed_mps, radius_m=spec.radius_m, height_m=spec.height_m,
                        texture=spec.texture, hidden_outside=True, name=f"intruder-{self._next_pid - PERSON_ID0}")
        path = PersonPath(self._next_pid, person, self.t_ns, self.t0_ns)
        self._next_pid += 1
        self.people = [p for p in self.people if not (p.spec.hidden_outside and p.done(self.t_ns))] + [path]
        self.event("person-appears", person=path.pid - PERSON_ID0, ahead_m=round(ahead, 2), lead_m=round(lead_m, 2))
        self._next_intruder_ns = self.t_ns + int((path.total_s + float(rng.uniform(*spec.every_s))) * 1e9)

    # ------------------------------------------------------------------ the user
    def _attach_point(self):
        back = self.drive.footprint_length_m / 2 - self.footprint_offset_m + 0.02
        return self.x - math.cos(self.yaw) * back, self.y - math.sin(self.yaw) * back

    def _init_user(self) -> None:
        u = self.sc.user
        ax, ay = self._attach_point()
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        # the path the user follows: the handle mount's track, prefilled straight behind the start
        self.path = collections.deque(maxlen=4000)
        for i in range(40, -1, -1):
            d = i * 0.5
            self.path.append((-d, ax - c * d, ay - s * d))
        self.s_att = 0.0
        self._last_att = (ax, ay)
        self.s_user = -(u.cane_length_m + u.start_extension_m)
        self.v_user = 0.0
        self.ext = u.start_extension_m
        self.upper = self.lower = False
        self.user_grip = True
        self._catching_up = False
        self.user_xy = self._path_point(self.s_user)
        self._heard = 0                     # the robot's messages the user has heard (self.spoken)
        self._pull: tuple[float, float] | None = None    # (s_user, t_s) where a pull for help began
        self._pulled = False                # a pull ended while the robot still backs

    def _hear_request_for_help(self, grip: bool) -> None:
        """Asked to pull the robot back a step, the user does: they step back pull_m along
        the way they came, until the robot has followed that far (or pull_max_s passed)."""
        u = self.sc.user
        while self._heard < len(self.spoken):
            text = self.spoken[self._heard][1]
            self._heard += 1
            if "pull me back" in text and grip and u.pull_m > 0 and self._pull is None:
                self._pull = (self.s_user, self.t_s)
                self.event("user-pull", pull_m=u.pull_m)
        if self._pull is not None:
            s0, t0 = self._pull
            if not grip or s0 - self.s_user >= u.pull_m or self.t_s - t0 >= u.pull_max_s:
                self._pull = None
                self._pulled = True

    def _path_point(self, s: float) -> tuple[float, float]:
        path = self.path
        if s >= path[-1][0]:
            return path[-1][1], path[-1][2]
        for i in range(len(path) - 1, 0, -1):      # the user is near the end of the path
            s0, x0, y0 = path[i - 1]
            if s0 <= s:
                s1, x1, y1 = path[i]
                w = (s - s0) / max(s1 - s0, 1e-9)
                return x0 + w * (x1 - x0), y0 + w * (y1 - y0)
        return path[0][1], path[0][2]

    def preferred_speed(self, t_s: float) -> float:
        sched = self.sc.user.speed_schedule
        ts = [t for t, _ in sched]
        vs = [v for _, v in sched]
        return float(np.interp(t_s, ts, vs))

    def _step_user(self, dt: float, people) -> None:
        u = self.sc.user
        ax, ay = self._attach_point()
        dxa, dya = ax - self._last_att[0], ay - self._last_att[1]
        # along the robot's heading only: turning on the spot swings the handle sideways, and
        # that is no step forward or back (counted as one, the looks' back-and-forth walked
        # the user backwards into the wall behind: crossing, 21.5 s)
        ds = dxa * math.cos(self.yaw) + dya * math.sin(self.yaw)
        self._last_att = (ax, ay)
        self.s_att += ds
        if self.s_att > self.path[-1][0] + 0.01:
            self.path.append((self.s_att, ax, ay))
        v_att = ds / dt
        grip = self.grip()
        if grip != self.user_grip:
            self.event("grip", held=grip)
            if grip:
                self._catching_up = True
        self.user_grip = grip
        moving = abs(self.v) > 0.03
        target = self.preferred_speed(self.t_s) if (grip and moving) else 0.0
        self._hear_request_for_help(grip)
        if grip and self.v < -0.03:
            # it backs up, announced: the user steps back with it; after pulling it back a step
            # the user stands (and the handle leaves the end of its travel)
            target = 0.0 if self._pulled else self.v
        else:
            self._pulled = False
        if self._pull is not None:
            target = -u.pull_speed_mps              # stepping back, the handle held out: the robot is pulled
        ext_now = self.s_att - self.s_user - u.cane_length_m
        if self._catching_up:
            if ext_now > u.extension_max_m:
                target = max(target, 0.8)
            else:
                self._catching_up = False
        self.v_user += (target - self.v_user) * (1.0 - math.exp(-dt / u.response_s))
        if not grip:
            self.v_user *= math.exp(-dt / 0.3)      # let go: the user stops
        self.s_user += self.v_user * dt
        ext = self.s_att - self.s_user - u.cane_length_m
        if grip and not self._catching_up:
            if ext > u.extension_max_m:            # pulled along: lags at the end of the travel
                self.s_user = self.s_att - u.cane_length_m - u.extension_max_m
                self.v_user = max(self.v_user, v_att)
            elif ext < u.extension_min_m:          # pushes the handle in: cannot go faster than it
                self.s_user = self.s_att - u.cane_length_m - u.extension_min_m
                self.v_user = min(self.v_user, v_att)
            if target == 0.0 and abs(self.v_user) < 0.05:
                # standing: the user lets the handle settle back to the middle of its travel,
                # from its ends too (a user who walked into a stopped robot's handle does not
                # go on pushing it; clamped at the end, ext rounds to just under it for ever)
                mid = (u.extension_min_m + u.extension_max_m) / 2
                ext = self.s_att - self.s_user - u.cane_length_m
                self.s_user += max(-0.05 * dt, min(0.05 * dt, ext - mid))
            ext = self.s_att - self.s_user - u.cane_length_m
        self.ext = ext
        eps = 0.002
        self.upper = grip and ext >= u.extension_max_m - eps
        self.lower = grip and ext <= u.extension_min_m + eps
        nx, ny = self._path_point(self.s_user)
        self.stats["user_distance_m"] += math.hypot(nx - self.user_xy[0], ny - self.user_xy[1])
        self.user_xy = (nx, ny)
        self.stats["upper_s"] += dt * self.upper
        self.stats["lower_s"] += dt * self.lower
        self.stats["released_s"] += dt * (not grip)
        self.stats["time_s"] += dt
        segs_a, segs_e, seg_names = self._user_seg
        circ_c = np.concatenate([self.geom.cyl_center, people[0]]) if len(people[0]) else self.geom.cyl_center
        circ_r = np.concatenate([self.geom.cyl_radius, people[1]]) if len(people[0]) else self.geom.cyl_radius
        d, i = geometry.circle_clearance(nx, ny, u.radius_m, segs_a, segs_e, circ_c, circ_r)
        self.user_min_clearance_m = min(self.user_min_clearance_m, d)
        self._contact_update("user", self._name(i, seg_names, people), d, nx, ny)

    # ------------------------------------------------------------------ history and logs
    def _push_history(self) -> None:
        row = self._hist[self._hist_n % HISTORY]
        row[:] = (self.t_ns, self.x, self.y, self.yaw, self.al, self.ar, self.wl, self.wr, self.v, self.om)
        self._hist_n += 1

    def state_at(self, t_ns: int) -> np.ndarray:
        """The robot state row (t, x, y, yaw, al, ar, wl, wr, v, om) interpolated at t_ns
        (clamped to the kept history)."""
        n = min(self._hist_n, HISTORY)
        newest = (self._hist_n - 1) % HISTORY
        later = self._hist[newest]
        if t_ns >= later[_H_T]:
            return later.copy()
        for back in range(1, n):
            row = self._hist[(newest - back) % HISTORY]
            if row[_H_T] <= t_ns:
                w = (t_ns - row[_H_T]) / max(later[_H_T] - row[_H_T], 1.0)
                return row + (later - row) * w
            later = row
        return later.copy()

    def pose_at(self, t_ns: int) -> tuple[float, float, float]:
        r = self.state_at(t_ns)
        return float(r[_H_X]), float(r[_H_Y]), float(r[_H_YAW])

    def _log(self, people) -> None:
        t = round(self.t_s, 3)
        self.log_robot.append((t, self.x, self.y, self.yaw, self.v))
        self.log_user.append((t, self.user_xy[0], self.user_xy[1], self.ext, self.upper, self.lower, self.user_grip,
                              self.v_user))
        for pid, (px, py) in zip(people[2], people[0]):
            self.log_people.append((t, int(pid), float(px), float(py)))

    # ------------------------------------------------------------------ truth for the scorecard
    def truth(self, role: str, seq: int):
        cam = self.cameras.get(role)
        return None if cam is None else cam.truth(seq)

    def ground_speed_at(self, t_ns: int) -> float:
        return float(self.state_at(t_ns)[_H_V])
