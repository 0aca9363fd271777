"""Stepping aside for someone walking head-on: the robot and the user behind it leave the
person's line before the meeting; a crossing, leaving or standing person is not stepped aside
from (the wait handles those)."""
import dataclasses
import math

import numpy as np
import pytest

from robotapp.guidance.aside import AsideParams, StepAside
from robotapp.guidance.core import Guidance
from robotapp.perception.egomotion import wrap_angle
from robotapp.guidance.yielding import YieldParams, YieldPolicy
from tests.guidance.test_guidance import DRIVE, GC, GRIP, MS, Ear, percept
from tests.guidance.test_yielding import _track

DT_NS = 33 * MS
ORIGIN = (0.0, 0.0, 0.0)


def _sure(track, sideways_sigma_mps):
    """The track's velocity sigma across its walk (along it, 0.1 m/s: a walker's pace is soon known)."""
    return dataclasses.replace(track, velocity_cov_m2=np.diag([0.01, sideways_sigma_mps ** 2]))


@pytest.mark.parametrize("y, sigma, side", [(0.0, 0.01, -1.0), (0.3, 0.01, -1.0), (-0.3, 0.01, 1.0),
                                            # its line 0.3 m right of the robot, give or take 3.6 m at the meeting
                                            # (a track just confirmed): which side is not known, so the default side
                                            (-0.3, 0.79, -1.0)])
def test_an_oncoming_person_near_the_line_is_stepped_away_from(y, sigma, side):
    a = StepAside()
    off = a.update([_sure(_track(6.0, y, -1.3, 0.0), sigma)], ORIGIN)
    assert off == pytest.approx(side * math.radians(AsideParams().offset_deg))
    assert a.active_ids == {1}


def test_the_default_side_is_the_boards():
    a = StepAside(AsideParams(default_side="left"))
    assert a.update([_track(6.0, 0.0, -1.3, 0.0)], ORIGIN) > 0


@pytest.mark.parametrize("name, track", [
    ("crossing", _track(4.0, 1.0, 0.0, -1.2)),
    ("walking away", _track(4.0, 0.0, 1.0, 0.0)),
    ("standing", _track(3.0, 0.0, 0.0, 0.0)),
    ("passing well beside", _track(6.0, 1.5, -1.3, 0.0)),
    ("too far off in time", _track(15.0, 0.0, -1.3, 0.0)),
    ("not confirmed", _track(6.0, 0.0, -1.3, 0.0, confirmed=False)),
    # just confirmed, its velocity a guess (sim doorway, 4.4 s: a wall's false track)
    ("velocity unsure", dataclasses.replace(_track(3.1, -1.7, -1.56, 0.67), velocity_cov_m2=np.diag([1.3, 0.96]) ** 2)),
])
def test_others_are_not_stepped_aside_from(name, track):
    a = StepAside()
    assert a.update([track], ORIGIN) == 0.0 and not a.active_ids


def test_the_user_is_a_cane_length_back_along_the_path_walked():
    a = StepAside(AsideParams(user_trail_m=1.0))
    # walked 2 m along +x, then turned left and walked 0.5 m along +y; now facing +y
    for x in np.arange(0.0, 2.0001, 0.05):
        a.update([], (x, 0.0, 0.0))
    for y in np.arange(0.05, 0.5001, 0.05):
        a.update([], (2.0, y, math.pi / 2))
    ux, uy = a.user_point((2.0, 0.5, math.pi / 2))
    # 0.5 m back to the corner, 0.5 m more along -x: (1.5, 0) in the odometry frame, in the
    # robot frame (facing +y at (2, 0.5)): 0.5 m behind, 0.5 m to the left (the corner is cut
    # by at most a path step)
    assert (ux, uy) == pytest.approx((-0.5, 0.5), abs=0.04)
    # no path yet: straight behind
    assert StepAside(AsideParams(user_trail_m=1.0)).user_point(ORIGIN) == pytest.approx((-1.0, 0.0))


def _walk_toward(person_y_m, params, seconds=7.0, person_x0_m=7.5, person_v_mps=-1.3, sideways_sigma_mps=0.1):
    """Guidance and the yield policy in open space as the robot runs them, the robot's pose
    following its own commands; the person walks straight along -x, reported as a confirmed
    track at its true place (a detector that sees it). Returns the least distances (centre to
    centre) of the person from the robot and from the user, who walks the robot's path 1.2 m
    behind, and what the user heard."""
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    pol = YieldPolicy(YieldParams(aside=params), ear)
    x = y = yaw = 0.0
    v_meas = 0.0
    path = [(x, y)]
    d_robot = d_user = math.inf
    empty = percept(np.zeros((0, 2)))
    for k in range(int(seconds * 1e9 / DT_NS)):
        now = k * DT_NS
        t = now / 1e9
        px, py = person_x0_m + person_v_mps * t, person_y_m
        c, s = math.cos(yaw), math.sin(yaw)
        rel = (c * (px - x) + s * (py - y), -s * (px - x) + c * (py - y))
        vel = (c * person_v_mps, -s * person_v_mps)
        tracks = [_sure(_track(*rel, *vel), sideways_sigma_mps)]
        off = pol.aside_offset(now, tracks, (x, y, yaw))
        d = g.step(now, empty, (x, y, yaw), GRIP, v_meas, off)
        yd = pol.apply(now, tracks, d.v_mps, d.omega_rps)
        v, om = (yd.v_mps, yd.omega_rps) if yd.yielding else (d.v_mps, d.omega_rps)
        x += v * math.cos(yaw) * DT_NS / 1e9
        y += v * math.sin(yaw) * DT_NS / 1e9
        yaw += om * DT_NS / 1e9
        v_meas = v
        if math.dist(path[-1], (x, y)) >= 0.02:
            path.append((x, y))
        # the user: 1.2 m back along the path (or at its start)
        left, ux, uy = 1.2, x, y
        for qx, qy in reversed(path):
            step = math.dist((ux, uy), (qx, qy))
            if step >= left:
                ux, uy = ux + left / step * (qx - ux), uy + left / step * (qy - uy)
                left = 0.0
                break
            left -= step
            ux, uy = qx, qy
        ux -= left
        d_robot = min(d_robot, math.hypot(px - x, py - y))
        d_user = min(d_user, math.hypot(px - ux, py - uy))
    return d_robot, d_user, ear.said


# (-0.25 m: its line passes right of the robot, and the track knows it (+-0.16 m at the meeting),
# so the robot steps left; with a sideways sigma of 0.1 m/s (+-0.58 m) it would keep right, the
# side people keep to, and cross the line: slower, the user 0.46 m from the person, centre to centre)
@pytest.mark.parametrize("person_y_m, sigma", [(0.0, 0.1), (0.25, 0.1), (-0.25, 0.03)])
def test_walking_head_on_the_robot_and_the_user_both_leave_the_persons_way(person_y_m, sigma):
    d_robot, d_user, said = _walk_toward(person_y_m, AsideParams(), sideways_sigma_mps=sigma)
    # a person and the user are ~0.22 m in radius, the robot's body ~0.2-0.3 m from its centre
    assert d_robot > 0.6 and d_user > 0.6, (d_robot, d_user)
    assert any(text.startswith("person ahead, stepping") for text in said)


def test_without_the_step_aside_the_person_walks_into_them():
    """The same encounter with stepping aside off: the policy waits in the person's way."""
    d_robot, d_user, _ = _walk_toward(0.0, AsideParams(enabled=False))
    assert min(d_robot, d_user) < 0.3


def test_after_a_step_aside_the_robot_returns_to_its_line_and_the_goal_holds():
    """Stepping aside is no new way on: the robot heads back to the line it walked before (in
    `sidewalk` the goal had relaxed to the step's heading and the robot walked the user along
    the road), and the goal relaxes again only once it is back on the line."""
    g = Guidance(GC, DRIVE, (320, 240), Ear())
    empty = percept(np.zeros((0, 2)))
    now = 0
    g.step(now, empty, (0.0, 0.0, 0.0), GRIP, 0.8)
    for k in range(30):                   # stepping aside: 1 m to the right of the line along +x
        now += DT_NS
        g.step(now, empty, (1.0, -0.03 * k, -0.7), GRIP, 0.8, -math.radians(45))
    targets = []
    for k in range(60):                   # the step is over, 0.9 m right of the line
        now += DT_NS
        g.step(now, empty, (2.0, -0.9, 0.0), GRIP, 0.8)
        targets.append(wrap_angle(g.target_heading_rad))
    assert g.goal_heading_rad == pytest.approx(0.0, abs=1e-9)      # no relaxing meanwhile
    assert targets[-1] > math.radians(10)                          # heading back left, to the line
    for k in range(150):                  # back on the line: the goal follows the robot again
        now += DT_NS
        g.step(now, empty, (4.0, -0.1, -0.1), GRIP, 0.8)
    assert g.goal_heading_rad < -0.05


def test_a_looming_track_is_oncoming_on_one_sigma_of_its_speed_a_detector_track_on_two():
    """A walker the looming test confirmed (ids from looming.ID_BASE; sidewalk, seed 1: 3.7 m
    ahead, 1.1 m/s toward the robot) whose speed is known to 0.4 m/s: 1.1 - 2 x 0.4 < 0.4, so a
    people-detector track that unsure is waited for; 1.1 - 0.4 >= 0.4: the looming one, which is
    confirmed only once it walks at the robot, is stepped aside from."""
    from robotapp.perception.looming import ID_BASE
    unsure = dataclasses.replace(_track(3.7, -0.1, -1.1, 0.26), velocity_cov_m2=np.eye(2) * 0.4 ** 2)
    detector = StepAside()
    assert detector.update([unsure], ORIGIN) == 0.0
    looming = StepAside()
    assert looming.update([dataclasses.replace(unsure, id=ID_BASE + 6)], ORIGIN) != 0.0
    assert looming.active_ids == {ID_BASE + 6}


def test_a_walk_head_on_is_judged_on_its_sideways_speed_less_its_uncertainty():
    """sidewalk, seed 3, 16.7 s: a walker 4 m ahead, head-on, tracked as 1.2 m/s toward the
    robot and 1.5 +- 0.8 m/s sideways, 52 degrees off straight at it by its mean. Taken at its
    mean it was crossing; the robot waited in their way and was walked into. Less one sigma
    of the sideways speed it may be walking at the robot: a step aside. A track that sure of
    a sideways walk still crosses."""
    from robotapp.perception.looming import ID_BASE
    head_on = dataclasses.replace(_track(4.0, 0.1, -1.2, 1.5, tid=ID_BASE + 6),
                                  velocity_cov_m2=np.array([[0.30, 0.01], [0.01, 0.66]]))
    a = StepAside()
    assert a.update([head_on], ORIGIN) != 0.0 and a.active_ids == {ID_BASE + 6}
    crossing = dataclasses.replace(head_on, velocity_cov_m2=np.array([[0.30, 0.01], [0.01, 0.05]]))
    assert StepAside().update([crossing], ORIGIN) == 0.0
