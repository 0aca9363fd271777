"""The realtime sim's render process (hal/sim/render_proc.py): the same pixels and truth as the
renderer in the loop's process, newest-wins delivery, and a dead child as a camera fault."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from hal.errors import DeviceError
from hal.sim.render_proc import RenderProcess


def _wait_done(proc: RenderProcess, key: int) -> None:
    assert proc.wait(key, 30.0), f"frame {key} did not come"


def test_child_renders_what_the_parent_would(sim_hal):
    hal, world, _ = sim_hal("corridor")
    cam = hal.camera
    ref = copy.deepcopy(cam.renderer)         # same noise generator state as the child's copy
    proc = RenderProcess(cam.renderer, role="camera")
    try:
        t = world.t0_ns
        pose, people = world.pose_at(t), world.people_for_render(t)
        assert proc.submit(0, pose, people)
        _wait_done(proc, 0)
        got = proc.take(0)
        gray, depth, obj = ref.render(pose, people)
        assert np.array_equal(got["gray"], gray)
        assert np.array_equal(got["depth"], depth) and np.array_equal(got["obj"], obj)
        assert got["gray"].dtype == np.uint8 and got["gray"].shape == (240, 320)
    finally:
        proc.close()


def test_newest_finished_frame_wins_and_older_ones_are_freed(sim_hal):
    hal, world, _ = sim_hal("corridor")
    proc = RenderProcess(hal.camera.renderer, role="camera", slots=3)
    try:
        pose, people = world.pose_at(world.t0_ns), world.people_for_render(world.t0_ns)
        for key in (1, 2, 3):
            assert proc.submit(key, pose, people)
            _wait_done(proc, key)
        assert proc.newest_done(2) == 2 and proc.newest_done(10) == 3
        assert proc.submit(4, pose, people)          # all slots full: the older finished ones are recycled
        _wait_done(proc, 4)
        proc.take(4)                                  # nothing older will ever be delivered
        assert proc.newest_done(10) is None
        # requests that queue up behind a render are skipped, newest wins, and every slot comes back
        for key in (5, 6, 7):
            assert proc.submit(key, pose, people)
        _wait_done(proc, 7)
        proc.collect()
        assert not proc._busy and proc.newest_done(10) == 7
        proc.take(7)
        assert sorted(proc._free) == [0, 1, 2]
    finally:
        proc.close()


def test_dead_child_is_a_device_error(sim_hal):
    hal, world, _ = sim_hal("corridor")
    proc = RenderProcess(hal.camera.renderer, role="camera")
    try:
        proc._proc.kill()
        proc._proc.join(5)
        pose, people = world.pose_at(world.t0_ns), world.people_for_render(world.t0_ns)
        with pytest.raises(DeviceError) as err:
            proc.submit(7, pose, people)
            proc.wait(7, 2.0)
            proc.collect()
        assert err.value.device == "camera" and "render process" in str(err.value)
    finally:
        proc.close()


def test_realtime_camera_delivers_frames_from_the_child(sim_hal):
    """Paced to the wall clock, the sim camera's frames come from the child: new frames with
    their own capture time, and truth to score them."""
    hal, world, _ = sim_hal("corridor", realtime=True)
    cam, clock = hal.camera, hal.clock
    assert cam._worker is not None
    seen = []
    t = clock.now_ns()
    for _ in range(600):                    # up to 20 s: a loaded machine renders slowly
        t += 33_333_333
        clock.sleep_until_ns(t)
        f = cam.latest()
        if f is not None and (not seen or f.seq != seen[-1].seq):
            seen.append(f)
        if len(seen) >= 5:
            break
    assert len(seen) >= 5
    seqs = [f.seq for f in seen]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    for f in seen[-3:]:
        assert f.t_ns == world.t0_ns + f.seq * cam.period_ns
        truth = world.truth("camera", f.seq)
        assert truth is not None and truth.depth_m.shape == f.gray.shape
        assert np.isfinite(truth.depth_m).mean() > 0.5 and f.gray.std() > 5
    hal.close()
    with pytest.raises(DeviceError):
        cam.latest()


def test_render_process_death_in_a_realtime_run_is_a_spoken_safe_stop(tmp_path):
    """The child dies mid-run: the camera raises DeviceError, the supervisor faults, the robot
    says so and commands zero speed; the run itself ends normally."""
    from robotapp.simrun import SimOptions, SimRun
    run = SimRun(SimOptions(scenario="corridor", duration_s=3.0, realtime=True, out_dir=str(tmp_path),
                            progress=False, speech="text"))
    cam = run.hal.camera
    killed = []

    def kill_once():
        if not killed and run.world.t_s >= 1.5:
            killed.append(run.world.t_s)
            cam._worker._proc.kill()
    run.app.loop.observers.insert(0, kill_once)
    report = run.run()
    assert killed
    after = [e for e in report["events"] if e["t_s"] >= killed[0]]
    faults = [e for e in after if e.get("kind") == "safety" and e.get("verdict") == "fault"
              and "camera-error" in e.get("causes", [])]
    assert faults, "the camera fault was not raised"
    assert any(e.get("kind") == "say" and "camera fault" in e.get("text", "") for e in after)
    drive = run.hal.drive.commands
    t_fault_ns = run.world.t0_ns + int(faults[0]["t_s"] * 1e9)
    assert any(t >= t_fault_ns - 1e5 and cmd == (0.0, 0.0) for t, cmd in drive)
