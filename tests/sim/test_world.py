"""The world on the sim board: kinematics, collisions, the user on the cane, faults, determinism.
The drive is commanded directly (no robot), so the answers are known."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hal.errors import DeviceDisconnected
from robotapp.config import load_board
from tests.sim.conftest import MS, WALL_AHEAD


def run_for(hal, seconds: float, step_ms: int = 10, each=None) -> None:
    for _ in range(int(seconds * 1000 / step_ms)):
        hal.clock.advance_ns(step_ms * MS)
        if each:
            each()


def test_a_collision_course_without_avoidance_counts_one_collision(sim_hal, scenario_file):
    hal, world, cfg = sim_hal(scenario_file(WALL_AHEAD))
    hal.drive.set_velocity(0.6, 0.0)
    run_for(hal, 8.0)
    robot_hits = [c for c in world.collisions if c["who"] == "robot"]
    assert len(robot_hits) == 1 and robot_hits[0]["what"] == "wall:0"
    front = world.x + cfg.settings("drive").footprint_length_m / 2
    assert front == pytest.approx(3.0, abs=0.01)        # stopped at the wall, not through it
    assert world.min_clearance_m == 0.0
    # the wheels stall against the wall: the encoders stop counting
    e1 = hal.drive.read_encoders()
    run_for(hal, 0.5)
    assert hal.drive.read_encoders().left_rad == pytest.approx(e1.left_rad, abs=1e-9)


def test_straight_and_turning_kinematics_with_quantised_encoders(sim_hal, scenario_file):
    hal, world, cfg = sim_hal(scenario_file({**WALL_AHEAD, "walls": []}))
    r = cfg.settings("drive").wheel_radius_m
    hal.drive.set_velocity(0.5, 0.0)
    run_for(hal, 2.0)
    # motor lag and the acceleration limit cost a little of the 1.0 m an ideal drive would do
    assert 0.9 < world.x < 1.0 and abs(world.y) < 1e-9
    e = hal.drive.read_encoders()
    q = 2 * math.pi / 4096
    assert e.left_rad == pytest.approx(world.x / r, abs=2 * q)
    assert (e.left_rad / q) == pytest.approx(round(e.left_rad / q), abs=1e-6)
    assert e.left_rps == pytest.approx(0.5 / r, rel=0.02)
    hal.drive.set_velocity(0.0, 1.0)
    run_for(hal, 1.0)
    g = hal.gyro.read()
    assert g.yaw_rate_rps == pytest.approx(1.0, abs=0.03)     # bias and noise are small
    assert g.accel_mps2[2] == pytest.approx(9.81, abs=0.3)


def _cane_fraction(hal, seconds):
    ups = lows = n = 0

    def sample():
        nonlocal ups, lows, n
        c = hal.cane.read()
        ups += c.upper
        lows += c.lower
        n += 1
    run_for(hal, seconds, each=sample)
    return ups / n, lows / n


def test_the_cane_switches_follow_the_speed_difference(sim_hal, scenario_file):
    slow_user = {**WALL_AHEAD, "walls": [], "user": {"speed_schedule": [[0, 0.5]]}}
    hal, world, _ = sim_hal(scenario_file(slow_user, "slow"))
    hal.drive.set_velocity(1.0, 0.0)
    up, low = _cane_fraction(hal, 4.0)
    assert up > 0.6 and low == 0.0           # the robot outpaces the user: the handle is pulled out
    assert world.v_user == pytest.approx(1.0, abs=0.05)     # ... and the user is pulled along
    fast_user = {**WALL_AHEAD, "walls": [], "user": {"speed_schedule": [[0, 1.3]]}}
    hal, world, _ = sim_hal(scenario_file(fast_user, "fast"))
    hal.drive.set_velocity(0.5, 0.0)
    up, low = _cane_fraction(hal, 4.0)
    assert low > 0.6 and up == 0.0           # the user pushes the handle in
    hal.drive.stop()
    run_for(hal, 3.0)
    c = hal.cane.read()
    assert not c.upper and not c.lower        # standing still, the handle settles in the middle
    # the user walks the robot's path, cane length plus extension behind its handle mount
    gap = math.hypot(world.user_xy[0] - world.x, world.user_xy[1] - world.y)
    assert 0.2 + 0.9 < gap < 0.25 + 0.9 + 0.12 + 0.05


def test_looking_left_and_right_on_the_spot_does_not_walk_the_user_back(sim_hal, scenario_file):
    """crossing, 21.5 s: the robot stood and turned on the spot to look, left and right, for
    15 s; the handle's sideways swing was counted as steps back, and the user walked
    backwards into the wall 2 m behind. Turning on the spot, the user stays where they are."""
    hal, world, _ = sim_hal(scenario_file({**WALL_AHEAD, "walls": []}))
    start = world.user_xy
    for k in range(20):
        hal.drive.set_velocity(0.0, 0.8 if k % 2 else -0.8)
        run_for(hal, 0.8)
    hal.drive.stop()
    run_for(hal, 1.0)
    assert math.dist(world.user_xy, start) < 0.1


def test_asked_to_pull_the_robot_back_the_user_holds_the_handle_out_until_it_follows(sim_hal, scenario_file):
    hal, world, _ = sim_hal(scenario_file({**WALL_AHEAD, "walls": []}))
    run_for(hal, 1.0)
    assert not hal.cane.read().upper
    hal.speech_out.say("boxed in. please pull me back a step")
    run_for(hal, 1.5)
    assert hal.cane.read().upper                        # pulled: the handle at the end of its travel
    assert [e for e in world.events if e["kind"] == "user-pull"]
    # the robot follows slowly; the user steps back with it, pull_m in all, then stops pulling
    start = world.user_xy
    hal.drive.set_velocity(-0.1, 0.0)
    ups = []
    run_for(hal, 4.0, each=lambda: ups.append(hal.cane.read().upper))
    hal.drive.stop()
    assert ups[0] and not ups[-1]
    assert 0.25 <= math.dist(world.user_xy, start) <= 0.45
    run_for(hal, 2.0)
    assert not hal.cane.read().upper


def test_a_user_told_nothing_never_pulls(sim_hal, scenario_file):
    hal, world, _ = sim_hal(scenario_file({**WALL_AHEAD, "walls": []}))
    hal.speech_out.say("obstacle ahead")
    ups = []
    run_for(hal, 3.0, each=lambda: ups.append(hal.cane.read().upper))
    assert not any(ups) and not [e for e in world.events if e["kind"] == "user-pull"]


def test_scripted_grip_release_and_speech(sim_hal, scenario_file):
    data = {**WALL_AHEAD, "grip_releases": [{"at_s": 1.0, "duration_s": 1.0}],
            "speech": [{"at_s": 0.5, "text": "Go"}]}
    hal, world, _ = sim_hal(scenario_file(data))
    run_for(hal, 1.2)
    assert not hal.cane.read().grip
    assert hal.speech_in.poll() == []      # "go" ends at 1.15 s, recognised 0.25 s later
    run_for(hal, 0.3)
    utts = hal.speech_in.poll()
    assert [u.text for u in utts] == ["go"] and utts[0].t_ns == world.t0_ns + 1_150_000_000
    run_for(hal, 0.6)
    assert hal.cane.read().grip and hal.speech_in.poll() == []


def test_faults_reach_the_devices(sim_hal, scenario_file):
    faults = [{"kind": k, "at_s": 1.0, "duration_s": 1.0} for k in
              ("camera-freeze", "encoder-stuck", "gyro-stuck", "battery-low", "gyro-disconnect")]
    hal, world, _ = sim_hal(scenario_file({**WALL_AHEAD, "faults": faults}))
    hal.drive.set_velocity(0.3, 0.5)
    run_for(hal, 0.9)
    before = hal.camera.latest()
    run_for(hal, 0.3)
    frozen = hal.camera.latest()
    assert frozen.seq > before.seq and np.array_equal(frozen.gray, before.gray)
    e0 = hal.drive.read_encoders()
    run_for(hal, 0.2)
    e1 = hal.drive.read_encoders()
    assert e1.seq > e0.seq and e1.left_rad == e0.left_rad and e1.left_rps == 0.0
    assert hal.battery.read().fraction == pytest.approx(0.05)
    with pytest.raises(DeviceDisconnected):
        hal.gyro.read()
    run_for(hal, 1.0)
    after = hal.camera.latest()
    assert not np.array_equal(after.gray, frozen.gray)
    assert hal.battery.read().fraction > 0.9 and hal.gyro.read() is not None
    assert [e["fault"] for e in world.events if e["kind"] == "fault-injected"] == [f["kind"] for f in faults]


def test_camera_disconnect_garbage_and_loop_stall(sim_hal, scenario_file):
    faults = [{"kind": "camera-disconnect", "at_s": 1.0, "duration_s": 0.5},
              {"kind": "camera-garbage", "at_s": 2.0, "duration_s": 0.5},
              {"kind": "loop-stall", "at_s": 3.0, "duration_s": 0.5}]
    hal, world, _ = sim_hal(scenario_file({**WALL_AHEAD, "faults": faults}))
    run_for(hal, 1.1)
    with pytest.raises(DeviceDisconnected):
        hal.camera.latest()
    run_for(hal, 1.0)
    assert hal.camera.latest().gray.max() == 0
    run_for(hal, 1.0)
    t0 = hal.clock.now_ns()
    hal.camera.latest()
    assert hal.clock.now_ns() - t0 == 60 * MS     # the read blocked: the tick overruns


def test_determinism_for_a_seed(sim_hal):
    def trace(seed):
        hal, world, _ = sim_hal("open-space-person", seed=seed)
        hal.drive.set_velocity(0.4, 0.1)
        frames = []
        for _ in range(12):
            run_for(hal, 0.5)
            frames.append(hal.camera.latest().gray.copy())
        return frames, (world.x, world.y, world.yaw), [e for e in world.events if e["kind"] == "person-appears"]
    f1, p1, e1 = trace(3)
    f2, p2, e2 = trace(3)
    f3, p3, e3 = trace(4)
    assert p1 == p2 and e1 == e2 and all(np.array_equal(a, b) for a, b in zip(f1, f2))
    assert e1 != e3 or not all(np.array_equal(a, b) for a, b in zip(f1, f3))


def _crosser(gives_way: bool, start_s: float = 0.0) -> dict:
    # walks across the robot's path 0.7 m ahead, from its right to its left, at 1 m/s
    return {**WALL_AHEAD, "walls": [], "people": [{"waypoints": [[0.7, -3.0], [0.7, 3.0]], "speed_mps": 1.0,
                                                   "start_s": start_s, "gives_way": gives_way}]}


def test_a_person_who_gives_way_stops_short_of_a_robot_standing_in_their_way(sim_hal, scenario_file):
    hal, world, cfg = sim_hal(scenario_file(_crosser(True)))
    hal.drive.set_velocity(0.5, 0.0)
    run_for(hal, 1.0)                      # the robot's front now stands in the person's line
    hal.drive.set_velocity(0.0, 0.0)
    run_for(hal, 8.0)
    assert not world.collisions
    (p,) = world.people
    pos = p.position(world.t_ns)
    assert pos[1] < 0                      # still on the robot's right: they wait
    gap = -pos[1] - p.radius_m - math.hypot(cfg.settings("drive").footprint_width_m, cfg.settings("drive").footprint_length_m) / 2
    assert 0.3 < gap < 0.45                # GIVE_WAY_AHEAD_M short of touching the robot's bounding circle
    assert [e["kind"] for e in world.events].count("person-gives-way") == 1
    # the robot backs off: the person walks on, and is where the path says, its clock stopped while waiting
    hal.drive.set_velocity(-0.5, 0.0)
    run_for(hal, 2.5)
    hal.drive.set_velocity(0.0, 0.0)
    t_wait = (p.waits[0][1] - p.waits[0][0]) / 1e9
    run_for(hal, 4.0)
    assert p.position(world.t_ns)[1] > 1.0 and not world.collisions
    t_walk = (world.t_ns - world.t0_ns) / 1e9 - t_wait
    assert p.position(world.t_ns)[1] == pytest.approx(min(-3.0 + t_walk, 3.0), abs=1e-6)


def test_a_person_who_gives_way_passes_a_standing_robot_with_room_or_waits(sim_hal, scenario_file):
    """A pedestrian passes what stands in their way with some room (GIVE_WAY_PASS_M), not
    brushing it: crossing, 17 s, one walked past the standing robot 0.1 m from its body."""
    d = load_board("boards/sim.toml").settings("drive")
    reach = 0.22 + math.hypot(d.footprint_width_m, d.footprint_length_m) / 2

    def walk_past(extra_m: float):
        # head-on along the robot's left, their centre reach + extra_m off its bounding circle's centre line
        data = {**WALL_AHEAD, "walls": [], "people": [{"waypoints": [[4.0, reach + extra_m], [-4.0, reach + extra_m]],
                                                       "speed_mps": 1.0, "gives_way": True}]}
        hal, world, _ = sim_hal(scenario_file(data, "past"))
        run_for(hal, 6.0)
        return world, [e for e in world.events if e["kind"] == "person-gives-way"]

    world, waits = walk_past(0.15)                     # would brush past 0.15 m from it: waits
    assert waits and not world.collisions
    assert world.people[0].position(world.t_ns)[0] > 0.5          # stood in front of the robot
    world, waits = walk_past(0.45)
    assert not waits and not world.collisions
    assert world.people[0].position(world.t_ns)[0] < -1.0         # walked on past it


def test_a_person_who_does_not_give_way_walks_into_the_standing_robot(sim_hal, scenario_file):
    hal, world, _ = sim_hal(scenario_file(_crosser(False)))
    hal.drive.set_velocity(0.5, 0.0)
    run_for(hal, 1.0)
    hal.drive.set_velocity(0.0, 0.0)
    run_for(hal, 8.0)
    assert [c["what"] for c in world.collisions] == ["person:0"]


def test_a_robot_driving_into_the_side_of_a_person_who_gives_way_still_hits_them(sim_hal, scenario_file):
    # the person walks along the robot's heading, 1 m ahead of it and slower: the robot catches
    # them up from behind, where a person who gives way does not look
    data = {**WALL_AHEAD, "walls": [], "people": [{"waypoints": [[1.0, 0.0], [6.0, 0.0]], "speed_mps": 0.2,
                                                   "gives_way": True}]}
    hal, world, _ = sim_hal(scenario_file(data))
    hal.drive.set_velocity(0.8, 0.0)
    run_for(hal, 3.0)
    assert [c["what"] for c in world.collisions if c["who"] == "robot"] == ["person:0"]
