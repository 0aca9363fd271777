"""Perception stages in child processes (robotapp/perception/worker.py): the moving-object
detector and ground speed give the same results as in the loop's process, one frame later;
a worker that dies or hangs is an error of its role, and a new one starts after the backoff."""
from __future__ import annotations

import dataclasses
import os
import signal

import numpy as np
import pytest

from hal.interfaces import Frame
from robotapp.perception.moving import MovingParams
from robotapp.perception.moving_stage import ROLE, MovingStage, carry_tracks
from robotapp.perception.moving_synth import Cylinder, SynthCamera, World, render
from robotapp.perception.worker import RESTART_BACKOFF_S, WorkerError

CAM = SynthCamera()
DT = 1 / 30
V = 0.6


class _Ego:
    """Perception's egomotion stand-in: straight ahead at V from t = 0."""

    def motion_between(self, t0_ns, t1_ns):
        return (V * (t1_ns - t0_ns) / 1e9, 0.0, 0.0)


def _frames(n, seed=0):
    person = Cylinder(4.0, -1.2, vy_mps=1.2, seed=7)
    world = World(cylinders=[person], backdrop_radius_m=14.0)
    rng = np.random.default_rng(seed)
    for k in range(n):
        img = render(world, CAM, k * DT, (V * k * DT, 0.0, 0.0), rng=rng)[0]
        yield Frame(int(round(k * DT * 1e9)), k, img)


def _same_tracks(a, b):
    assert [t.id for t in a] == [t.id for t in b]
    for x, y in zip(a, b):
        assert x.position_m == y.position_m and x.velocity_mps == y.velocity_mps


@pytest.fixture
def stage():
    # every other frame: the frames between runs check the carried tracks too
    s = MovingStage(CAM.info(), CAM.settings(), MovingParams(worker=True, worker_timeout_s=5.0, run_every=2))
    yield s
    s.close()


def test_the_worker_gives_the_inline_results_one_frame_later(stage):
    inline = MovingStage(CAM.info(), CAM.settings(), MovingParams(run_every=2))
    assert inline.worker is None and stage.worker is not None and stage.detector is None
    prev_inline = None
    runs = 0
    for f in _frames(40):
        t_in = inline.process(f, _Ego())
        t_w = stage.process(f, _Ego())
        assert stage.ran == inline.ran and stage.error is None
        if prev_inline is not None and not inline.ran and f.seq > 2:
            # the run of the frame before has come back: the same result, bit for bit
            res_i, res_w = prev_inline, stage.result
            assert np.array_equal(res_i.mask, res_w.mask) and np.array_equal(res_i.d2, res_w.d2)
            _same_tracks(res_i.tracks, res_w.tracks)
            # and its tracks carried to this frame are what the inline stage carries
            _same_tracks(t_w, t_in)
            runs += 1
        prev_inline = inline.result if inline.ran else None
    assert runs >= 15
    assert any(inline.result.confirmed)          # the scene has someone to track


def test_every_frame_the_worker_gives_the_frame_befores_inline_result():
    """The default: the detector runs on every frame, and the worker's result taken on a frame
    is the inline stage's of the frame before, bit for bit."""
    inline = MovingStage(CAM.info(), CAM.settings(), MovingParams())
    worker = MovingStage(CAM.info(), CAM.settings(), MovingParams(worker=True, worker_timeout_s=5.0))
    assert MovingParams().run_every == 1
    try:
        prev, compared = None, 0
        for f in _frames(30):
            inline.process(f, _Ego())
            worker.process(f, _Ego())
            assert inline.ran == worker.ran == (f.seq > 0) and worker.error is None
            if prev is not None:
                res_w = worker.result
                assert np.array_equal(prev.mask, res_w.mask) and np.array_equal(prev.d2, res_w.d2)
                _same_tracks(prev.tracks, res_w.tracks)
                compared += 1
            prev = inline.result if inline.ran else None
        assert compared >= 25 and any(inline.result.confirmed)
    finally:
        worker.close()


def test_the_looming_test_in_the_worker_gives_the_inline_results_one_frame_later():
    """The looming test's flow runs in the people detector's worker: its groups come back one
    frame late, the same as inline, and so do the looming tracks (their tracker is here)."""
    from robotapp.perception.params import PerceptionConfig
    from tests.perception.test_moving import _Ego as Straight
    pc, v = PerceptionConfig(), 0.9
    world = World(cylinders=[Cylinder(10.0, 0.3, vx_mps=-1.3, seed=7)], backdrop_radius_m=14.0)
    # the detector every other frame: on the frame after a run the worker's result is back
    # and the inline stage only carries, so the two stages' tracks compare
    inline = MovingStage(CAM.info(), CAM.settings(), MovingParams(run_every=2), pc)
    worker = MovingStage(CAM.info(), CAM.settings(), MovingParams(worker=True, worker_timeout_s=5.0, run_every=2), pc)
    rng = np.random.default_rng(0)
    try:
        pending, compared, found = None, 0, 0
        for k in range(100):
            img = render(world, CAM, k * DT, (v * k * DT, 0.0, 0.0), rng=rng)[0]
            f = Frame(int(round(k * DT * 1e9)), k, img)
            t_in = inline.process(f, Straight(v))
            t_w = worker.process(f, Straight(v))
            assert worker.error is None
            if pending is not None:
                groups, tracks = pending
                assert worker.looming.groups == groups
                assert [t.id for t in worker.looming.tracks] == [t.id for t in tracks]
                _same_tracks(t_w, t_in)
                compared += 1
                found += bool(groups)
            pending = (list(inline.looming.groups), list(inline.looming.tracks)) if inline.ran else None
        assert compared >= 40 and found >= 5, (compared, found)
    finally:
        worker.close()


def test_tracks_of_a_run_are_carried_from_the_runs_frame(stage):
    frames = list(_frames(12))
    for f in frames:
        stage.process(f, _Ego())
    # frame 10 ran; frame 11 took its result: its tracks are frame 10's, carried one frame on
    assert stage._confirmed_t_ns == frames[10].t_ns and stage._confirmed
    t0, t1 = frames[10].t_ns, frames[11].t_ns
    _same_tracks(stage.seen, carry_tracks(stage._confirmed, (t1 - t0) / 1e9, *_Ego().motion_between(t0, t1)))


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_a_worker_that_dies_or_hangs_is_an_error_and_is_restarted(sig):
    stage = MovingStage(CAM.info(), CAM.settings(), MovingParams(worker=True, worker_timeout_s=0.5))
    try:
        frames = list(_frames(60))
        for f in frames[:8]:
            stage.process(f, _Ego())
        old_pid = stage.worker.worker.pid
        os.kill(old_pid, sig)
        errors_at = []
        for f in frames[8:]:
            tracks = stage.process(f, _Ego())
            if stage.error is not None:
                errors_at.append(f.seq)
                assert tracks == [] and stage.tracks == []     # nothing is known of people meanwhile
        assert errors_at and errors_at[0] <= 10               # the run due after the kill (frame 8 or 10)
        assert stage.error is None                            # restarted, and running again
        assert stage.worker.worker is not None and stage.worker.worker.pid != old_pid and stage.worker.restarts == 1
        # restarted RESTART_BACKOFF_S[0] of frame time after the failure, not before
        assert (errors_at[-1] - errors_at[0] + 1) * DT >= RESTART_BACKOFF_S[0] - DT
        runs = stage.runs
        for f in frames[-4:]:
            stage.process(dataclasses.replace(f, t_ns=f.t_ns + 10**8, seq=f.seq + 100), _Ego())
        assert stage.runs > runs and stage.error is None
    finally:
        stage.close()


def test_the_error_names_the_people_detector():
    err = WorkerError(ROLE, "no answer to a call in 1 s")
    assert err.device == ROLE == "people_detector" and "no answer" in str(err)


def test_the_ground_speed_worker_gives_the_inline_estimates_one_frame_later():
    from robotapp.perception.ground_speed_sim import DownwardRenderer, SensorNoise, ground_texture
    from robotapp.perception.ground_speed_stage import GroundSpeedStage
    from tests.perception.test_ground_speed import DOWN, frame, px_per_frame
    tex = ground_texture("gravel", 512, DOWN.mount_height_m / DOWN.fy_px, seed=3)
    renderer = DownwardRenderer(tex, DOWN.width, DOWN.height, noise=SensorNoise(seed=4))
    inline = GroundSpeedStage(DOWN, "ground")
    worker = GroundSpeedStage(DOWN, "ground", worker=True, timeout_s=5.0)
    try:
        assert inline.worker is None and worker.estimator is None
        dy = px_per_frame(0.03)
        want, got = [], []
        for i in range(40):
            f = frame(i, renderer.render(0.0, i * dy, 0.0, 0.5 * dy))
            want.append(inline.update(f.t_ns, f, 0.03, 0.0))
            got.append(worker.update(f.t_ns, f, 0.03, 0.0))
        assert got[0] is None and worker.error is None
        assert got[1:] == want[:-1]                      # the same estimates, each a frame later
        assert sum(g is not None for g in got) >= 30
    finally:
        worker.close()
