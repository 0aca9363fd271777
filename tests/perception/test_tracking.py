"""The tracker's confirmation: a track must move over the ground (tracking.py), slow walkers too."""
from __future__ import annotations

import math

import numpy as np

from robotapp.perception.moving_synth import robot_frame
from robotapp.perception.tracking import Measurement, MultiTracker, TrackerParams

DT = 2 / 30          # the moving stage runs the detector on every 2nd frame
SIGMA_M = 0.08       # per-axis detection noise, as the blobs' covariance says


def _walk(tracker, start, velocity, robot_v_mps, robot_w_rps, steps, rng, drift_mps=(0.0, 0.0)):
    """Detections of a target (ground frame) seen from a robot that drives and turns; returns
    the first step at which its track was confirmed (None: never) and the last tracks."""
    x = y = yaw = 0.0
    cov = np.eye(2) * SIGMA_M ** 2
    first = None
    tracks = []
    for k in range(1, steps + 1):
        yaw += robot_w_rps * DT
        x += robot_v_mps * DT * math.cos(yaw - robot_w_rps * DT / 2)
        y += robot_v_mps * DT * math.sin(yaw - robot_w_rps * DT / 2)
        target = np.asarray(start) + (np.asarray(velocity) + np.asarray(drift_mps)) * k * DT
        meas = np.array(robot_frame((x, y, yaw), tuple(target))) + rng.normal(0, SIGMA_M, 2)
        tracker.predict(DT, robot_v_mps, robot_w_rps, 0.02, 0.01)
        tracks = tracker.update([Measurement(tuple(meas), cov)])
        if first is None and tracks and tracks[0].confirmed:
            first = k
    return first, tracks


def test_a_slow_walker_is_confirmed_by_its_history_within_two_seconds():
    """0.5 m/s across the robot's path while it drives at 0.8 m/s: the displacement over the
    track's history confirms it (alone: the filter's velocity gate off)."""
    steps = int(2.0 / DT)
    history_only = TrackerParams(speed_gate_chi2=math.inf)
    for seed in range(5):
        first, tracks = _walk(MultiTracker(history_only), (4.0, 1.5), (0.0, -0.5), 0.8, 0.0, steps,
                              np.random.default_rng(seed))
        assert first is not None, f"seed {seed}: never confirmed"
        assert len(tracks) == 1
        assert math.hypot(*tracks[0].velocity_mps) > 0.3


def test_a_brisk_walker_is_confirmed_within_a_second():
    for seed in range(5):
        first, _ = _walk(MultiTracker(), (4.0, 2.5), (0.0, -1.4), 0.8, 0.0, int(1.0 / DT), np.random.default_rng(seed))
        assert first is not None, f"seed {seed}: never confirmed"


def test_the_history_test_does_not_confirm_static_things():
    """A static object (a post flagged at its edges) and one whose detections creep at
    0.15 m/s (a contact that changes as the robot nears it), the robot driving and turning:
    the history test (alone: the filter's velocity gate off) never confirms them over 4 s."""
    history_only = TrackerParams(speed_gate_chi2=math.inf)
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        for drift in ((0.0, 0.0), (-0.15, 0.0), (0.0, 0.15)):
            first, tracks = _walk(MultiTracker(history_only), (5.0, -1.0), (0.0, 0.0), 0.8, 0.15, int(4.0 / DT), rng, drift)
            assert first is None, f"seed {seed}, drift {drift}: confirmed at step {first}"
            assert tracks, "the static object's track was lost"


def test_the_history_is_carried_with_the_robot_and_bounded():
    """The remembered detections of a static point stay where the point is, in the current
    robot frame, and cover about history_s."""
    tr = MultiTracker()
    cov = np.eye(2) * 0.01
    x = y = yaw = 0.0
    v, w = 1.0, 0.3
    point = (5.0, 1.0)
    for _ in range(60):
        yaw += w * DT
        x += v * DT * math.cos(yaw - w * DT / 2)
        y += v * DT * math.sin(yaw - w * DT / 2)
        tr.predict(DT, v, w)
        tr.update([Measurement(robot_frame((x, y, yaw), point), cov)])
    f = tr._tracks[0]
    here = np.array(robot_frame((x, y, yaw), point))
    for _, pos, _ in f.history:
        assert np.linalg.norm(pos - here) < 1e-6
    span = f.age_s - f.history[0][0]
    assert tr.params.history_s <= span < tr.params.history_s + 1.5 * DT
