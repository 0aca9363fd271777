"""`robotapp bench seeds`: every (scenario, seed) as its own sim run, and the scorecard over them."""
from __future__ import annotations

import json

from robotapp import bench_seeds
from tests.sim.conftest import WALL_AHEAD


def test_each_seed_is_its_own_sim_run_and_the_table_reads_its_report(tmp_path, scenario_file, capsys):
    scen = scenario_file({**WALL_AHEAD, "duration_s": 1.5})
    out = tmp_path / "json"
    assert bench_seeds.main([scen, "--seeds", "3,4", "--jobs", "2", "--out", str(tmp_path / "runs"),
                             "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert [(r["seed"], r["collisions"], r["success"]) for r in data["rows"]] == [(3, [], False), (4, [], False)]
    frames = bad = 0.0
    for seed in (3, 4):
        report = json.loads((tmp_path / "runs" / f"test-{seed}" / "report.json").read_text())
        assert report["seed"] == seed and report["sim_time_s"] < 2.0
        frames += report["perception"]["depth_frames"]
        bad += report["perception"]["depth_frames"] * (report["perception"]["depth_bad_frame_share"] or 0.0)
    assert data["summary"].pop("depth_bad_frame_share") == (bad / frames if frames else None)
    assert data["summary"] == {"runs": 2, "errors": 0, "with_collision": 0.0, "robot_collision": 0.0,
                               "robot_moving_collision": 0.0, "user_collision": 0.0, "en_route_collision": 0.0,
                               "success": 0.0,
                               "success_s_median": None}
    assert "2 runs" in capsys.readouterr().out


def test_a_run_that_cannot_start_is_an_error_row_and_a_failed_bench(tmp_path, scenario_file, capsys):
    scen = scenario_file({**WALL_AHEAD, "duration_s": 1.0})
    bad_board = tmp_path / "bad.toml"
    bad_board.write_text("[camera\n")
    assert bench_seeds.main([scen, "--seeds", "0", "--board", str(bad_board)]) == 1
    out = capsys.readouterr().out
    assert "error:" in out and "1 failed to run" in out


def test_the_summary_counts_runs_not_collisions():
    rows = [{"scenario": "a", "seed": 0, "collisions": [{"t_s": 1.0, "who": "robot", "what": "wall", "standing": False},
                                                        {"t_s": 2.0, "who": "robot", "what": "wall", "standing": False}],
             "success": True, "success_s": 10.0, "depth_frames": 100, "depth_bad_frame_share": 0.1},
            {"scenario": "a", "seed": 1, "collisions": [{"t_s": 3.0, "who": "user", "what": "box", "standing": True}],
             "success": True, "success_s": 20.0, "depth_frames": 300, "depth_bad_frame_share": 0.0},
            {"scenario": "a", "seed": 2, "collisions": [], "success": False, "success_s": None},
            {"scenario": "a", "seed": 3, "collisions": [{"t_s": 40.0, "who": "robot", "what": "person:1", "standing": True}],
             "success": True, "success_s": 30.0},
            {"scenario": "a", "seed": 4, "error": "boom"},
            {"scenario": "a", "seed": 5, "collisions": [{"t_s": 4.0, "who": "user", "what": "wall", "standing": False}],
             "success": False, "success_s": None}]
    s = bench_seeds.summary(rows)
    # before reaching success: seeds 0 (1 s < 10 s), 1 (3 s < 20 s) and 5 (never reached); not 3 (40 s > 30 s)
    assert s == {"runs": 6, "errors": 1, "with_collision": 0.8, "robot_collision": 0.4, "robot_moving_collision": 0.2,
                 "user_collision": 0.4, "en_route_collision": 0.6, "success": 0.6, "success_s_median": 20.0,
                 "depth_bad_frame_share": 10 / 400}        # over the frames of every run, not a mean of runs


def test_a_collision_is_standing_only_when_the_robot_neither_drove_nor_turned():
    assert bench_seeds.standing({"robot_v_mps": 0.0, "robot_omega_rps": 0.01})
    assert not bench_seeds.standing({"robot_v_mps": 0.2, "robot_omega_rps": 0.0})
    assert not bench_seeds.standing({"robot_v_mps": -0.1, "robot_omega_rps": 0.0})     # backing into it
    assert not bench_seeds.standing({"robot_v_mps": 0.0, "robot_omega_rps": 0.8})      # swinging into it
    assert not bench_seeds.standing({})        # a report from before the motion was recorded
