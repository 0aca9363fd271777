"""The person-yield policy: encounters -> a speed cap (wait / slow) and what the user hears."""
from __future__ import annotations

import numpy as np
import pytest

from robotapp.guidance.yielding import YieldParams, YieldPolicy
from robotapp.perception.tracking import Track

TICK_NS = 33_333_333


def _track(x, y, vx, vy, tid=1, confirmed=True):
    return Track(id=tid, confirmed=confirmed, position_m=(x, y), velocity_mps=(vx, vy),
                 position_cov_m2=np.eye(2) * 0.01, velocity_cov_m2=np.eye(2) * 0.01, hits=5, misses=0,
                 age_frames=5)


class _Interaction:
    def __init__(self):
        self.said, self.patterns = [], []

    def say(self, text, priority, now_ns, key=None):
        self.said.append((text, now_ns))

    def vibrate(self, name, now_ns):
        self.patterns.append(name)


def _run(policy, tracks_at, v_want=1.0, n=60, t0=0):
    out = []
    for k in range(n):
        now = t0 + k * TICK_NS
        out.append(policy.apply(now, tracks_at(k), v_want, 0.2))
    return out


def test_no_people_no_cap():
    pol = YieldPolicy()
    for d in _run(pol, lambda k: []):
        assert not d.yielding and d.v_mps == 1.0 and d.omega_rps == 0.2


def test_a_person_crossing_close_ahead_makes_the_robot_wait_and_the_user_hears_it():
    ui = _Interaction()
    pol = YieldPolicy(interaction=ui)
    # from the left (y > 0) walking right at 1.2 m/s, 2 m ahead: on a collision course
    ds = _run(pol, lambda k: [_track(2.0, 1.2 - 1.2 * k / 30, 0.0, -1.2)], n=30)
    assert all(d.yielding for d in ds[1:])
    v = [d.v_mps for d in ds]
    assert v[-1] == 0.0 and ds[-1].reason == "waiting for a person"
    # braking no harder than the limit: 1.5 m/s^2 -> 0.05 m/s per tick
    assert max(a - b for a, b in zip(v, v[1:])) <= 1.5 * TICK_NS / 1e9 + 1e-9
    assert ui.said[0][0] == "person crossing from the left"
    assert len(ui.said) == 1 and ui.patterns == ["stop"]


def test_a_person_coming_head_on_is_person_ahead():
    ui = _Interaction()
    pol = YieldPolicy(interaction=ui)
    _run(pol, lambda k: [_track(3.0 - 1.0 * k / 30, 0.1, -1.0, 0.0)], n=10)
    assert ui.said[0][0] == "person ahead"


def test_a_far_collision_course_slows_and_a_person_walking_away_does_not():
    pol = YieldPolicy(YieldParams(wait_time_s=1.0, wait_range_m=1.5))
    # 4.5 m ahead walking slowly toward the path from the right: closest approach (~0.15 m) in
    # ~4.5 s at the wanted speed: slow, not wait (the track is held where it is)
    ds = _run(pol, lambda k: [_track(4.5, -1.2, 0.0, 0.3)], n=60)
    assert ds[-1].yielding and ds[-1].v_mps == pytest.approx(YieldParams().slow_speed_mps)
    pol = YieldPolicy()
    ds = _run(pol, lambda k: [_track(3.0, 1.0, 0.0, 1.2)], n=30)       # leaving to the left
    assert not any(d.yielding for d in ds)
    ds = _run(YieldPolicy(), lambda k: [_track(2.0, 0.0, 0.0, 0.0, confirmed=False)], n=10)
    assert not any(d.yielding for d in ds)


def test_the_wait_holds_after_the_person_is_gone_then_the_speed_ramps_up():
    p = YieldParams()
    pol = YieldPolicy(p)
    ds = _run(pol, lambda k: [_track(1.5, 0.0, 0.0, -1.0)] if k < 40 else [], n=120)
    v = np.array([d.v_mps for d in ds])
    hold_ticks = int(p.hold_s * 30)
    assert (v[40:40 + hold_ticks - 1] == 0.0).all()                        # held
    rises = np.diff(v[40 + hold_ticks:])
    assert v[-1] > 0.5 and rises.max() <= p.resume_accel_mps2 * TICK_NS / 1e9 + 1e-9   # ramped
    assert not ds[-1].yielding or ds[-1].v_mps < 1.0


def test_a_person_standing_in_the_path_keeps_the_robot_waiting():
    pol = YieldPolicy()
    ds = _run(pol, lambda k: [_track(1.2, 0.1, 0.0, 0.0)], n=60)
    assert ds[-1].v_mps == 0.0 and ds[-1].yielding


def test_a_long_pause_resets_the_policy():
    pol = YieldPolicy()
    _run(pol, lambda k: [_track(1.5, 0.0, 0.0, -1.0)], n=30)
    d = pol.apply(30 * TICK_NS + 5_000_000_000, [], 1.0, 0.0)
    assert not d.yielding and d.v_mps == 1.0


def test_a_person_predicted_out_of_view_counts_with_its_uncertainty():
    """A track the camera no longer sees (predicted_s > 0) 3 m ahead and 1 m left, walking
    right at 1 m/s: seen exactly, it passes 1.4 m from the robot (no conflict); predicted for a
    second with a 0.7 m sigma, that miss is within the collision distance plus the margin."""
    import dataclasses
    seen = _track(3.0, 1.0, 0.0, -1.0)
    ds = _run(YieldPolicy(), lambda k: [seen], n=10)
    assert not any(d.yielding for d in ds)
    unseen = dataclasses.replace(seen, position_cov_m2=np.eye(2) * 0.49, predicted_s=1.0)
    ds = _run(YieldPolicy(), lambda k: [unseen], n=40)
    assert all(d.yielding for d in ds[1:]) and ds[-1].reason == "waiting for a person"
    # a certain prediction (small sigma) adds no margin worth a yield
    sure = dataclasses.replace(unseen, position_cov_m2=np.eye(2) * 1e-4)
    assert not any(d.yielding for d in _run(YieldPolicy(), lambda k: [sure], n=10))
