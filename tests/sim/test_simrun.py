"""End to end: `robotapp sim` on short scenarios, and the scorecard on cases with known answers."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hal.sim.scenario import parse_fault_arg
from robotapp.cli import main
from robotapp.robot import MotionCommand
from robotapp.simrun import SimOptions, SimRun
from tests.sim.conftest import WALL_AHEAD

KEYS = {
    "outcome": {"collisions", "min_clearance_m", "success", "distance_m", "mean_speed_mps"},
    "loop": {"rate_hz", "ticks", "overruns", "tick_ms_median", "tick_ms_p99", "jitter_ms_p99"},
    "perception": {"flow_backend", "flow_points_median", "depth_rel_error_median", "depth_samples",
                   "depth_bad_frame_share", "depth_frames"},
    "moving": {"true_positives", "false_positives", "false_negatives", "precision", "recall", "frame_recall"},
    "ground_speed": {"mean_abs_rel_error", "samples"},
    "user": {"speed_mps_mean", "cane_upper_s", "cane_lower_s", "grip_released_s"},
}


def test_cli_runs_doorway_and_writes_the_report(tmp_path, capsys):
    out = tmp_path / "doorway"
    assert main(["sim", "--duration", "2.5", "--out", str(out), "--quiet", "--video"]) == 0
    text = capsys.readouterr().out
    assert "scenario doorway" in text and str(out) in text
    report = json.loads((out / "report.json").read_text())
    assert {"scenario", "seed", "board", "sim_time_s", "wall_time_s", "faults", "events"} <= set(report)
    for section, keys in KEYS.items():
        assert keys <= set(report[section]), section
    assert report["scenario"] == "doorway" and report["sim_time_s"] == pytest.approx(2.5, abs=0.05)
    assert report["loop"]["ticks"] == pytest.approx(75, abs=2) and report["loop"]["jitter_ms_p99"] is None
    assert report["outcome"]["collisions"] == 0 and report["outcome"]["success"] is False
    assert any(e["kind"] == "say" for e in report["events"])
    assert (out / "trajectory.png").stat().st_size > 10_000 and (out / "camera.mp4").stat().st_size > 10_000


def test_a_bad_scenario_exits_2_naming_the_key(tmp_path, capsys, scenario_file):
    bad = scenario_file({"walls": [{"points": [[0, 0], [1, 0]], "colour": "red"}]})
    assert main(["sim", "--scenario", bad, "--quiet", "--out", str(tmp_path)]) == 2
    assert "walls[0].colour" in capsys.readouterr().err
    assert main(["sim", "--fault", "camera-melt@1", "--quiet"]) == 2


def _run(scenario, tmp_path, duration, drive=None, **kw):
    kw.setdefault("speech", "text")      # definitions, not recognition: phrases as text
    run = SimRun(SimOptions(scenario=scenario, duration_s=duration, out_dir=str(tmp_path), progress=False, **kw))
    if drive is not None:     # no avoidance: the test commands the robot
        run.app.robot.decide = lambda snap, a: MotionCommand(*drive, "test")
        run.app.robot.act = lambda cmd: run.hal.drive.set_velocity(*drive)
    return run.run()


def test_scorecard_counts_a_collision_course(tmp_path, scenario_file):
    report = _run(scenario_file(WALL_AHEAD), tmp_path, 8.0, drive=(0.6, 0.0))
    o = report["outcome"]
    assert o["collisions"] == 1 and o["min_clearance_m"] == 0.0
    assert o["collision_list"][0]["what"] == "wall:0"
    assert o["collision_list"][0]["robot_v_mps"] == pytest.approx(0.6, abs=0.05)    # it drove into the wall
    # 3 m to the wall minus the half body: the robot drove 2.775 m and stopped
    assert o["distance_m"] == pytest.approx(2.775, abs=0.01)
    assert o["mean_speed_mps"] == pytest.approx(2.775 / 8.0, abs=0.01)


def test_scorecard_depth_error_against_truth(tmp_path, scenario_file):
    """A fake percept whose depths are the truth scaled by 1.1 scores a 10 % median error; on
    every third frame they are scaled by 0.8, a whole frame 20 % too near: a bad frame."""
    run = SimRun(SimOptions(scenario=scenario_file(WALL_AHEAD), duration_s=1.5, out_dir=str(tmp_path), progress=False,
                            speech="text"))
    world = run.world

    class Percept:
        pass

    seen = {}

    def perceive(robot):
        f = robot.last_snapshot.frame
        truth = world.truth("camera", f.seq)
        ys, xs = np.mgrid[0:240:12, 0:320:12]
        bad = f.seq % 3 == 0
        z = truth.depth_m[ys, xs] * (0.8 if bad else 1.1)
        seen[f.seq] = bad
        p = Percept()
        p.frame_seq, p.depth_points, p.x = f.seq, np.stack([xs.ravel(), ys.ravel(), z.ravel()], 1), xs.ravel()
        p.flow_backend = "fake"
        robot.last_percept = p
    run.app.after_tick.insert(0, perceive)
    report = run.run()
    perc = report["perception"]
    assert perc["depth_rel_error_median"] == pytest.approx(0.1, abs=1e-3)
    assert perc["depth_samples"] > 100 and perc["flow_backend"] == "fake" and perc["flow_points_median"] == 540
    assert perc["depth_frames"] >= len(seen) - 1 > 30
    assert perc["depth_bad_frame_share"] == pytest.approx(sum(seen.values()) / len(seen), abs=0.02)


def test_injected_faults_are_detected_and_stop_the_robot(tmp_path):
    faults = (parse_fault_arg("camera-disconnect@2:1"), parse_fault_arg("grip-release@4:1.5"))
    report = _run("two-obstacles", tmp_path, 6.0, faults=faults)
    by_kind = {f["kind"]: f for f in report["faults"]}
    cam = by_kind["camera-disconnect"]
    assert cam["injected_s"] == 2.0 and 2.0 <= cam["detected_s"] < 2.2
    assert cam["stopped_s"] is not None and cam["stopped_s"] >= cam["detected_s"]
    grip = by_kind["grip-release"]
    assert grip["detected_s"] is not None and 4.0 <= grip["detected_s"] < 4.0 + 1.0
    assert report["user"]["grip_released_s"] == pytest.approx(1.5, abs=0.01)


def test_same_seed_same_report(tmp_path):
    def strip(r):
        r = dict(r)
        r.pop("wall_time_s")
        r["loop"] = {k: v for k, v in r["loop"].items() if not k.startswith(("tick_ms", "jitter"))}
        return json.dumps(r, sort_keys=True, default=str)
    a = _run("crossing", tmp_path / "a", 2.0, seed=5)
    b = _run("crossing", tmp_path / "b", 2.0, seed=5)
    assert strip(a) == strip(b)


# ------------------------------------------------------------------ bounded scorecard accumulators

def test_sample_median_is_exact_up_to_capacity_then_a_uniform_sample():
    from robotapp.simrun import SampleMedian
    rng = np.random.default_rng(3)
    exact = SampleMedian(capacity=5000)
    values = rng.exponential(0.05, 4999)
    for chunk in np.array_split(values, 7):
        exact.add(chunk)
    assert exact.n == 4999 and exact.median() == float(np.median(values))

    # 40x the capacity, the stream drifting upward: a sample of only the first values (the old
    # cap) or of the last ones would miss the overall median by far more than the tolerance
    long = SampleMedian(capacity=5000)
    stream = [rng.uniform(0, 1, 1000) + k / 200 for k in range(200)]
    for chunk in stream:
        long.add(chunk)
    truth = float(np.median(np.concatenate(stream)))
    assert long.n == 200_000
    assert abs(long.median() - truth) < 0.03, (long.median(), truth)


def test_sample_median_memory_stays_flat_past_capacity():
    import tracemalloc
    from robotapp.simrun import SampleMedian
    m = SampleMedian(capacity=20_000)
    rng = np.random.default_rng(0)
    tracemalloc.start()
    try:
        for _ in range(30):                       # fill it
            m.add(rng.random(1000))
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(300):                      # 15x its capacity more
            m.add(rng.random(1000))
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert m.n == 330_000
    assert after - before < 50_000, after - before   # 2.4 MB of values went through


def test_count_median_and_running_mean_match_numpy():
    from robotapp.simrun import CountMedian, RunningMean
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 10, 11, 1000):
        xs = rng.integers(0, 600, n)
        cm = CountMedian()
        for x in xs:
            cm.add(x)
        assert cm.median() == float(np.median(xs)), n
    assert CountMedian().median() is None and RunningMean().mean() is None
    ys = rng.exponential(0.02, 50_000)
    rm = RunningMean()
    for y in ys:
        rm.add(float(y))
    assert rm.n == len(ys) and rm.mean() == pytest.approx(float(np.mean(ys)), rel=1e-12)


def test_append_counter_counts_what_a_bounded_queue_drops():
    import collections
    from robotapp.simrun import AppendCounter
    q = collections.deque([{"k": 0}], maxlen=5)
    c = AppendCounter(q)
    for tick in range(1, 8):                      # 1, 2, 3, ... events per tick
        for i in range(tick % 4):
            q.append({"k": (tick, i)})
        c.update()
    c.update()                                    # nothing new: nothing counted twice
    appended = sum(t % 4 for t in range(1, 8))
    assert c.total == 1 + appended and c.dropped == 1 + appended - 5
    equal = collections.deque(maxlen=3)
    c2 = AppendCounter(equal)
    for _ in range(4):
        equal.append({"kind": "say"})             # equal but distinct entries: identity, not equality
        c2.update()
    assert c2.total == 4 and c2.dropped == 1
