"""Issue 6's ground-speed acceptance from `robotapp sim` reports, and the scenario features it
needs: the test carriage ([rig]) that sets the robot's speed, and a slip of a given size.

The whole-scenario runs are minutes of CPU (marked slow); the rig and slip checks step the
world alone and are quick."""
from __future__ import annotations

from pathlib import Path

import pytest

from hal.sim.scenario import load_scenario, parse_scenario
from hal.sim.world import World
from robotapp.simrun import SimOptions, SimRun

BOARD = Path(__file__).resolve().parents[2] / "boards" / "sim.toml"


def _world(data: dict) -> World:
    w = World(parse_scenario(data, "rig.toml"), 0, 1_000_000_000)
    return w


def _run_to(w: World, t_s: float) -> None:
    w.advance_to(w.t0_ns + int(t_s * 1e9))


def test_the_rig_sets_the_speed_and_the_wheels_roll_with_the_ground():
    w = _world({"robot": {"start": [0.0, 0.0]},
                "rig": {"speed_schedule": [[0, 0.0], [1, 0.02], [3, 0.02], [3.5, 0.3]]}})
    w.command_wheels(10.0, -10.0)            # ignored on the carriage
    _run_to(w, 2.0)
    assert w.v == pytest.approx(0.02, abs=1e-9) and w.om == 0.0
    r = w.drive.wheel_radius_m
    assert w.wl == pytest.approx(0.02 / r) and w.wr == pytest.approx(0.02 / r)
    # travelled: the ramp's mean speed for 1 s, then 1 s at 0.02
    assert w.x == pytest.approx(0.01 + 0.02, abs=1e-5)
    _run_to(w, 3.25)
    assert w.v == pytest.approx(0.02 + 0.28 * 0.5, abs=1e-9)


def test_a_slip_of_a_given_size_turns_the_wheels_faster_than_the_ground():
    w = _world({"robot": {"start": [0.0, 0.0]}, "rig": {"speed_schedule": [[0, 0.5]]},
                "faults": [{"kind": "slip", "at_s": 1.0, "duration_s": 1.0, "slip_fraction": 0.2}]})
    r = w.drive.wheel_radius_m
    _run_to(w, 0.5)
    assert r * w.wl == pytest.approx(0.5)
    _run_to(w, 1.5)
    assert w.v == pytest.approx(0.5) and r * w.wl == pytest.approx(0.5 / 0.8)
    _run_to(w, 2.5)
    assert r * w.wl == pytest.approx(0.5)


def test_the_default_slip_is_half_the_wheel_speed():
    assert parse_scenario({"faults": [{"kind": "slip", "at_s": 1}]}).faults[0].slip_fraction == 0.5


@pytest.mark.parametrize("bad", [{"speed_schedule": [[2, 0.1], [1, 0.2]]}, {"speed_schedule": [[0, 4.0]]},
                                 {"speed_schedule": [[0, -0.1]]}])
def test_a_bad_rig_schedule_is_an_error_naming_the_key(bad):
    from hal.errors import ConfigError
    with pytest.raises(ConfigError) as err:
        parse_scenario({"rig": bad}, "bad.toml")
    assert err.value.key.startswith("rig")


def test_terrain_drives_seed_003s_grid():
    sc = load_scenario("terrain")
    speeds = {round(v, 4) for _, v in sc.rig.speed_schedule}
    assert {0.0025, 0.05} <= speeds and len([v for v in speeds if 0.002 < v <= 0.05]) == 12


def _forward_board(tmp_path) -> str:
    """boards/sim.toml without its [ground_camera]: ground speed from the forward camera."""
    out, skip = [], False
    for line in BOARD.read_text().splitlines():
        if line.startswith("["):
            skip = line.strip() == "[ground_camera]"
        if not skip:
            out.append(line)
    path = tmp_path / "sim-forward.toml"
    path.write_text("\n".join(out) + "\n")
    return str(path)


@pytest.mark.slow
def test_terrain_ground_camera_on_seed_003s_grid(tmp_path):
    r = SimRun(SimOptions(scenario="terrain", out_dir=str(tmp_path), progress=False, speech="text")).run()
    gs = r["ground_speed"]
    assert gs["samples"] > 2500
    assert gs["mean_abs_rel_error"] <= 0.005


@pytest.mark.slow
def test_terrain_forward_camera_and_a_20_percent_slip(tmp_path):
    r = SimRun(SimOptions(scenario="terrain-forward", board=_forward_board(tmp_path), out_dir=str(tmp_path),
                          progress=False, speech="text")).run()
    gs = r["ground_speed"]
    assert gs["samples"] > 500
    assert gs["mean_abs_rel_error"] <= 0.01
    slip = [f for f in r["faults"] if f["kind"] == "slip"]
    assert len(slip) == 1 and slip[0]["detected_s"] is not None
    assert slip[0]["detected_s"] - slip[0]["injected_s"] <= 0.5
