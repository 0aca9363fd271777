"""The goal heading ('straight on' for the user) follows the way the building lets them go,
not each avoidance: it relaxes toward the robot's heading only while its own way is blocked,
and a passing block (a person, a post) leaves it as it was ([guide] goal_hold, opt-in)."""
import dataclasses
import math

import numpy as np

from robotapp.guidance.core import Guidance
from tests.guidance.test_guidance import DRIVE, GC as GC_DEFAULT, GRIP, MS, Ear, percept

GC = dataclasses.replace(GC_DEFAULT, goal_hold=True)     # opt-in ([guide] goal_hold)

DT_NS = 33 * MS
SPEED_MPS = 0.8


def _post(world_bearing_rad, heading_rad, r_m=1.2):
    """A post r_m out along a world bearing from the robot, in the robot frame."""
    b = world_bearing_rad - heading_rad
    return [(r_m * math.cos(b) + dx, r_m * math.sin(b) + dy)
            for dx in (-0.05, 0.0, 0.05) for dy in (-0.05, 0.0, 0.05)]


class Walk:
    """The robot walked at SPEED_MPS along a heading the test sets (the poses are given, not driven)."""

    def __init__(self):
        self.g = Guidance(GC, DRIVE, (320, 240), Ear())
        self.now, self.x, self.y = 0, 0.0, 0.0
        self.g.step(self.now, percept(np.zeros((0, 2))), (0.0, 0.0, 0.0), GRIP, SPEED_MPS)

    def ticks(self, n, heading_rad, points=()):
        p = percept(np.asarray(points, float).reshape(-1, 2))
        for _ in range(n):
            self.now += DT_NS
            self.x += SPEED_MPS * DT_NS / 1e9 * math.cos(heading_rad)
            self.y += SPEED_MPS * DT_NS / 1e9 * math.sin(heading_rad)
            self.g.step(self.now, p, (self.x, self.y, heading_rad), GRIP, SPEED_MPS)
        return self.g.goal_heading_rad


def test_without_goal_hold_it_relaxes_toward_any_heading_walked():
    """The default: the same walk as below, and the goal follows the heading walked."""
    w = Walk()
    w.g.gc = GC_DEFAULT
    assert w.ticks(150, -0.3) < -0.15


def test_the_goal_holds_while_its_way_is_open():
    """Walking 17 degrees off the goal for 5 s with nothing in the goal's way (the chooser's
    choice, a weave): straight on stays what it was (without goal_hold it relaxes toward any
    heading walked, and the relaxations add up: with session 18's step aside, `sidewalk`
    seed 0 walked its user onto the road)."""
    assert Walk().ticks(150, -0.3) == 0.0


def test_the_goal_follows_a_corner_and_stays_there():
    """The goal's way blocked (the end wall where the corridor turns left 69 degrees): it
    follows the robot, and once its way is open it does not return to the old way (more
    than goal_restore_max_deg back)."""
    w = Walk()
    end_wall = [p for b in np.linspace(-0.4, 0.9, 14) for p in _post(b, 1.2, 1.0)]
    g = w.ticks(150, 1.2, end_wall)
    assert g > 0.6
    assert w.g._goal_before_block == 0.0         # what it was before the block is kept, for now
    assert w.ticks(60, 1.2) == g                 # open now: held there
    assert w.g._goal_before_block is None        # committed


def test_a_passing_block_leaves_the_goal_as_it_was():
    """A post in the goal's way while the robot walks round it: the goal relaxes a little
    meanwhile, and returns to what it was once that way is open again."""
    w = Walk()
    assert w.ticks(45, -0.5, _post(0.0, -0.5)) < -0.05
    assert w.ticks(1, -0.5) == 0.0


def test_a_block_the_robot_walked_on_from_is_the_new_way_on():
    """The relaxed goal's way open, the old one still blocked while the robot walks on more
    than goal_restore_within_m: the relaxed goal is the way on (it does not snap back later)."""
    w = Walk()
    g = w.ticks(75, -1.0, _post(0.0, -1.0))
    assert -0.5 < g < -0.3 and abs(math.degrees(g)) < GC.goal_restore_max_deg
    walk_ticks = int(math.ceil((GC.goal_restore_within_m + 0.5) / (SPEED_MPS * DT_NS / 1e9)))
    for _ in range(walk_ticks):                  # the old way blocked, the relaxed one open
        post = _post(0.0, g, 1.5)
        assert not w.g._goal_way_open(percept(np.asarray(post)), 0.0, g)
        assert w.g._goal_way_open(percept(np.asarray(post)), g, g)
        assert w.ticks(1, g, post) == g
    assert w.ticks(30, g) == g
