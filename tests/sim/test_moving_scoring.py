"""The moving-object scoring of robotapp sim (issue 6, seed 004's counting) on known cases."""
from __future__ import annotations

import math

import pytest

from robotapp.perception.tracking import Track
from robotapp.simrun import MOVING_GATE_M, MovingScore, PersonTruth, match_tracks

import numpy as np


def _track(x, y, confirmed=True, tid=1):
    return Track(id=tid, confirmed=confirmed, position_m=(x, y), velocity_mps=(0.0, 1.0),
                 position_cov_m2=np.eye(2) * 0.01, velocity_cov_m2=np.eye(2) * 0.01, hits=5, misses=0,
                 age_frames=5)


def test_hungarian_matching_is_one_to_one_and_gated():
    # two tracks near one person: only the nearer one matches; a track beyond the gate never
    pairs = match_tracks([(2.0, 0.1), (2.0, 0.5), (6.0, 0.0)], [(2.0, 0.0)])
    assert pairs == [(0, 0)]
    assert match_tracks([(3.0, 0.0)], [(3.0 + MOVING_GATE_M + 0.01, 0.0)]) == []
    assert match_tracks([(3.0, 0.0)], [(3.0 + MOVING_GATE_M - 0.01, 0.0)]) == [(0, 0)]
    # the assignment minimises the total distance, not greedily per track
    pairs = sorted(match_tracks([(2.0, 0.0), (2.0, 0.7)], [(2.0, 0.35), (2.0, 1.0)]))
    assert pairs == [(0, 0), (1, 1)]
    assert match_tracks([], [(1.0, 1.0)]) == [] and match_tracks([(1.0, 1.0)], []) == []


def test_precision_counts_matched_confirmed_tracks_over_all_confirmed_tracks():
    s = MovingScore()
    # frame 1: a track on a person, a false one (a pillar), an unconfirmed one (ignored)
    s.add_frame([_track(3.0, 0.0), _track(4.0, 3.0, tid=2), _track(3.1, 0.2, confirmed=False, tid=3)],
                [PersonTruth(1000, (3.2, 0.1), True)])
    # frame 2: a track on a standing person far away: a true positive, though it does not count for recall
    s.add_frame([_track(8.0, 1.0)], [PersonTruth(1001, (8.3, 1.0), False)])
    r = s.report()
    assert (r["true_positives"], r["false_positives"]) == (2, 1)
    assert r["precision"] == pytest.approx(2 / 3)


def test_recall_is_per_person_and_frame_recall_per_person_and_frame():
    s = MovingScore()
    a, b = 1000, 1001
    # person a counts in 4 frames, matched in 1; person b counts in 2 frames, never matched
    # (a track 1 m away is outside the gate); a frame where a does not count (out of view)
    # matched does not make it detected
    s.add_frame([_track(4.0, 0.0)], [PersonTruth(a, (9.0, 0.0), False), PersonTruth(b, (3.0, 1.0), True)])
    s.add_frame([_track(4.0, 0.0)], [PersonTruth(a, (4.1, 0.0), True), PersonTruth(b, (3.0, 1.0), True)])
    s.add_frame([], [PersonTruth(a, (4.0, 0.0), True)])
    s.add_frame([], [PersonTruth(a, (3.9, 0.0), True)])
    s.add_frame([], [PersonTruth(a, (3.8, 0.0), True)])
    r = s.report()
    assert r["people_counted"] == 2 and r["people_detected"] == 1
    assert r["recall"] == pytest.approx(0.5)
    assert r["pairs_counted"] == 6
    assert r["frame_recall"] == pytest.approx(1 / 6)
    assert r["false_negatives"] == 5
    # frame 1: the track is 1.4 m from b and 5 m from a: a false positive
    assert (r["true_positives"], r["false_positives"]) == (1, 1)


def test_a_person_matched_only_while_not_counting_is_not_detected():
    s = MovingScore()
    s.add_frame([_track(7.0, 0.0)], [PersonTruth(1000, (7.0, 0.0), False)])   # beyond 5 m: matched, not counted
    s.add_frame([], [PersonTruth(1000, (4.5, 0.0), True)])
    r = s.report()
    assert r["recall"] == 0.0 and r["frame_recall"] == 0.0 and r["precision"] == 1.0


def test_tracks_as_dicts_and_no_frames():
    assert MovingScore().report()["precision"] is None
    s = MovingScore()
    s.add_frame([{"position_m": (2.0, 0.0), "confirmed": True}, {"position_m": (5.0, 0.0), "confirmed": False}],
                [PersonTruth(1000, (2.1, 0.0), True)])
    r = s.report()
    assert r["precision"] == 1.0 and r["recall"] == 1.0 and r["frame_recall"] == 1.0


class _World:
    """Two people: one walking across at 1 m/s, one standing."""

    def person_positions(self, t_ns):
        t = t_ns / 1e9
        return {1000: np.array([3.0, -1.0 + 1.0 * t]), 1001: np.array([2.0, 0.5]), 1002: np.array([-3.0, 0.0])}


class _Truth:
    def __init__(self, t_s, pose, visible):
        self.t_ns = int(t_s * 1e9)
        self.pose = pose
        self.object_id = np.full((240, 320), -1, np.int32)
        for i, pid in enumerate(visible):
            self.object_id[:100, i * 100:i * 100 + 10] = pid


def test_people_truth_in_the_robot_frame_with_the_counting_condition():
    from hal.settings import CameraSettings
    from robotapp.simrun import people_truth
    cam = CameraSettings()
    # the robot at (1, 0) facing +y (left): the walker at (3, 0) is 2 m to its right (y = -2)
    people = {p.pid: p for p in people_truth(_World(), _Truth(1.0, (1.0, 0.0, np.pi / 2), [1000, 1001]), cam)}
    assert people[1000].position_m == pytest.approx((0.0, -2.0), abs=1e-9)
    assert not people[1000].counted           # beside the robot: outside the field of view
    facing = {p.pid: p for p in people_truth(_World(), _Truth(1.0, (0.0, 0.0, 0.0), [1000, 1001]), cam)}
    assert facing[1000].position_m == pytest.approx((3.0, 0.0)) and facing[1000].counted
    assert not facing[1001].counted           # standing still
    assert not facing[1002].counted           # behind the robot
    # the same walker hidden (no visible pixels) or beyond 5 m does not count
    assert not {p.pid: p for p in people_truth(_World(), _Truth(1.0, (0.0, 0.0, 0.0), [1001]), cam)}[1000].counted
    far = {p.pid: p for p in people_truth(_World(), _Truth(1.0, (-2.5, 0.0, 0.0), [1000]), cam)}
    assert far[1000].position_m == pytest.approx((5.5, 0.0)) and not far[1000].counted


@pytest.mark.parametrize("v_mps", [0.0, 0.5, 0.95])
def test_an_intruder_steps_in_front_of_where_the_robot_will_be(v_mps):
    """Seed 000's experiment 2, as open-space-person's [intruders] stage it: the person comes
    into the camera's view while still well off the robot's path (not on a constant bearing
    from outside the view into contact) and stops ahead_m in front of the robot driving
    straight at any steady speed, standing included."""
    from hal.settings import CameraSettings
    from hal.sim.scenario import load_scenario
    from hal.sim.world import World
    sc = load_scenario("open-space-person")
    half_fov = math.radians(CameraSettings().hfov_deg) / 2
    mount_x = CameraSettings().mount_x_m
    for seed in range(4):
        w = World(sc, seed, 0)
        rps = v_mps / w.drive.wheel_radius_m
        w.command_wheels(rps, rps)
        w.advance_to(int((sc.intruders.first_s - 1.0) * 1e9))     # at speed by then
        n0 = len(w.people)
        while len(w.people) == n0:
            w.advance_to(w.t_ns + 5_000_000)
        person = w.people[-1]
        appear = next(e for e in reversed(w.events) if e["kind"] == "person-appears")
        start, stop = (np.asarray(p[:2]) for p in person.spec.waypoints[:2])
        walk_ns = int(np.linalg.norm(stop - start) / person.spec.speed_mps * 1e9)
        t_stop = w.t_ns + walk_ns
        aside_when_seen = None
        while w.t_ns < t_stop:
            c, s = math.cos(w.yaw), math.sin(w.yaw)
            d = person.position(w.t_ns) - (w.x, w.y)
            fwd, left = c * d[0] + s * d[1], -s * d[0] + c * d[1]
            if aside_when_seen is None and abs(math.atan2(left, fwd - mount_x)) < half_fov:
                aside_when_seen = abs(left)
            w.advance_to(min(w.t_ns + 20_000_000, t_stop))
        assert aside_when_seen is not None and aside_when_seen > 0.5, (seed, aside_when_seen)
        c, s = math.cos(w.yaw), math.sin(w.yaw)
        d = stop - (w.x, w.y)
        ahead, aside = c * d[0] + s * d[1], -s * d[0] + c * d[1]
        assert ahead == pytest.approx(appear["ahead_m"], abs=0.1) and abs(aside) < 0.1, (seed, ahead, aside)


def test_an_intruder_stops_on_this_side_of_the_wall_ahead():
    """Driving at the hall's end wall (open-space-person's brick end at x = 5.9 m), the lead
    over the person's walk in would put the stop point behind the wall: it is clipped to the
    free space ahead, clear of the wall; with less room than the robot's travel over the walk
    in plus the least ahead_m, nobody steps in. Over these starts and seeds, all three occur."""
    import dataclasses
    from hal.sim.scenario import load_scenario
    from hal.sim.world import World
    base = load_scenario("open-space-person")
    spec = base.intruders
    v_mps, wall_x, gap_m = 0.95, 5.9, 0.3
    seen = set()
    for start_x_m in (1.0, 2.2, 3.6):
        # at 0.95 m/s the robot is near start_x_m at the first appearance (first_s = 4 s)
        sc = dataclasses.replace(base, robot=dataclasses.replace(base.robot, start=(start_x_m - 3.8, 0.0)))
        for seed in range(4):
            w = World(sc, seed, 0)
            rps = v_mps / w.drive.wheel_radius_m
            w.command_wheels(rps, rps)
            n0 = len(w.people)
            while len(w.people) == n0 and w.t_ns < (spec.first_s + 0.1) * 1e9:
                w.advance_to(w.t_ns + 5_000_000)
            room = wall_x - w.x - spec.radius_m - gap_m
            travel = w.v * spec.side_m / spec.speed_mps
            if room < travel + spec.ahead_m[0] - 0.05:
                assert len(w.people) == n0, "an intruder stepped in with no room ahead"
                seen.add("none")
                continue
            assert len(w.people) == n0 + 1
            stop = np.asarray(w.people[-1].spec.waypoints[1][:2])
            appear = next(e for e in reversed(w.events) if e["kind"] == "person-appears")
            assert stop[0] <= wall_x - spec.radius_m - gap_m + 1e-6
            assert appear["lead_m"] == pytest.approx(min(travel + appear["ahead_m"], room), abs=0.02)
            seen.add("clipped" if travel + appear["ahead_m"] > room else "free")
    assert seen == {"none", "clipped", "free"}
