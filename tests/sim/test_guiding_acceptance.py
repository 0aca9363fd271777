"""Issue 5's acceptance, end to end: the whole app on the sim board in the shipped scenarios,
scored by robotapp.simrun against the world's truth (the robot itself never reads it).

Short runs that show the behaviour (a few tens of simulated seconds each, one run per
scenario shared by the tests that read it); the full-length runs are marked slow. The
scripted phrases reach the robot as text (speech="text"), so that guidance is measured from
the script's own times; the recogniser's path is tests/sim/test_speech_sim.py. Timings
(tick_ms_*) are benchmarks and are not asserted here: see `robotapp sim --realtime`."""
from __future__ import annotations

import pytest

from robotapp.simrun import SimOptions, SimRun

# Whole scenarios, minutes of CPU: the acceptance suite (`scripts/test --quick` leaves it out).
pytestmark = pytest.mark.slow

STATIC = {"doorway": 12, "two-obstacles": 18, "corridor": 20, "curve-corridor": 10, "sidewalk": 8, "terrain": 6}
PEOPLE = {"open-space-person": 10, "crossing": 10}

_runs: dict = {}


def report(scenario: str, duration_s: float, tmp_path_factory) -> dict:
    key = (scenario, duration_s)
    if key not in _runs:
        out = tmp_path_factory.mktemp(scenario)
        _runs[key] = SimRun(SimOptions(scenario=scenario, duration_s=duration_s, out_dir=str(out), progress=False,
                                       speech="text")).run()
    return _runs[key]


def guiding_time_s(r: dict) -> float:
    """From the first 'go' to the end, less the time the user let go of the handle."""
    go = min((e["t_s"] for e in r["events"] if e.get("kind") == "command" and e.get("name") == "go"), default=0.0)
    return r["sim_time_s"] - go - r["user"]["grip_released_s"]


@pytest.mark.parametrize("scenario", sorted(STATIC))
def test_no_collision_in_the_static_scenarios(scenario, tmp_path_factory):
    r = report(scenario, STATIC[scenario], tmp_path_factory)
    o = r["outcome"]
    assert o["collisions"] == 0, o["collision_list"]
    assert r["loop"]["ticks"] > 0 and r["perception"]["flow_points_median"]


@pytest.mark.parametrize("scenario", ["two-obstacles", "corridor", "doorway"])
def test_flow_depth_is_within_ten_percent(scenario, tmp_path_factory):
    r = report(scenario, STATIC[scenario], tmp_path_factory)
    p = r["perception"]
    assert p["depth_samples"] and p["depth_samples"] > 1000
    assert p["depth_rel_error_median"] <= 0.10


def test_robot_keeps_moving_and_passes_the_two_obstacles(tmp_path_factory):
    r = report("two-obstacles", STATIC["two-obstacles"], tmp_path_factory)
    o = r["outcome"]
    assert o["success"] is True
    # it kept walking around them: no stop for want of a way before it got there
    assert not any(e.get("kind") == "say" and "no safe way" in e.get("text", "") and e["t_s"] < o["success_s"]
                   for e in r["events"])


def test_corridor_at_the_users_pace(tmp_path_factory):
    r = report("corridor", STATIC["corridor"], tmp_path_factory)
    guiding = guiding_time_s(r)
    assert guiding > 12
    assert r["outcome"]["distance_m"] / guiding >= 0.8
    u = r["user"]
    assert (u["cane_upper_s"] + u["cane_lower_s"]) / guiding < 0.10


def test_doorway_moves_on(tmp_path_factory):
    r = report("doorway", STATIC["doorway"], tmp_path_factory)
    assert r["outcome"]["distance_m"] >= 2.5


@pytest.mark.parametrize("scenario", sorted(PEOPLE))
def test_people_are_given_room(scenario, tmp_path_factory):
    r = report(scenario, PEOPLE[scenario], tmp_path_factory)
    o = r["outcome"]
    assert o["collisions"] == 0, o["collision_list"]
    assert o["min_clearance_m"] >= 0.3


@pytest.mark.slow
def test_doorway_reaches_the_room(tmp_path_factory):
    r = report("doorway", 40, tmp_path_factory)
    assert r["outcome"]["collisions"] == 0
    assert r["outcome"]["success"] is True


@pytest.mark.slow
def test_full_corridor_with_the_grip_release(tmp_path_factory):
    # the whole corridor, the handle let go at 30 s and "go" again at 34 s: the robot reaches
    # the far end without touching anything (the pace is checked on the short run: after the
    # end region it rightly stands before the end wall)
    r = report("corridor", 60, tmp_path_factory)
    o = r["outcome"]
    assert o["collisions"] == 0 and o["success"] is True
    assert r["user"]["grip_released_s"] > 2.0
    assert r["perception"]["depth_rel_error_median"] <= 0.10
