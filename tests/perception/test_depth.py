import dataclasses
import math

import numpy as np

from hal.interfaces import EncoderSample, Frame, GyroSample
from hal.settings import CameraSettings, DriveSettings
from robotapp.perception.depth import DepthStage, estimate_foe
from robotapp.perception.params import PerceptionConfig
from robotapp.perception.pipeline import Perception
from robotapp.perception.synthetic import wall_sequence

from tests.perception.synth import camera, floor_points, flow_of, wall_points

PC = PerceptionConfig()


def scene():
    return np.concatenate([wall_points(3.0, (-1.5, 1.5), (0.1, 1.5), 300), floor_points((0.8, 4), (-1.5, 1.5), 200)])


def rel_err(r, Z):
    v = r.valid
    return float(np.median(np.abs(r.depth_m[v] - Z[v]) / Z[v]))


def test_pure_rotation_gives_no_depth_and_no_residual_flow():
    cam = camera(mount_x_m=0.0)            # camera on the turning axis: rotation only
    f, Z, R, T = flow_of(cam, scene(), 0.0, 0.0, 0.06)
    assert np.hypot(f.x1 - f.x0, f.y1 - f.y0).max() > 5       # the raw flow is large
    r = DepthStage(cam, PC).run(f, R, T, True)
    assert np.abs(r.du_px).max() < 1e-6 and np.abs(r.dv_px).max() < 1e-6
    assert not r.valid.any() and not r.obstacle.any()


def test_plane_at_known_distance_gives_that_depth():
    cam = camera()
    f, Z, R, T = flow_of(cam, scene(), 0.1, 0.0, 0.0, dt_s=0.1, noise_px=0.1)
    r = DepthStage(cam, PC).run(f, R, T, True)
    assert r.valid.sum() > 300
    assert rel_err(r, Z) < 0.04
    wall = r.obstacle
    assert np.median(r.xy_robot_m[wall, 0]) == np.clip(np.median(r.xy_robot_m[wall, 0]), 2.85, 2.95)
    assert abs(np.median(r.ttc_s[wall]) - 0.1 * (2.9 - cam.mount_m[0]) / 0.1) < 0.15


def test_rotation_removal_is_what_makes_depth_right_while_turning():
    cam = camera()
    f, Z, R, T = flow_of(cam, scene(), 0.1, 0.0, 0.04, dt_s=0.1, noise_px=0.1)
    good = DepthStage(cam, PC).run(f, R, T, True)
    bad = DepthStage(cam, PC).run(f, np.eye(3), T, True)
    assert rel_err(good, Z) < 0.04
    assert bad.valid.sum() < 0.5 * good.valid.sum() or rel_err(bad, Z) > 0.2


def test_floor_points_are_floor_and_the_wall_is_an_obstacle():
    cam = camera()
    pts = np.concatenate([floor_points((0.8, 4), (-1.5, 1.5), 200), wall_points(3.0, (-1.5, 1.5), (0.2, 1.5), 200)])
    f, Z, R, T = flow_of(cam, pts, 0.1, 0.0, 0.0, dt_s=0.1, noise_px=0.05)
    pc = dataclasses.replace(PC, flow_noise_px=0.05)      # the flow noise this synthetic flow has
    r = DepthStage(cam, pc).run(f, R, T, True)
    low, high = r.valid & (r.height_m < 0.05), r.valid & (r.height_m > 0.2)
    assert low.sum() > 100 and high.sum() > 100
    assert r.floor[low].mean() > 0.95 and not r.obstacle[r.floor].any()
    assert r.obstacle[high].mean() > 0.9


def test_a_far_wall_that_noise_brings_near_is_no_obstacle():
    # a wall 3 m ahead, a 5 cm baseline, flow noise 0.25 px: many vectors pass the least radial
    # flow for a depth because noise lengthened them, and those look far too near; an obstacle
    # point needs a radial flow that its noise cannot fake
    cam = camera()
    valid_near = obstacles = obstacles_near = 0
    for seed in range(1, 6):
        pts = wall_points(3.0, (-3.0, 3.0), (0.2, 2.0), 3000, seed=seed)
        f, Z, R, T = flow_of(cam, pts, 0.05, 0.0, 0.0, noise_px=0.25, seed=seed)
        r = DepthStage(cam, PC).run(f, R, T, True)
        near = r.valid & (r.depth_m < 0.75 * Z)
        valid_near += int(near.sum())
        obstacles += int(r.obstacle.sum())
        obstacles_near += int((r.obstacle & near).sum())
    assert valid_near >= 30                 # the trap is real: noise made them a quarter too near
    assert obstacles >= 30 and obstacles_near <= 2


def test_speed_floor_and_near_foe_vectors():
    cam = camera()
    f, Z, R, T = flow_of(cam, scene(), 0.1, 0.0, 0.0, dt_s=0.1)
    slow = DepthStage(cam, PC).run(f, R, T, trust_depth=False)
    assert not slow.valid.any() and np.isfinite(slow.ttc_s).any()   # TTC still there
    pc = dataclasses.replace(PC, foe_exclusion_px=40.0)
    r = DepthStage(cam, pc).run(f, R, T, True)
    d0 = np.hypot(f.x0 - cam.cx - r.foe.x_px, f.y0 - cam.cy - r.foe.y_px)
    assert (d0 < 40).any() and not r.valid[d0 < 38].any()
    assert r.weight[d0 < 30].mean() < r.weight[d0 > 80].mean()


def test_foe_robust_least_squares_and_fallback():
    cam = camera()
    f, Z, R, T = flow_of(cam, scene(), 0.1, 0.0, 0.0, dt_s=0.1, noise_px=0.1)
    stage = DepthStage(cam, PC)
    true = stage.predicted_foe_px(T)
    px0, py0 = f.x0 - cam.cx, f.y0 - cam.cy
    du, dv = f.x1 - f.x0, f.y1 - f.y0
    # 20% outliers pointing anywhere
    rng = np.random.default_rng(5)
    k = rng.random(du.size) < 0.2
    du[k], dv[k] = rng.normal(0, 3, k.sum()), rng.normal(0, 3, k.sum())
    ex, ey, spread, inl, ok = estimate_foe(px0, py0, du, dv, np.ones(du.size), (true[0] + 15, true[1] - 10),
                                           dataclasses.replace(PC, foe_prior_px=100.0))
    assert ok and math.hypot(ex - true[0], ey - true[1]) < 3.0 and inl > 0.6
    few = f.size - 10
    sub = type(f)(f.x0[few:], f.y0[few:], f.x1[few:], f.y1[few:], f.weight[few:], f.t0_ns, f.t1_ns)
    r = stage.run(sub, R, T, True)
    assert r.foe.source == "predicted"


def _drive(per, seq, drive, yaw_rate, movers=None):
    """movers: the people detector's result given with the last frame (movers.py)."""
    s, prev = 0.0, None
    b = drive.track_width_m / 2
    for k, (t, g, (x, y, yaw)) in enumerate(seq):
        if prev is not None:
            s += math.hypot(x - prev[0], y - prev[1])
        prev = (x, y)
        per.ego.update(EncoderSample(t, k + 1, (s - yaw * b) / drive.wheel_radius_m, (s + yaw * b) / drive.wheel_radius_m, 0, 0),
                       GyroSample(t, k + 1, yaw_rate))
        p = per.process(Frame(t, k + 1, g), movers=movers if k == len(seq) - 1 else None)
    return p, x


def test_whole_pipeline_on_rendered_images_measures_the_wall():
    drive = DriveSettings()
    for method in ("lk", "corners"):
        per = Perception(CameraSettings(), drive, PC, method)
        scene_, seq = wall_sequence(per.cam, 3.0, 1.0, 0.0, 10, 30.0)
        p, x = _drive(per, seq, drive, 0.0)
        dp = p.depth_points
        assert len(dp) > 100, method
        truth = scene_.depth_at(dp[:, 0], dp[:, 1], x)
        assert np.median(np.abs(dp[:, 2] - truth) / truth) < 0.08, method
        assert p.foe is not None and p.frame_seq == 10


def test_slow_robot_does_not_trust_flow_depth():
    drive = DriveSettings()
    per = Perception(CameraSettings(), drive, PC, "lk")
    _, seq = wall_sequence(per.cam, 3.0, 0.1, 0.0, 6, 30.0)
    p, _ = _drive(per, seq, drive, 0.0)
    assert not p.depth_trusted and len(p.depth_points) == 0


def test_aperture_edges_give_depth_from_the_normal_flow_only():
    # a wall seen through straight vertical edges (a striped texture): only the flow across
    # the stripes (x) is measured, the matcher's flow along them (y) is garbage
    cam = camera()
    f, Z, R, T = flow_of(cam, scene(), 0.1, 0.0, 0.0, dt_s=0.1)
    rng = np.random.default_rng(2)
    f.y1 = f.y1 + rng.normal(0, 2.0, f.size)                       # anything along the edges
    plain = DepthStage(cam, PC).run(f, R, T, True)
    f.tensor = np.tile((1.0, 0.0, 0.0), (f.size, 1))               # gradient along x only
    r = DepthStage(cam, PC).run(f, R, T, True)
    assert r.valid.sum() > 100
    assert rel_err(r, Z) < 0.05
    assert rel_err(plain, Z) > 2 * rel_err(r, Z)                   # the plain projection suffers
    # where the edge runs along the radial direction (vectors straight above or below the
    # FOE), there is no depth at all
    d = np.hypot(f.x0 - cam.cx - r.foe.x_px, f.y0 - cam.cy - r.foe.y_px)
    vertical = np.abs(f.x0 - cam.cx - r.foe.x_px) < 0.3 * d
    assert vertical.any() and not r.valid[vertical].any()


def test_residual_rotation_is_found_from_the_flow():
    # the gyro and odometry missed 0.6 degrees of yaw: the flow says so, and depth stays right
    cam = camera()
    f, Z, R, T = flow_of(cam, scene(), 0.1, 0.0, 0.0105, dt_s=0.1, noise_px=0.05)
    _, _, R_wrong, T_wrong = flow_of(cam, scene(), 0.1, 0.0, 0.0, dt_s=0.1)
    stage = DepthStage(cam, dataclasses.replace(PC, rot_refine=True))       # this test is about it, whatever the default
    r = stage.run(f, R_wrong, T_wrong, True)
    assert abs(math.degrees(stage.rotation_fix_rad[0]) - 0.6) < 0.1
    assert rel_err(r, Z) < 0.05
    off = DepthStage(cam, dataclasses.replace(PC, rot_refine=False)).run(f, R_wrong, T_wrong, True)
    assert off.valid.sum() < 0.7 * r.valid.sum() or rel_err(off, Z) > 2 * rel_err(r, Z)


def test_a_field_of_fewer_than_rot_min_vectors_fits_no_rotation():
    """On a weak field the refinement fits matching errors as a rotation (doorway seed 1, 9.5 s:
    33 vectors, a pitch of -0.23 degree, every depth 26 % too near); in the sim every frame
    it spoilt had fewer than 100 vectors (README). Below rot_min_vectors it is not fitted."""
    cam = camera()
    f, Z, R, T = flow_of(cam, scene(), 0.1, 0.0, 0.0105, dt_s=0.1, noise_px=0.05)
    _, _, R_wrong, T_wrong = flow_of(cam, scene(), 0.1, 0.0, 0.0, dt_s=0.1)
    pc = dataclasses.replace(PC, rot_refine=True, rot_min_vectors=100)
    assert f.size > 2 * pc.rot_min_vectors
    keep = np.random.default_rng(4).permutation(f.size)
    for n, fitted in ((pc.rot_min_vectors - 1, False), (pc.rot_min_vectors, True)):
        idx = np.sort(keep[:n])
        sub = f.subset(idx)
        stage = DepthStage(cam, pc)
        stage.run(sub, R_wrong, T_wrong, True)
        if fitted:
            assert abs(math.degrees(stage.rotation_fix_rad[0]) - 0.6) < 0.1, n
        else:
            assert not np.any(stage.rotation_fix_rad), n


def test_obstacle_memory_needs_two_frames_and_forgets():
    from robotapp.perception.maps import ObstacleMemory
    mem = ObstacleMemory(100, memory_s=1.0, in_view_s=0.5, cell_m=0.15, min_frames=2)
    pose = (0.0, 0.0, 0.0)
    mem.add(np.array([[2.0, 0.0], [3.0, 1.0]]), 0)
    assert len(mem.points_robot(pose)) == 0                        # one frame: not yet an obstacle
    assert len(mem.points_robot(pose, confirmed=False)) == 2
    mem.add(np.array([[2.02, 0.01]]), 33_000_000)                  # seen again in the same place
    pts = mem.points_robot(pose)
    assert len(pts) == 1 and abs(pts[0, 0] - 2.0) < 0.05
    mem.expire(2_000_000_000, pose, 0.5, 8.0, False, 0.1)          # out of view for longer than memory_s
    assert len(mem.points_robot(pose, confirmed=False)) == 0


def test_with_memory_travel_what_is_out_of_view_ages_by_the_way_travelled_not_by_the_clock():
    # creeping at 0.2 m/s past a post beside the body: by the clock (1 s) it is forgotten while
    # still beside the robot; by travel (1 s per 1 m) only once the robot is a metre on; and
    # never sooner than by the clock (1 s per 0.1 m would be 0.1 m)
    from robotapp.perception.maps import ObstacleMemory
    post = np.array([[0.0, 0.45], [0.02, 0.46]])
    for travel_mps, forgotten_after_m in ((0.0, 0.2), (1.0, 1.0), (0.1, 0.2)):
        mem = ObstacleMemory(100, memory_s=1.0, in_view_s=0.5, cell_m=0.15, min_frames=2, travel_mps=travel_mps)
        mem.add(post, 0)
        mem.add(post, 33_000_000)
        gone_at = None
        for k in range(2, 300):                                      # 10 s at 0.2 m/s
            t, x = k * 33_000_000, 0.2 * k * 0.033
            mem.expire(t, (x, 0.0, 0.0), 0.5, 8.0, True, 0.1)
            if gone_at is None and len(mem.points_robot((x, 0.0, 0.0))) == 0:
                gone_at = x
        assert gone_at is not None and abs(gone_at - forgotten_after_m) < 0.02, (travel_mps, gone_at)


def test_a_wall_seen_frame_after_frame_settles_a_person_walking_past_does_not():
    from robotapp.perception.maps import ObstacleMemory
    mem = ObstacleMemory(500, memory_s=5.0, in_view_s=5.0, cell_m=0.15, min_frames=2, settled_frames=8)
    pose = (0.0, 0.0, 0.0)
    for k in range(12):
        t = k * 33_000_000
        wall = np.stack([np.full(5, 2.0), np.linspace(-0.5, 0.5, 5)], axis=1)
        person = np.array([[1.5, -1.0 + 1.2 * k / 30]])             # walks across at 1.2 m/s
        mem.add(np.concatenate([wall, person]), t)
    settled = mem.points_robot(pose, settled=True)
    assert len(settled) == 5 and np.allclose(settled[:, 0], 2.0, atol=0.03)
    assert len(mem.points_robot(pose)) > 5                          # the person's cells are obstacles still
    mem.add(np.array([[0.5, 0.3]]), 400_000_000, certain=True)      # a contact is settled at once
    assert any(np.allclose(p, (0.5, 0.3)) for p in mem.points_robot(pose, settled=True))


def test_a_thin_pole_ahead_at_creep_speed_is_seen_in_time_to_stop():
    # the obstacle gate wants a radial flow noise cannot fake; at creep speed the flow of a
    # thin pole in the robot's way (near the FOE) is small, so it is seen late. It must still
    # be seen, frame after frame (the memory confirms a cell over two frames), before the
    # robot is closer than it needs to stop there: the stop distance and the creep room ahead
    # of the front, the braking, and the frames of confirmation.
    from hal.settings import DriveSettings
    from robotapp.guidance.params import GuideConfig
    gc, drive, cam = GuideConfig(), DriveSettings(), camera()
    v = gc.min_speed_mps
    baseline_s = PC.track_frames / 30
    stop_x = (drive.footprint_length_m / 2 + gc.stop_distance_m + gc.creep_room_m + v * v / (2 * gc.max_decel_mps2)
              + v * PC.confirm_frames * baseline_s)
    x = stop_x + 0.05                        # a little before it must have stopped
    for y in (0.0, 0.1):                     # straight ahead, and a little off it
        for seed in range(3):
            rng = np.random.default_rng(seed)
            a = rng.uniform(-1.2, 1.2, 300) + math.pi          # the face toward the robot, 3 cm radius
            pole = np.stack([x + 0.03 * np.cos(a), y + 0.03 * np.sin(a), rng.uniform(0.05, 1.5, 300)], axis=1)
            f, Z, R, T = flow_of(cam, pole, v * baseline_s, 0.0, 0.0, dt_s=baseline_s, noise_px=PC.flow_noise_px, seed=seed)
            r = DepthStage(cam, PC).run(f, R, T, True)
            assert r.obstacle.sum() >= 5, (y, seed, int(r.obstacle.sum()))
            near = r.xy_robot_m[r.obstacle]
            assert np.all(near[:, 0] < x + 0.3)              # where it is (noise does not throw it far)


def test_a_wall_the_people_detector_saw_move_is_no_obstacle_only_where_its_contact_forbids_it():
    """movers.py through the pipeline: the same drive at a wall 3 m ahead, with the detector's
    last run saying the whole view moves and nothing above the bottom row is nearer than B."""
    from robotapp.perception.moving import MovingResult
    drive = DriveSettings()

    def last(bound_m):
        per = Perception(CameraSettings(), drive, PC, "lk")
        _, seq = wall_sequence(per.cam, 3.0, 1.0, 0.0, 10, 30.0)
        h, w = per.cam.height // 2, per.cam.width // 2
        movers = None if bound_m is None else MovingResult(
            mask=np.ones((h, w), bool), blobs=[], tracks=[], scale=0.5,
            contact_row=np.full(w, h - 1, np.int16), near_rho=np.full(w, 1 / bound_m, np.float32))
        return _drive(per, seq, drive, 0.0, movers)[0]
    seen = len(last(None).obstacle_points)
    assert seen > 20
    assert len(last(4.0).obstacle_points) == seen        # the wall at ~2.7 m is within 2x of a 4 m bound
    assert len(last(20.0).obstacle_points) == 0          # ... and a phantom of a 20 m one


def test_a_floor_point_is_placed_where_its_ray_meets_the_floor_not_at_its_flow_depth():
    """open-space-person, seed 2: floor points with little flow got flow depths 1.4-4.6 times
    too far, and put floor seen free 1.7 m behind the hall's wall; the robot walked into it.
    Where a floor point is, its ray and the camera's height say exactly."""
    cam = camera()
    P = floor_points((1.0, 3.0), (-0.5, 0.5), 400)
    dx = 0.02                                     # 0.6 m/s at 30 fps: a short baseline, noisy depths
    f, Z, R, T = flow_of(cam, P, dx, 0.0, 0.0, noise_px=0.3)
    assert f.size == len(P)                       # all in view, so the field's order is P's
    r = DepthStage(cam, dataclasses.replace(PC, floor_at_ray=True)).run(f, R, T, True)
    truth = P[:, :2] - (dx, 0.0)                  # where each point is at the newest frame (robot frame)
    fl = r.floor & r.valid
    assert fl.sum() > 40
    far_off = np.abs(np.hypot(*r.xy_robot_m[fl].T) / np.hypot(*truth[fl].T) - 1) > 0.2
    assert far_off.sum() >= 5, "the test needs flow depths that are far off"
    np.testing.assert_allclose(r.floor_xy_m[fl], truth[fl], atol=2e-3)

