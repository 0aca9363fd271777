"""The looming test (robotapp/perception/looming.py) on ray-cast worlds whose answer is known:
someone walking head-on is tracked from far with their speed toward the robot; a static thing
standing where they walk is not."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from robotapp.perception.looming import ID_BASE, LoomingFlow, LoomingParams, looming_groups
from robotapp.perception.moving import MovingParams
from robotapp.perception.moving_synth import Cylinder, World, render, robot_frame
from robotapp.perception.params import PerceptionConfig
from tests.perception.test_moving import CAM, _head_on

PC = PerceptionConfig()


def _approach(person, v_mps, stop_m=3.0, perception=PC):
    """The people stage with the looming test on a camera driving at v_mps toward `person`:
    per run, the person's true range, the looming tracks within 1 m of its true centre and
    those elsewhere."""
    return _head_on(person, v_mps, MovingParams(), stop_m, perception, near_m=1.0, keep=lambda t: t.id >= ID_BASE)


def test_a_head_on_walker_is_tracked_from_six_metres_with_its_speed_toward_the_robot():
    """1.3 m/s straight at a camera driving at 0.9 m/s, from 10 m: a perfect track from 6 m is
    what stepping aside needs in `sidewalk`; the people detector alone first sees it at ~4.5 m."""
    person = Cylinder(10.0, 0.3, vx_mps=-1.3, seed=7)
    runs = _approach(person, 0.9)
    first = next((r for r, near, _ in runs if near), None)
    assert first is not None and first >= 6.0, first
    settled = [t for r, near, _ in runs if r < first - 1.0 for t in near]
    assert settled and all(-2.0 < t.velocity_mps[0] < -0.7 for t in settled), [t.velocity_mps for t in settled]
    assert sum(len(other) for _, _, other in runs) == 0


@pytest.mark.parametrize("y_m", [0.0, 0.6])
def test_a_static_cylinder_where_a_walker_would_be_is_not_tracked(y_m):
    runs = _approach(Cylinder(8.0, y_m, seed=7), 0.9)
    assert not any(near or other for _, near, other in runs), y_m


def test_without_the_looming_test_the_walker_is_not_tracked_from_far():
    off = PerceptionConfig(looming=LoomingParams(enabled=False))
    runs = _approach(Cylinder(10.0, 0.3, vx_mps=-1.3, seed=7), 0.9, stop_m=6.0, perception=off)
    assert not any(near or other for _, near, other in runs)


def _pair(person, v_mps, t0_s, baseline_s=0.4):
    world = World(cylinders=[person], backdrop_radius_m=14.0)
    rng = np.random.default_rng(1)
    p0 = (v_mps * t0_s, 0.0, 0.0)
    p1 = (v_mps * (t0_s + baseline_s), 0.0, 0.0)
    return (render(world, CAM, t0_s, p0, rng=rng)[0], render(world, CAM, t0_s + baseline_s, p1, rng=rng)[0],
            robot_frame(p1, person.xy_at(t0_s + baseline_s)))


def test_one_run_places_the_walker_at_its_feet_and_finds_its_closing_speed():
    """The group's range lies between the floor's seen under it and the floor's at its lowest
    point (where it stands); its closing speed is the middle of those over its time to contact."""
    from robotapp.perception.camera import CameraModel
    cam = CameraModel.from_settings(CAM.settings())
    flow = LoomingFlow(cam, PC, LoomingParams())
    base, gray, truth = _pair(Cylinder(9.0, 0.0, vx_mps=-1.3, seed=7), 0.9, 1.0)
    groups = flow.run(base, gray, 0, int(0.4e9), (0.9 * 0.4, 0.0, 0.0))
    assert len(groups) == 1, groups
    g = groups[0]
    true_range = math.hypot(truth[0] - CAM.mount_x_m, truth[1]) - 0.25       # to its near surface
    assert g.range_min_m <= g.range_m <= g.range_max_m
    assert 0.85 * g.range_min_m <= true_range <= 1.15 * g.range_max_m, (true_range, g)
    assert g.closing_mps == pytest.approx(0.9 + 1.3, rel=0.25)
    assert abs(g.bearing_rad) < math.radians(3)


def test_a_static_scene_gives_no_groups():
    from robotapp.perception.camera import CameraModel
    cam = CameraModel.from_settings(CAM.settings())
    flow = LoomingFlow(cam, PC, LoomingParams())
    base, gray, _ = _pair(Cylinder(7.0, 0.2, seed=7), 0.9, 1.0)
    assert flow.run(base, gray, 0, int(0.4e9), (0.9 * 0.4, 0.0, 0.0)) == []


def test_the_test_needs_floor_below_and_a_looming_thing():
    """No depth result: nothing (and no crash on empty input)."""
    from robotapp.perception.camera import CameraModel
    from robotapp.perception.depth import DepthResult, FoeEstimate
    cam = CameraModel.from_settings(CAM.settings())
    z = np.zeros(0)
    res = DepthResult(0, z, z, z, z, z.astype(bool), z, z, z, z.astype(bool), z.astype(bool), z.astype(bool), z,
                      np.zeros((0, 2)), FoeEstimate(0.0, 0.0, "none", 0.0, 0.0, 0), 0.9, z, z)
    assert looming_groups(res, cam, 0.36, LoomingParams()) == []


def test_its_depth_stage_fits_the_rotation_on_fewer_vectors_than_the_frame_stage():
    """Over its 0.4 s baseline the gyro's rotation error is four times a 3-frame span's, and
    its region ahead holds fewer than 100 features one run in three (doorway): with the frame
    stage's rot_min_vectors at 100, its depth stage fits the residual rotation from
    LoomingParams.rot_min_vectors on."""
    from tests.perception.synth import camera, flow_of
    from tests.perception.test_depth import scene
    cam = camera()
    f, _, _, _ = flow_of(cam, scene(), 0.1, 0.0, 0.0105, dt_s=0.1, noise_px=0.05)
    _, _, R_wrong, T_wrong = flow_of(cam, scene(), 0.1, 0.0, 0.0, dt_s=0.1)
    idx = np.sort(np.random.default_rng(4).permutation(f.size)[:60])
    sub = f.subset(idx)
    pc = dataclasses.replace(PC, rot_min_vectors=100)
    assert LoomingParams().rot_min_vectors <= sub.size < pc.rot_min_vectors
    stage = LoomingFlow(cam, pc, LoomingParams()).depth
    stage.run(sub, R_wrong, T_wrong, True)
    assert abs(math.degrees(stage.rotation_fix_rad[0]) - 0.6) < 0.1
