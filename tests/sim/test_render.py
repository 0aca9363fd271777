"""The renderer against geometry whose answer is known: depth of a wall and of the floor,
flow of a translating and a rotating camera, photometric consistency, stereo, the ground camera."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hal.sim.geometry import build
from hal.sim.render import PERSON_ID0, CameraModel, FrameTruth, People, Renderer
from hal.sim.scenario import parse_scenario

W, H = 160, 120
FX = (W / 2) / math.tan(math.radians(31))


def make(pitch_deg=0.0, height=0.45, noise=0.0, lateral=0.0, mount_x=0.1, walls=None, distortion=(0, 0, 0, 0, 0)):
    sc = parse_scenario({"floor": {"texture": "carpet"},
                         "walls": walls if walls is not None else
                         [{"points": [[3.0, -6.0], [3.0, 6.0]], "texture": "brick", "height_m": 6.0}]}, "r.toml")
    cam = CameraModel(W, H, FX, FX, (W - 1) / 2, (H - 1) / 2, distortion, mount_x, 0.0, height, pitch_deg, noise,
                      lateral)
    return Renderer(build(sc), cam, ceiling_m=None, ceiling_texture="sky", person_texture="cloth")


def truth_of(r, pose, prev_pose, people=None, shift=None):
    gray, depth, obj = r.render(pose, people)
    return gray, FrameTruth(1, 0, pose, prev_pose, depth, obj, shift or {}, r)


def test_a_wall_at_a_known_distance_renders_that_depth():
    r = make()
    gray, depth, obj = r.render((0.0, 0.0, 0.0))
    wall = obj == 0
    assert wall[H // 2].all() and wall.sum() > H * W / 3
    # a fronto-parallel wall 3 m from the axle, camera 0.1 m ahead of it: Z = 2.9 everywhere on it
    np.testing.assert_allclose(depth[wall], 2.9, atol=2e-3)
    assert gray[wall].std() > 10          # textured, not flat


def test_floor_depth_matches_the_inverse_projection():
    pitch = 10.0
    r = make(pitch_deg=pitch, walls=[])
    _, depth, obj = r.render((0.0, 0.0, 0.0))
    th = math.radians(pitch)
    for row in (70, 90, 119):
        b = (row - (H - 1) / 2) / FX
        z_true = 0.45 / (b * math.cos(th) + math.sin(th))
        assert obj[row, W // 2] == -1
        assert depth[row, W // 2] == pytest.approx(z_true, rel=1e-4)


def test_truth_flow_of_a_forward_move_toward_a_wall():
    r = make()
    d = 0.2
    _, t = truth_of(r, (d, 0.0, 0.0), (0.0, 0.0, 0.0))
    flow = t.flow_px()
    D_prev = 2.9
    xs = np.arange(W)
    a = (xs - (W - 1) / 2) / FX
    row = H // 2
    # a point now at normalised a was at a * (D - d) / D before: u = fx * a * d / D
    np.testing.assert_allclose(flow[row, :, 0], FX * a * d / D_prev, atol=1e-3)
    b = (row - (H - 1) / 2) / FX
    np.testing.assert_allclose(flow[row, :, 1], FX * b * d / D_prev, atol=1e-3)


def test_truth_flow_of_a_pure_rotation_is_depth_independent():
    r = make(mount_x=0.0)      # on the turning axis: the camera only rotates
    dyaw = math.radians(2.0)
    _, t = truth_of(r, (0.0, 0.0, dyaw), (0.0, 0.0, 0.0))
    flow = t.flow_px()
    # turning left moves the scene right: the centre pixel's point was fx * tan(dyaw) to the left
    cx = (W - 1) / 2
    x = int(cx)
    expected = x - (cx + FX * math.tan(math.atan((x - cx) / FX) - dyaw))
    assert flow[H // 2, x, 0] == pytest.approx(expected, abs=1e-3)
    assert flow[H - 1, x, 0] == pytest.approx(flow[H // 2, x, 0], abs=0.05)   # floor and wall alike


def test_warping_the_previous_frame_by_the_truth_flow_reproduces_this_frame():
    import cv2
    r = make(pitch_deg=10.0)
    prev_pose, pose = (0.0, 0.0, 0.0), (0.05, 0.01, math.radians(1.5))
    prev, _, _ = r.render(prev_pose)
    cur, t = truth_of(r, pose, prev_pose)
    flow = t.flow_px()
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    warped = cv2.remap(prev, xs - flow[..., 0], ys - flow[..., 1], cv2.INTER_LINEAR)
    inner = (slice(8, -8), slice(8, -8))
    err_flow = np.abs(warped[inner].astype(float) - cur[inner]).mean()
    err_none = np.abs(prev[inner].astype(float) - cur[inner]).mean()
    assert err_flow < 0.35 * err_none, (err_flow, err_none)


def test_a_person_is_labelled_moving_and_its_motion_is_in_the_flow():
    r = make()
    people = People(np.array([[2.0, 0.0]]), np.array([0.25]), np.array([1.8]), np.array([PERSON_ID0]), np.array([1.0]))
    _, t = truth_of(r, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), people, {PERSON_ID0: (0.0, 0.1)})
    assert t.object_id[H // 2, W // 2] == PERSON_ID0
    assert t.depth_m[H // 2, W // 2] == pytest.approx(2.0 - 0.25 - 0.1, abs=2e-3)
    flow = t.flow_px()
    # the robot stands still: only the person moves (0.1 m to the left = image left)
    assert flow[H // 2, W // 2, 0] < -3.0
    assert abs(flow[H // 2, 5, 0]) < 1e-3 and t.moving_mask().sum() > 50


def test_stereo_right_eye_sees_the_wall_shifted_by_the_disparity():
    baseline = 0.1
    left = make(pitch_deg=0.0)
    right = make(pitch_deg=0.0, lateral=-baseline)
    gl, dl, _ = left.render((0.0, 0.0, 0.0))
    gr, dr, _ = right.render((0.0, 0.0, 0.0))
    np.testing.assert_allclose(dl[H // 2], dr[H // 2], atol=2e-3)
    disp = FX * baseline / 2.9
    shift = int(round(disp))
    rows = slice(10, H // 2)
    err_shifted = np.abs(gl[rows, shift + 10:W - 10].astype(float) - gr[rows, 10:W - 10 - shift]).mean()
    err_same = np.abs(gl[rows, 10:W - 10].astype(float) - gr[rows, 10:W - 10]).mean()
    assert err_shifted < 0.5 * err_same


def test_the_ground_camera_sees_the_floor_at_its_height():
    r = make(pitch_deg=90.0, height=0.25, walls=[])
    d = 0.01
    _, t = truth_of(r, (d, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert (t.object_id == -1).all()
    np.testing.assert_allclose(t.depth_m, 0.25, rtol=1e-4)
    flow = t.flow_px()
    # looking straight down with image-up forward: moving forward sweeps the ground downwards
    np.testing.assert_allclose(flow[..., 1], FX * d / 0.25, rtol=1e-3)
    np.testing.assert_allclose(flow[..., 0], 0.0, atol=1e-3)


def test_lens_distortion_keeps_truth_consistent():
    dist = (-0.2, 0.05, 0.0, 0.0, 0.0)
    r = make(distortion=dist)
    _, depth, obj = r.render((0.0, 0.0, 0.0))
    np.testing.assert_allclose(depth[obj == 0], 2.9, atol=3e-3)   # depth does not depend on the lens
    _, t = truth_of(r, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(t.flow_px()[obj == 0], 0.0, atol=2e-3)   # a still camera: no flow
