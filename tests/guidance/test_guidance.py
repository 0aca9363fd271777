import dataclasses
import math

import numpy as np
import pytest

from hal.interfaces import CaneSample
from hal.settings import DriveSettings
from robotapp.guidance.core import Guidance
from robotapp.guidance.corridor import balance, grid_ttt
from robotapp.guidance.kinematics import DriveLimiter
from robotapp.guidance.pace import Pace
from robotapp.guidance.params import GuideConfig
from robotapp.perception.maps import obstacle_map, safety_histogram
from robotapp.perception.params import PerceptionConfig
from robotapp.perception.pipeline import Percept

GC = GuideConfig()
PC = PerceptionConfig()
DRIVE = DriveSettings()
GRIP = CaneSample(0, 0, False, False, True)
MS = 1_000_000


class Ear:
    def __init__(self):
        self.said, self.buzz = [], []

    def say(self, text, priority, now_ns, key=None):
        self.said.append(text)

    def vibrate(self, name, now_ns):
        self.buzz.append(name)


def percept(points):
    pts = np.asarray(points, float).reshape(-1, 2)
    ang, prox = obstacle_map(pts, np.linspace(-0.6, 0.6, 50), math.radians(70), math.radians(1), math.radians(2), 2.25, 0.5)
    return Percept(1, 0, "lk", *(np.zeros(0, np.float32),) * 4, np.zeros((0, 3)), np.zeros(0), None, 1.0, True,
                   pts, pts, ang, prox, {}, PC)


def wall(x0, x1, y, n=40):
    return [(x, y) for x in np.linspace(x0, x1, n)]


def run(g, p, ticks=30, v=0.8):
    d = None
    for k in range(ticks):
        d = g.step(k * 33 * MS, p, (0.0, 0.0, 0.0), GRIP, v)
    return d


def test_wall_ahead_on_the_left_turns_right():
    # a wall across the left half of the way and a bit more, 1.5 m ahead; the right is open
    # (the way round it is a turn of more than announce_min_deg, so it is announced)
    pts = [(1.5, y) for y in np.linspace(-0.35, 1.5, 40)]
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    d = run(g, percept(pts))
    assert d.omega_rps < -0.1, d
    assert d.v_mps > 0
    assert "turning right" in ear.said and "turn" in ear.buzz


def test_mirror_wall_on_the_right_turns_left():
    pts = [(1.5, y) for y in np.linspace(-1.5, 0.35, 40)]
    d = run(Guidance(GC, DRIVE, (320, 240)), percept(pts))
    assert d.omega_rps > 0.1


def test_open_space_goes_straight_at_the_pace():
    g = Guidance(GC, DRIVE, (320, 240))
    d = run(g, percept([]), ticks=60)
    assert abs(d.omega_rps) < 1e-9 and math.isclose(d.v_mps, GC.start_speed_mps, rel_tol=1e-6)


def test_no_safe_way_stops_and_says_so():
    pts = [(0.55, y) for y in np.linspace(-2, 2, 200)]
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    d = run(g, percept(pts), ticks=30, v=0.0)
    assert d.v_mps == 0.0
    assert any("no safe way" in t for t in ear.said) and "stop" in ear.buzz


def test_slows_as_the_obstacle_nears():
    speeds = []
    for dist in (3.0, 2.0, 1.3):
        pts = [(dist, y) for y in np.linspace(-2, 2, 200)] + wall(0, dist, 1.0) + wall(0, dist, -1.0)
        g = Guidance(GuideConfig(start_speed_mps=1.2), DRIVE, (320, 240))
        speeds.append(run(g, percept(pts), ticks=90).v_mps)
    assert speeds[0] > speeds[1] > speeds[2] > 0


def test_corridor_balance_steers_away_from_the_nearer_wall():
    grid = np.array([[1.0, np.nan, 3.0]])            # left TTT short: the left wall is near
    sig = balance(grid, du_left=-1.0, du_right=1.0, wall_ttt_s=2.0)
    assert sig.divergent and sig.control > 0 and not sig.wall_ahead
    assert math.isclose(sig.control, 1 / 1.0 - 1 / 3.0)
    sig2 = balance(np.array([[2.0, 1.0, 2.0]]), -1.0, 1.0, 2.0)
    assert abs(sig2.control) < 1e-12 and sig2.wall_ahead
    uniform = balance(np.array([[2.0, np.nan, 4.0]]), 1.0, 1.0, 2.0)   # eq. 14
    assert not uniform.divergent and math.isclose(abs(uniform.control), 0.5 + 0.25)


def test_grid_binning_ignores_ttt_above_threshold():
    x = np.array([10.0, 20.0, 160.0, 300.0, 310.0])
    y = np.full(5, 100.0)
    t = np.array([1.0, 3.0, 2.0, 9.0, 4.0])
    g = grid_ttt(x, y, t, 320, 240, 1, 3, 6.0)
    assert np.allclose(g, [[2.0, 2.0, 4.0]])


def test_pace_from_the_cane():
    p = Pace(GC)
    v0 = p.pace_mps
    for _ in range(30):
        p.update(CaneSample(0, 0, upper=True, lower=False, grip=True), 0.1, True)
    assert math.isclose(p.pace_mps, v0 - 30 * 0.1 * GC.pace_rate_mps2) or p.pace_mps == GC.min_speed_mps
    slow = p.pace_mps
    for _ in range(100):
        p.update(CaneSample(0, 0, upper=False, lower=True, grip=True), 0.1, True)
    assert p.pace_mps == GC.max_speed_mps > slow
    assert p.update(CaneSample(0, 0, False, False, grip=False), 0.1, True) == 0.0
    held = p.pace_mps
    p.update(CaneSample(0, 0, upper=False, lower=True, grip=True), 0.1, moving_at_pace=False)
    assert p.pace_mps == held


def test_drive_limits():
    lim = DriveLimiter(GC, DRIVE)
    v, w = lim.step(1.2, 0.0, 0.1)
    assert math.isclose(v, GC.max_accel_mps2 * 0.1)
    for _ in range(50):
        lim.step(1.2, 0.0, 0.1)
    v, _ = lim.step(0.0, 0.0, 0.1)
    assert math.isclose(v, 1.2 - GC.max_decel_mps2 * 0.1)
    slow_wheels = DriveSettings(max_wheel_rps=10.0)
    lim2 = DriveLimiter(GC, slow_wheels)
    lim2.reset(1.0, 1.0)
    v, w = lim2.step(1.0, 1.0, 0.01)
    left, right = slow_wheels.wheel_velocities(v, w)
    assert max(abs(left), abs(right)) <= 10.0 + 1e-9 and math.isclose(w / v, 1.0)


def test_histogram_and_obstacle_map():
    pts = np.array([(1.0, math.tan(math.radians(20)) * 1.0)] * 3)        # 20 deg left, ~1.06 m
    h = safety_histogram(pts, 35, math.radians(70), 8.0, 16, 2)
    angles, sums = h.sections(7)
    assert np.argmin(sums) == np.argmin(np.abs(angles - math.radians(20)))
    assert sums.max() == 5 * 8.0
    ang, prox = obstacle_map(pts, np.zeros(0), math.radians(70), math.radians(1), math.radians(2), 2.25, 0.5)
    near = np.abs(ang - math.radians(20)) <= math.radians(2)
    assert np.all(prox[near] == 1.0)
    assert np.all(prox[np.abs(ang - math.radians(20)) > math.radians(3.5)] == 0.5)


def test_turn_around_spins_on_the_spot():
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    g.turn("around", 0.0)
    d = run(g, percept([]), ticks=20)
    assert d.v_mps == 0.0 and abs(d.omega_rps) > 0.5 and "turning around" in ear.said


def test_tight_way_keeps_moving_slowly():
    # an obstacle 0.75 m ahead from the middle to the left: no way is comfortably clear, but
    # there is room: the robot keeps moving slowly (flow needs motion to see) and does not stop
    pts = [(0.75, y) for y in np.linspace(-0.4, 2, 80)]
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    d = run(g, percept(pts), ticks=40, v=0.3)
    assert d.v_mps >= GC.min_speed_mps - 1e-9 and d.reason == "creeping"
    assert not any("no safe way" in t for t in ear.said)


def test_unseen_way_ahead_is_not_free():
    # a bare wall fills the view: no flow vectors in the middle of the image
    p = percept([])
    p.view_vectors = 0
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    d = run(g, p, ticks=10, v=0.5)
    assert d.v_mps == 0.0 and any("no safe way" in t for t in ear.said)
    d = run(g, p, ticks=60, v=0.0)                      # and after the wait it turns to look
    assert d.v_mps == 0.0 and abs(d.omega_rps) > 0.1


def floor(to_m, step_m=0.1, half_width_m=0.5):
    """Floor points seen free from 0.5 m ahead to to_m, across the way."""
    return np.array([(x, y) for x in np.arange(0.5, to_m + 1e-9, step_m)
                     for y in np.arange(-half_width_m, half_width_m + 1e-9, step_m)])


def test_speed_is_bounded_by_the_floor_seen_free():
    g1 = Guidance(GuideConfig(start_speed_mps=1.2), DRIVE, (320, 240))
    p = percept([])
    p.free_points = floor(1.0)                           # floor seen free to 1 m only
    v_short = run(g1, p, ticks=90).v_mps
    g2 = Guidance(GuideConfig(start_speed_mps=1.2), DRIVE, (320, 240))
    p2 = percept([])
    p2.free_points = floor(4.0)
    v_long = run(g2, p2, ticks=90).v_mps
    reach = 1.0 - DRIVE.footprint_length_m / 2 + GC.free_beyond_m - GC.stop_distance_m
    assert GC.min_speed_mps <= v_short < v_long
    assert v_short <= math.sqrt(2 * GC.comfort_decel_mps2 * reach) + 1e-6   # it could stop within what it saw


def test_floor_seen_free_ends_where_a_slanted_bare_wall_hides_it():
    # a bare wall (no vectors) crosses the way at a slant, 0.8 m ahead at the right edge of the
    # path and 1.2 m at the left: the floor is seen up to it, not beyond, in every lane
    pts = floor(3.0, 0.05)
    wall_x = 1.0 + 0.4 * pts[:, 1] / 0.5                  # x of the wall at each lateral offset
    pts = pts[pts[:, 0] < wall_x]
    g = Guidance(GC, DRIVE, (320, 240))
    seen = g.free.seen(pts, 0.0) - GC.free_beyond_m + DRIVE.footprint_length_m / 2
    half = g.free.tight_half_width_m
    nearest_wall_x = 1.0 - 0.4 * half / 0.5
    lane_slant_m = 0.4 / 0.5 * (2 * half / GC.free_lanes)   # the wall's run across one lane
    assert nearest_wall_x - 0.1 <= seen <= nearest_wall_x + lane_slant_m + 1e-9
    # one lane with nothing seen: that side is unknown, the way is not seen free
    half_pts = pts[pts[:, 1] > -0.05]
    assert g.free.seen(half_pts, 0.0) == GC.free_beyond_m


def test_an_off_centre_gap_is_found_and_passed_slowly():
    # a wall across the way 1.5 m ahead with a 0.6 m gap centred 0.15 m to the left: no
    # section of the histogram points through it and the body passes only with the small
    # margin; the robot heads through it, slowly, and never calls the way blocked
    gap_lo, gap_hi = 0.15 - 0.3, 0.15 + 0.3
    pts = [(1.5, y) for y in np.linspace(-2.0, 2.0, 400) if not gap_lo < y < gap_hi]
    p = percept(pts)
    p.free_points = floor(3.0, 0.1, 0.6)
    ear = Ear()
    g = Guidance(GuideConfig(start_speed_mps=1.0), DRIVE, (320, 240), ear)
    c = g.free.choose(p, 0.0, 0.0, 0.5)
    assert c.safe and c.tight
    assert abs(c.heading_rel_rad - math.atan2(0.15, 1.5)) <= math.radians(GC.heading_step_deg)
    d = run(g, p, ticks=60, v=0.3)
    assert 0 < d.v_mps <= GC.tight_speed_mps + 1e-9 and d.omega_rps > 0
    assert not any("no safe way" in t for t in ear.said)


def test_a_wall_converged_on_at_speed_is_turned_away_from_harder_not_braked_into():
    """side-door, 44.3 s: at 1.1 m/s, 12 cm from a wall on its right that it converged on at
    12 degrees, the robot's gentle left turn (and going straight) would still bring the front
    corner onto the wall; the sweep held it to a stop on the spot it could not reach at its
    braking limit. Walking on with a harder turn away is clear."""
    g = Guidance(GC, DRIVE, (320, 240))
    half, a = DRIVE.footprint_width_m / 2, math.radians(12)
    xs = np.arange(-1.0, 4.0, 0.05)
    wall = np.stack([xs, -(half + 0.12) + xs * math.tan(a)], axis=1)
    assert g.sweep.hits(wall, 1.1, 0.11) and g.sweep.hits(wall, 1.1, 0.0)
    v, w, limited = g.sweep.limit(wall, 1.1, 0.11)
    assert limited and v == 1.1 and 0.11 < w <= GC.max_omega_rps and not g.sweep.hits(wall, v, w)
    v2, w2, _ = g.sweep.limit(wall, 1.1, -0.11)                     # toward the wall: never harder
    assert not g.sweep.hits(wall, v2, w2) and not (v2 > 0 and w2 < -0.11)
    # in guidance, the harder turn is taken only toward floor seen free (a bare wall ahead on
    # that side has no points the sweep could know)
    for floor_left, harder in ((True, True), (False, False)):
        g2 = Guidance(GC, DRIVE, (320, 240))
        g2._obstacles = wall
        pts = floor(3.0, 0.05, 1.0)
        g2._free_points = pts if floor_left else pts[pts[:, 1] <= 0.0]      # no floor seen on the left
        g2.limiter.reset(1.1, 0.11)
        d = g2._out(1.1, 0.11, 1 / 30, "free")
        assert (d.omega_rps > 0.11 + 1e-9) == harder, (floor_left, d)


def test_a_turn_does_not_swing_the_body_into_what_is_beside_it():
    from robotapp.guidance.sweep import BodySweep
    sweep = BodySweep(DRIVE.footprint_length_m, DRIVE.footprint_width_m, 0.0, GC.sweep_margin_m, GC.sweep_horizon_s,
                      math.radians(GC.sweep_min_turn_deg))
    beside = np.array([(0.15, -(DRIVE.footprint_width_m / 2 + 0.06))])   # just right of the front corner
    assert sweep.hits(beside, 0.0, -0.8)               # spinning right swings the corner into it ...
    assert sweep.hits(beside, 0.0, -0.1)               # ... slowly too: it goes on turning
    assert not sweep.hits(beside, 0.0, 0.8)            # spinning left swings it away
    assert not sweep.hits(beside, 0.6, 0.0)            # going straight passes it
    v, w, limited = sweep.limit(beside, 0.3, -0.8)     # the turn is eased, the walk goes on
    assert limited and v == 0.3 and -0.8 < w <= 0.0 and not sweep.hits(beside, v, w)
    inside = np.array([(0.0, 0.0)])                    # under the body now: noise or a contact; no freeze
    assert not sweep.hits(inside, 0.0, 0.8)
    # in guidance: the user says "turn around" with a crate just right of the body; the robot
    # turns around the other way, never swinging into the crate
    g = Guidance(GC, DRIVE, (320, 240))
    g.turn("around", 0.0)
    p = percept([(0.15, -(DRIVE.footprint_width_m / 2 + 0.06))] * 3)
    for k in range(30):
        d = g.step(k * 33 * MS, p, (0.0, 0.0, 0.0), GRIP, 0.0)
        assert d.omega_rps >= 0.0
    assert d.omega_rps > 0.5 and d.v_mps == 0.0
    # with crates on both sides it cannot turn at all: it holds and says why in its reason
    g = Guidance(GC, DRIVE, (320, 240))
    g.turn("around", 0.0)
    side = DRIVE.footprint_width_m / 2 + 0.06
    p = percept([(0.15, -side)] * 3 + [(0.15, side)] * 3)
    reasons = [g.step(k * 33 * MS, p, (0.0, 0.0, 0.0), GRIP, 0.0) for k in range(30)]
    assert all(abs(d.omega_rps) < 1e-9 for d in reasons) and "turn held" in reasons[-1].reason


def test_a_held_turn_does_not_walk_on_into_what_the_turn_avoided():
    # walking slowly and turning right, away from a wall ahead-left: the arc sweeps the front
    # corner into the wall, and so does going straight on (as far ahead as the turn was
    # checked). The robot stops its walk and turns on the spot; it never walks on straight.
    from robotapp.guidance.sweep import BodySweep
    sweep = BodySweep(DRIVE.footprint_length_m, DRIVE.footprint_width_m, 0.0, GC.sweep_margin_m, GC.sweep_horizon_s,
                      math.radians(GC.sweep_min_turn_deg))
    front = DRIVE.footprint_length_m / 2
    wall_ahead = np.array([(front + GC.sweep_margin_m + 0.22, y) for y in np.linspace(-0.1, 0.6, 30)])
    assert sweep.hits(wall_ahead, 0.26, -0.3)
    assert not sweep.hits(wall_ahead, 0.26, 0.0)          # the straight walk's own short look misses it
    v, w, limited = sweep.limit(wall_ahead, 0.26, -0.3)
    assert limited and v == 0.0 and w == -0.3
    assert not sweep.hits(wall_ahead, v, w)
    # boxed in as well on the spot: it stands, and guidance says so
    boxed = np.concatenate([wall_ahead, [(0.15, -(DRIVE.footprint_width_m / 2 + 0.06))] * 3,
                            [(0.15, DRIVE.footprint_width_m / 2 + 0.06)] * 3])
    assert sweep.limit(boxed, 0.26, -0.3) == (0.0, 0.0, True)
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    g._obstacles = boxed
    d = g._out(0.26, -0.3, 1 / 30, "free")
    assert d.v_mps == 0.0 and d.omega_rps == 0.0 and "turn held" in d.reason
    assert any("no safe way" in t for t in ear.said) and "stop" in ear.buzz


def test_a_bare_wall_alongside_within_the_margin_is_not_free_floor():
    # a bare wall (no vectors, nothing in the obstacle memory) runs along the left of the way,
    # a few cm beyond the body's edge: the floor is seen up to it (memory cells average their
    # points, so the last ones lie short of the wall), every lane across the path still has
    # floor, but the strip just beyond the body's edge has none. Straight on is not seen
    # free; the robot heads away from the wall, and walks on straight where the wall stands
    # beyond the clearance margin.
    body_half = DRIVE.footprint_width_m / 2
    def floor_to_wall(last_floor_y):
        pts = floor(3.0, 0.05, 1.0)
        return pts[pts[:, 1] < last_floor_y]
    g = Guidance(GC, DRIVE, (320, 240))
    near = floor_to_wall(body_half - 0.01)
    assert g.free.seen(near, 0.0) == GC.free_beyond_m
    p = percept([])
    p.free_points = near
    c = g.free.choose(p, 0.0, 0.0, 0.6)
    assert c.safe and c.heading_rel_rad < 0.0
    far = floor_to_wall(body_half + GC.clearance_margin_m + 0.1)
    assert g.free.seen(far, 0.0) > 2.0
    g2 = Guidance(GC, DRIVE, (320, 240))
    p2 = percept([])
    p2.free_points = far
    assert g2.free.choose(p2, 0.0, 0.0, 0.6).heading_rel_rad == 0.0


@pytest.mark.parametrize("gap_m", [0.02, 0.05, 0.08])
def test_a_bare_wall_a_few_cm_beyond_the_body_is_not_free_floor_through_the_floor_memory(gap_m):
    """two-obstacles, 22.3 s: along the office's bare wall, 3 cm beyond the body's edge, the
    robot drifted into it. The floor is seen right up to the wall's base, but the floor memory
    keeps the mean of each 15 cm cell's points: a cell the wall cuts has its mean up to half a
    cell short of the wall, which put floor in the strip beyond the body's edge. Through the
    real memory, a wall within the clearance margin leaves that strip without floor."""
    from robotapp.perception.maps import ObstacleMemory
    wall_y = DRIVE.footprint_width_m / 2 + gap_m
    memory = ObstacleMemory(4000, 10.0, 10.0, PC.confirm_cell_m, 1)
    xs, ys = np.meshgrid(np.arange(0.0, 3.0, 0.02), np.arange(-1.0, wall_y, 0.02))
    for k in range(3):                               # a floor seen frame after frame, up to the wall
        memory.add(np.stack([xs.ravel() + 0.007 * k, ys.ravel()], axis=1), k)
    g = Guidance(GC, DRIVE, (320, 240))
    floor_pts = memory.points_robot((0.0, 0.0, 0.0))
    assert floor_pts[:, 1].max() < wall_y
    assert g.free.seen(floor_pts, 0.0) == GC.free_beyond_m
    assert g.free.seen(floor_pts, math.radians(-10)) > 1.0     # away from the wall it is free


def test_once_blocked_it_creeps_into_a_way_free_of_obstacles_whose_floor_it_has_not_seen():
    """doorway, 17 s: blocked at the corridor's end, it turned on the spot to look up the side
    corridor. Nothing stood there, but turning teaches no depth, so its floor stayed unseen
    and the way never became safe: it looked left and right for 13 s. A way with room to
    creep into (unblock_room_m beyond the creep room) is crept along to learn it."""
    g = Guidance(GC, DRIVE, (320, 240), Ear())
    blocked = percept([(0.45, y) for y in np.linspace(-1.0, 1.0, 40)])       # a wall just ahead
    blocked.free_points = np.zeros((0, 2))
    d = run(g, blocked, ticks=5, v=0.0)
    assert d.v_mps == 0.0 and "no safe way" in d.reason
    open_unseen = percept([])
    open_unseen.free_points = np.array([(-0.5, y) for y in np.linspace(-0.5, 0.5, 11)])   # floor behind only
    d = run(g, open_unseen, ticks=10, v=0.0)
    assert d.v_mps > 0.0 and "no safe way" not in d.reason, d


def test_a_held_walk_brakes_at_the_limit_unless_braking_would_hit():
    # walking at 0.45 m/s and turning right, a wall ahead-left the arc would sweep into: the
    # walk stops at the braking limit (the stopping distance is clear), not in one tick
    front = DRIVE.footprint_length_m / 2
    wall_ahead = np.array([(front + GC.sweep_margin_m + 0.22, y) for y in np.linspace(-0.1, 0.6, 30)])
    dt = 1 / 30
    g = Guidance(GC, DRIVE, (320, 240))
    g._obstacles = wall_ahead
    g.limiter.reset(0.45, -0.3)
    d = g._out(0.45, -0.3, dt, "free")
    assert math.isclose(d.v_mps, 0.45 - GC.max_decel_mps2 * dt, rel_tol=1e-6) and "turn held" in d.reason
    assert not g.sweep.hits(wall_ahead, d.v_mps, d.omega_rps, d.v_mps / (2 * GC.max_decel_mps2))
    # the same wall within the braking distance: a collision is otherwise certain, it stops now
    near = np.array([(front + GC.sweep_margin_m + 0.02, y) for y in np.linspace(-0.1, 0.6, 30)])
    g2 = Guidance(GC, DRIVE, (320, 240))
    g2._obstacles = near
    g2.limiter.reset(0.45, -0.3)
    assert g2._out(0.45, -0.3, dt, "free").v_mps == 0.0


def test_floor_seen_free_of_many_headings_is_each_heading_alone():
    # one pass over all headings must not mix their rows: lanes, edge strips and gaps per heading
    from robotapp.guidance.free import seen_free_many_m
    rng = np.random.default_rng(7)
    floor = np.concatenate([rng.uniform((0.2, -1.5), (3.0, 1.5), (400, 2)),      # open floor ahead
                            rng.uniform((0.2, 0.3), (1.0, 0.6), (40, 2))])       # and a strip on the left only
    floor = floor[~((floor[:, 0] > 1.2) & (floor[:, 0] < 1.7) & (floor[:, 1] < 0.0))]   # a band unseen on the right
    headings = np.radians(np.arange(-40.0, 41.0, 2.5))
    many = seen_free_many_m(floor, headings, 0.3, 0.25, 0.35, 0.4, 3, (0.25, 0.3))
    alone = [seen_free_many_m(floor, np.array([h]), 0.3, 0.25, 0.35, 0.4, 3, (0.25, 0.3))[0] for h in headings]
    assert many.shape == headings.shape and np.array_equal(many, alone)
    assert len(set(many.round(3))) > 3                  # the headings do see different floor
    right = headings < np.radians(-10)
    assert many[right].max() < 1.5                       # the unseen band ends the floor seen free on the right
    assert seen_free_many_m(np.zeros((0, 2)), headings, 0.3, 0.25).tolist() == [0.0] * headings.size


@pytest.mark.parametrize("span_deg", [(-30.0, 30.0), (10.0, 80.0), (-90.0, -60.0)])
def test_floor_behind_every_heading_changes_nothing(span_deg):
    # the floor memory lies all round the robot; what no heading has ahead is dropped before the
    # headings are scored (free.py), and each heading's answer stays that of the heading alone
    from robotapp.guidance.free import seen_free_many_m
    rng = np.random.default_rng(11)
    floor = rng.uniform((-3.0, -3.0), (3.0, 3.0), (600, 2))
    floor = floor[np.hypot(floor[:, 0] - 1.5, floor[:, 1]) > 0.4]       # a hole: a gap to find
    headings = np.radians(np.arange(span_deg[0], span_deg[1] + 0.1, 2.5))
    args = (0.3, 0.25, 0.35, 0.4, 3, (0.25, 0.3))
    many = seen_free_many_m(floor, headings, *args)
    alone = [seen_free_many_m(floor, np.array([h]), *args)[0] for h in headings]
    assert np.array_equal(many, alone)
    assert len(set(many.round(3))) > 2


def test_creeping_keeps_the_wide_margin_where_a_way_has_room_for_it():
    """crossing, 19 s: no way was safe (the floor seen free too short), and the robot crept at
    min speed along the way that was open with the small doorway margin only, 0.2 m past a
    person who stood in front of it. The small margin is for a way that has nothing wider."""
    from robotapp.guidance.free import clearance_m
    fr = Guidance(GC, DRIVE, (320, 240), Ear()).free
    floor_just_ahead = np.array([(fr.front_m + 0.05, y) for y in np.linspace(-1.0, 1.0, 21)])
    # a person (0.22 m round) 1 m ahead, their side just beyond the tight lane straight on
    cy = fr.tight_half_width_m + 0.03 + 0.22
    person = [(1.0 + 0.22 * math.cos(a), cy + 0.22 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 24)]
    p = percept(person)
    p.free_points = floor_just_ahead
    assert fr.clearance(p.memory_points, 0.0) < 0.8                                 # the wide lane meets them
    assert clearance_m(p.memory_points, 0.0, fr.tight_half_width_m, fr.front_m, GC.lookahead_m) == GC.lookahead_m
    c = fr.choose(p, 0.0, 0.0, 0.0)
    assert not c.safe and not c.tight
    assert fr.clearance(p.memory_points, c.heading_rel_rad) >= GC.stop_distance_m + GC.creep_room_m + GC.unblock_room_m
    # with no room for the wide margin anywhere (a gap just wider than the body), the tight way is crept along
    sides = [(x, y) for x in np.linspace(0.3, 3.0, 60) for y in (-fr.tight_half_width_m - 0.02, cy - 0.2)]
    p = percept(person + sides)
    p.free_points = floor_just_ahead
    c = fr.choose(p, 0.0, 0.0, 0.0)
    assert not c.safe and c.tight and abs(c.heading_rel_rad) < math.radians(3)


def _bin_and_a_wall_seen_once(fr):
    """A bin confirmed 1 m ahead, and a wall ahead-right whose cells were each seen once only
    (a painted wall's few vectors rarely land in one cell twice): the percept, and every cell."""
    bin_ahead = [(1.0, y) for y in np.linspace(-0.25, 0.25, 15)]
    wall_once = [(0.9 + 0.1 * i, -0.5 - 0.1 * i) for i in range(20)]
    p = percept(bin_ahead)
    p.free_points = np.array([(fr.front_m + 0.05, y) for y in np.linspace(-1.0, 1.0, 21)])   # no way is safe
    every = np.array(bin_ahead + wall_once)
    p.cells_fn = lambda: every
    return p, every


def test_creeping_aims_where_the_cells_seen_once_leave_room_too():
    """doorway seed 0 (rot_refine off), 17 s: between the bin and the painted east wall, the creep
    aimed at the gap by the confirmed cells, into the wall seen once; the body's sweep (which
    counted those cells while creeping) vetoed every turn toward it, and the robot stood there
    for 20 s. With creep_every_cell the creep picks its way with the cells the sweep uses."""
    from robotapp.guidance.free import clearance_m
    every_cell = dataclasses.replace(GC, creep_every_cell=True)
    fr = Guidance(every_cell, DRIVE, (320, 240), Ear()).free
    p, every = _bin_and_a_wall_seen_once(fr)
    goal = math.radians(-15)                                  # the way on lies to the right
    c = fr.choose(p, goal, 0.0, 0.0)
    assert not c.safe and c.heading_rel_rad > math.radians(10), c         # round the bin's left
    half = fr.tight_half_width_m if c.tight else fr.half_width_m
    assert clearance_m(every, c.heading_rel_rad, half, fr.front_m, GC.lookahead_m) >= GC.stop_distance_m + GC.creep_room_m
    # the default: the confirmed cells only, and the creep aims right, into the wall
    assert Guidance(GC, DRIVE, (320, 240), Ear()).free.choose(p, goal, 0.0, 0.0).heading_rel_rad < -math.radians(10)


def test_a_creeping_turn_is_held_by_cells_seen_once_and_a_free_one_is_not():
    """Creeping means no way is comfortably clear: close to things. There, with
    creep_every_cell, the body's sweep counts every remembered cell; walking a way that is
    safe, only the confirmed ones (a single frame's stray depth must not hold every turn)."""
    dt = 1 / 30
    front = DRIVE.footprint_length_m / 2
    once = [(front + GC.sweep_margin_m + 0.02, y) for y in np.linspace(0.05, 0.12, 6)]   # where a right turn swings the front-left corner
    every_cell = dataclasses.replace(GC, creep_every_cell=True)
    for gc, reason, held in ((every_cell, "creeping", True), (every_cell, "free", False), (GC, "creeping", False)):
        g = Guidance(gc, DRIVE, (320, 240), Ear())
        p = percept([])
        p.cells_fn = lambda: np.array(once)
        g._percept, g._obstacles = p, p.memory_points
        g.limiter.reset(0.0, -0.6)
        d = g._out(0.0, -0.6, dt, reason)
        assert (d.omega_rps == 0.0) == held and ("turn held" in d.reason) == held, (gc.creep_every_cell, reason, d)


def test_a_block_of_a_tick_brakes_unsaid_and_one_that_holds_is_said_once():
    """two-obstacles (rot_min_vectors 100), 8.0 s: one tick found no safe way, 2 m from the end
    wall, and the user heard "no safe way. stopping" while the robot walked on at 0.7 m/s.
    It brakes at once; it says so, and buzzes, once the block has held block_say_s."""
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    open_, wall_ahead = percept([]), percept([(0.55, y) for y in np.linspace(-2, 2, 200)])
    tick = 0

    def steps(p, n):
        nonlocal tick
        out = []
        for _ in range(n):
            out.append(g.step(tick * 33 * MS, p, (0.0, 0.0, 0.0), GRIP, 0.6))
            tick += 1
        return out
    walking = steps(open_, 20)[-1]
    braked = steps(wall_ahead, 1)[0]
    assert braked.v_mps < walking.v_mps and "no safe way" in braked.reason
    steps(open_, 10)
    assert not any("no safe way" in t for t in ear.said) and "stop" not in ear.buzz
    held = steps(wall_ahead, 10)                                # 0.33 s: longer than block_say_s
    assert ear.said.count("no safe way. stopping") == 1 and ear.buzz.count("stop") == 1
    assert held[-1].v_mps < braked.v_mps
