"""A perception worker process dies mid-walk (boards/sim.toml runs the people detector and
ground speed in children, robotapp/perception/worker.py). The robot treats it as a device
fault (issue 10). The people detector: zero speed within 100 ms of detection, told and felt,
a new worker after the backoff, and guiding again on the user's go, not before. Ground
speed: as a lost ground camera, slow (slip can no longer be seen), told, and full speed again
once a new worker runs, without a go."""
from __future__ import annotations

import os
import signal

from robotapp.simrun import SimOptions, SimRun
from tests.sim.test_faults import GO_AGAIN_S, HALL, INJECT_S, RUN_S


def _run_killing(tmp_path, scenario_file, worker_of):
    """A run of the fault tests' hall whose worker `worker_of(robot)` is killed at INJECT_S."""
    run = SimRun(SimOptions(scenario=scenario_file(HALL), duration_s=RUN_S, out_dir=str(tmp_path),
                            progress=False, speech="text"))
    world = run.hal.extras["world"]
    killed = {}

    def kill(robot) -> None:
        if not killed and world.t_s >= INJECT_S:
            killed["pid"], killed["t_s"] = worker_of(robot).worker.pid, world.t_s
            os.kill(killed["pid"], signal.SIGKILL)

    run.app.after_tick.append(kill)
    return run, run.run(), killed


def test_a_dead_people_detector_stops_the_robot_until_a_new_one_runs_and_the_user_says_go(tmp_path, scenario_file):
    run, report, killed = _run_killing(tmp_path, scenario_file, lambda robot: robot.moving.worker)
    world = run.hal.extras["world"]
    robot = run.app.robot
    assert killed and robot.moving.worker.worker is None      # closed with the robot
    assert robot.moving.worker.restarts == 1
    ev = report["events"]
    faults = [e for e in ev if e["kind"] == "safety" and "people_detector-error" in e["causes"]]
    assert faults, "the dead worker was never a safety cause"
    detected = faults[0]["t_s"]
    assert faults[0]["verdict"] == "fault"
    # detected at the run after the kill: the next frame or the one after (30 fps), plus a tick
    assert detected - killed["t_s"] <= 0.15
    said = [e for e in ev if e["kind"] == "say" and e["t_s"] >= detected - 1e-4 and "people detector" in e["text"]]
    assert said and said[0]["t_s"] - detected <= 0.2 and said[0]["priority"] == 2
    assert any(e["kind"] == "haptic" and e["pattern"] == "fault" and e["t_s"] >= detected - 1e-4 for e in ev)
    # zero speed from the first tick after detection (the drive's commands, not the robot's word)
    t_det_ns = world.t0_ns + int((detected + 0.100) * 1e9)
    t_go_ns = world.t0_ns + int(GO_AGAIN_S * 1e9)
    during = [(left, right) for t, (left, right) in run.hal.drive.commands if t_det_ns <= t < t_go_ns]
    assert during and all(left == 0.0 and right == 0.0 for left, right in during)
    # not guiding again before the user's go, and guiding after it (a new worker was running by then)
    modes = [(e["t_s"], e["mode"]) for e in ev if e["kind"] == "mode" and e["t_s"] > detected]
    assert all(m != "guiding" for t, m in modes if t < GO_AGAIN_S)
    assert any(m == "guiding" for t, m in modes if t >= GO_AGAIN_S)
    assert robot.moving.runs > 0 and robot.moving.error is None


def test_a_dead_ground_speed_worker_slows_the_robot_until_a_new_one_runs(tmp_path, scenario_file):
    run, report, killed = _run_killing(tmp_path, scenario_file, lambda robot: robot.ground_speed_stage.worker)
    robot = run.app.robot
    assert killed and robot.ground_speed_stage.worker.restarts == 1
    ev = report["events"]
    lost = [e for e in ev if e["kind"] == "safety" and "ground_speed-error" in e["causes"]]
    assert lost and lost[0]["verdict"] == "slow" and lost[0]["t_s"] - killed["t_s"] <= 0.1
    assert any(e["kind"] == "say" and "ground speed" in e["text"] and e["t_s"] >= lost[0]["t_s"] - 1e-4 for e in ev)
    # the speed is capped while it lasts, and the cause ends once a new worker runs (no go needed)
    cap = run.app.config.safety.slow_speed_mps
    world = run.hal.extras["world"]
    r = run.app.config.settings("drive").wheel_radius_m
    t0 = world.t0_ns + int((lost[0]["t_s"] + 0.1) * 1e9)
    t1 = world.t0_ns + int((killed["t_s"] + 1.0) * 1e9)        # the restart backoff
    during = [r * (left + right) / 2 for t, (left, right) in run.hal.drive.commands if t0 <= t < t1]
    assert during and max(during) <= cap + 1e-6
    cleared = [e for e in ev if e["kind"] == "safety" and e["t_s"] > lost[0]["t_s"]
               and "ground_speed-error" not in e["causes"]]
    assert cleared and 0.9 <= cleared[0]["t_s"] - killed["t_s"] <= 1.3
    assert robot.ground_speed is not None and robot.ground_speed_stage.error is None
