"""Moving-object detection and tracking (seed 004) on synthetic worlds whose answer is known.

The worlds are ray-cast (robotapp/perception/moving_synth.py): a textured floor, textured
vertical cylinders (people when they move, pillars when they do not), a textured backdrop
ring (tall structure), seen by the robot's camera at its mount while the robot drives.
"""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from scipy.stats import chi2

from robotapp.perception.moving import (CHI2_2DOF_ALPHA_0_1, CameraGeometry, Egomotion, MovingObjectDetector,
                                        MovingParams, PlanarMotion, assess_tracks)
from robotapp.perception.moving_synth import Cylinder, SynthCamera, World, render, robot_frame
from robotapp.perception.tracking import Measurement, MultiTracker, Track

CAM = SynthCamera()
DT = 1 / 30


def drive(world, n_frames, v_mps, omega_rps=0.0, stereo=False, params=None, seed=0):
    """Render the robot driving through world; yield (k, pose, result, surface ids)."""
    rng = np.random.default_rng(seed)
    # these tests look at the detector's pixels at the camera's resolution (the robot's default
    # works at half of it: MovingParams.scale)
    params = params or MovingParams(scale=1.0)
    det = MovingObjectDetector(CAM.info(stereo), CAM.settings(stereo), params)
    x = y = yaw = 0.0
    prev = render(world, CAM, 0.0, (x, y, yaw), rng=rng)[0]
    for k in range(1, n_frames + 1):
        yaw += omega_rps * DT
        x += v_mps * DT * math.cos(yaw - omega_rps * DT / 2)
        y += v_mps * DT * math.sin(yaw - omega_rps * DT / 2)
        pose = (x, y, yaw)
        img, _, sid = render(world, CAM, k * DT, pose, rng=rng)
        right = render(world, CAM, k * DT, pose, right=True, rng=rng)[0] if stereo else None
        res = det.update(prev, img, Egomotion(v_mps, omega_rps, DT, 0.02, 0.005), right_gray=right)
        prev = img
        yield k, pose, res, sid


def test_gate_is_the_chi2_quantile_at_alpha_0_1():
    assert CHI2_2DOF_ALPHA_0_1 == pytest.approx(chi2.ppf(0.9, 2), abs=1e-3)
    assert MovingParams().gate_chi2 == pytest.approx(4.6, abs=0.01)


def test_predicted_flow_is_the_true_motion_of_a_static_point():
    """Eq. 1 with the mount and an arc: project a world point before and after, compare."""
    info, settings = CAM.info(), CAM.settings()
    g = CameraGeometry(info, settings)
    motion = PlanarMotion.compose([Egomotion(0.9, 0.4, DT)] * 3, 0.0, 0.0)
    R, t = g.camera_motion(motion)
    rng = np.random.default_rng(1)
    for _ in range(20):
        ui, vi = int(rng.integers(0, g.width)), int(rng.integers(0, g.height))
        z = rng.uniform(1.0, 8.0)                            # camera-z depth now
        xc = np.array([(ui - g.cx) / g.fx * z, (vi - g.cy) / g.fy * z, z])
        p_now = g.R_rc @ xc + g.mount_m                      # robot frame now
        # the same static point in the earlier robot frame (the current pose there is motion)
        c, s = math.cos(motion.yaw_rad), math.sin(motion.yaw_rad)
        p_then = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ p_now + np.array([motion.x_m, motion.y_m, 0])
        xc_then = g.R_cr @ (p_then - g.mount_m)
        u_then, v_then = g.fx * xc_then[0] / xc_then[2] + g.cx, g.fy * xc_then[1] / xc_then[2] + g.cy
        pu, pv = g.predict(R, t, np.full((g.height, g.width), 1.0 / z))
        assert pu[vi, ui] == pytest.approx(u_then, abs=1e-6)
        assert pv[vi, ui] == pytest.approx(v_then, abs=1e-6)


def test_floor_inverse_depth_matches_the_mount():
    g = CameraGeometry(CAM.info(), CAM.settings())
    # the optical axis meets the floor at h / sin(pitch) along the axis
    col, row = int(round(g.cx)), int(round(g.cy))
    pitch = math.radians(CAM.pitch_down_deg)
    assert 1.0 / g.rho_floor[row, col] == pytest.approx(CAM.mount_height_m / math.sin(pitch), rel=0.02)
    assert (g.rho_floor[:5] == 0).all()      # above the horizon: no floor


def test_static_scene_under_known_egomotion_gives_no_moving_pixels():
    """Floor, a wall ring (tall structure) and the robot driving and turning: the static
    world's flow is predicted, so nearly nothing is flagged and no track is confirmed."""
    world = World(cylinders=[], backdrop_radius_m=12.0)
    fractions = []
    for k, _pose, res, _sid in drive(world, 8, v_mps=0.8, omega_rps=0.3):
        fractions.append(res.mask.mean())
        assert not res.confirmed
    # per-pixel false alarms after the gate, the ROI and the opening (measured: mean ~0.1 %)
    assert max(fractions) < 0.01 and np.mean(fractions) < 0.003, fractions


def test_static_pillar_with_stereo_is_not_a_moving_object():
    world = World(cylinders=[Cylinder(3.0, -0.8, radius_m=0.25, height_m=2.0, seed=3)], backdrop_radius_m=12.0)
    for _k, _pose, res, _sid in drive(world, 12, v_mps=0.8, stereo=True):
        assert not res.confirmed


@pytest.mark.parametrize("direction", [+1, -1])
def test_crossing_person_is_detected_and_tracked_with_the_right_velocity(direction):
    """A textured person crosses 4 m ahead while the robot drives: detected, confirmed,
    placed within 0.6 m, its ground velocity's lateral sign right (vy > 0 walks to the left)."""
    vy = 1.2 * direction
    person = Cylinder(4.0, -1.2 * direction, vy_mps=vy, seed=7)
    world = World(cylinders=[person], backdrop_radius_m=14.0)
    good = 0
    last = None
    for k, pose, res, sid in drive(world, 30, v_mps=0.6):
        truth = robot_frame(pose, person.xy_at(k * DT))
        # what is flagged is the person or the background it uncovered since the base frame
        # (the flow spans frame_stride frames: ~15 px of travel)
        near_person = cv2.dilate((sid == 1).astype(np.uint8), np.ones((31, 31), np.uint8)).astype(bool)
        if res.mask.any():
            assert (res.mask & near_person).sum() / res.mask.sum() > 0.85   # measured >= 0.88
        if res.near_rho is not None:
            # the ground-contact bound in the person's columns is a bound: never beyond the
            # person (perception drops flow points nearer than it on moving pixels, movers.py)
            cols = np.unique((np.nonzero((sid == 1).any(axis=0))[0] * res.scale).astype(int))
            if cols.size:
                assert np.all(1 / res.near_rho[cols] <= truth[0] - person.radius_m)   # measured 1.1-1.5 m at 4 m
        conf = res.confirmed
        if conf:
            best = min(conf, key=lambda t: math.dist(t.position_m, truth))
            if math.dist(best.position_m, truth) < 0.6:
                good += 1
                last = best
    assert good >= 10
    assert last.velocity_mps[1] * direction > 0.6        # lateral sign and rough size
    assert abs(last.velocity_mps[0]) < 0.6               # it walks across, not toward


def test_kalman_filter_converges_on_a_constant_velocity_target():
    """Noisy positions of a target walking at (0.5, -1.0) m/s while the robot drives and
    turns; the track's ground velocity converges, in robot axes."""
    rng = np.random.default_rng(2)
    tr = MultiTracker()
    v, w = 0.7, 0.2
    x = y = yaw = 0.0
    target = np.array([5.0, 2.0])
    tv = np.array([0.5, -1.0])
    cov = np.diag([0.08 ** 2, 0.08 ** 2])
    for k in range(1, 91):
        yaw += w * DT
        x += v * DT * math.cos(yaw - w * DT / 2)
        y += v * DT * math.sin(yaw - w * DT / 2)
        tw = target + tv * k * DT
        meas = np.array(robot_frame((x, y, yaw), tuple(tw))) + rng.normal(0, 0.08, 2)
        tr.predict(DT, v, w, 0.02, 0.005)
        tracks = tr.update([Measurement(tuple(meas), cov)])
    assert len(tracks) == 1 and tracks[0].confirmed
    c, s = math.cos(yaw), math.sin(yaw)
    v_robot_axes = np.array([c * tv[0] + s * tv[1], -s * tv[0] + c * tv[1]])
    assert np.linalg.norm(np.array(tracks[0].velocity_mps) - v_robot_axes) < 0.15
    truth = robot_frame((x, y, yaw), tuple(target + tv * 90 * DT))
    assert math.dist(tracks[0].position_m, truth) < 0.1


def test_assignment_keeps_identities_through_a_crossing():
    """Two people cross each other's paths (an X); the Hungarian assignment on Mahalanobis
    cost keeps each one's id before and after they meet."""
    rng = np.random.default_rng(3)
    tr = MultiTracker()
    a0, av = np.array([4.0, 2.0]), np.array([0.0, -1.2])
    b0, bv = np.array([4.0, -2.0]), np.array([0.3, 1.2])
    cov = np.diag([0.05 ** 2, 0.05 ** 2])
    ids_before = ids_after = None
    for k in range(1, 100):
        t = k * DT
        ms = [Measurement(tuple(a0 + av * t + rng.normal(0, 0.05, 2)), cov),
              Measurement(tuple(b0 + bv * t + rng.normal(0, 0.05, 2)), cov)]
        order = rng.permutation(2)            # measurement order carries no identity
        tr.predict(DT)
        tracks = tr.update([ms[i] for i in order])
        by_side = {}
        for track in tracks:
            if track.confirmed:
                by_side["a" if track.velocity_mps[1] < 0 else "b"] = track.id
        if k == 30:
            ids_before = dict(by_side)
        if k == 99:
            ids_after = dict(by_side)
            # after the crossing, a is on the right (y < 0) and b on the left
            a_track = next(t_ for t_ in tracks if t_.id == ids_before["a"])
            assert a_track.position_m[1] < -1.0
    assert len(ids_before) == 2
    assert ids_after == ids_before


def _track(x, y, vx, vy, tid=1):
    return Track(id=tid, confirmed=True, position_m=(x, y), velocity_mps=(vx, vy),
                 position_cov_m2=np.eye(2) * 0.01, velocity_cov_m2=np.eye(2) * 0.01, hits=5, misses=0,
                 age_frames=5)


def test_encounters_time_distance_and_labels():
    robot_v = 0.8
    crossing_left = assess_tracks([_track(3.0, 2.0, 0.0, -1.2)], robot_v)[0]
    # relative motion (-0.8, -1.2) from (3, 2): closest at t = 4.8 / 2.08 s
    assert crossing_left.time_to_closest_s == pytest.approx(4.8 / 2.08, rel=1e-6)
    assert crossing_left.closest_distance_m == pytest.approx(abs(3.0 * -1.2 - 2.0 * -0.8) / math.sqrt(2.08), rel=1e-6)
    assert crossing_left.label == "person crossing from the left"
    assert crossing_left.collision is False      # it passes 1.39 m away
    right = assess_tracks([_track(2.5, -1.5, 0.0, 1.3)], robot_v)[0]
    assert right.label == "person crossing from the right"
    ahead = assess_tracks([_track(3.0, 0.1, -1.0, 0.0)], robot_v)[0]
    assert ahead.label == "person ahead" and ahead.collision
    assert ahead.time_to_closest_s == pytest.approx(3.0 / 1.8, rel=0.05)
    away = assess_tracks([_track(3.0, 2.0, 0.0, 1.0)], robot_v)[0]
    assert away.label == "" and not away.collision
    assert assess_tracks([dataclasses.replace(_track(3.0, 0.0, -1.0, 0.0), confirmed=False)], robot_v) == []


# ------------------------------------------------------------------ the robot's stage

def test_carry_tracks_moves_a_track_into_the_new_robot_frame():
    from robotapp.perception.moving_stage import carry_tracks
    tr = _track(3.0, 1.0, 0.0, -1.0)
    # 0.5 s later; the robot drove 0.4 m forward and turned 90 degrees left
    out = carry_tracks([tr], 0.5, 0.4, 0.0, math.pi / 2)[0]
    # the person is at (3.0, 0.5) in the old frame, (2.6, 0.5) from the robot: in the new
    # frame (x along the old y) that is (0.5, -2.6); its velocity (0, -1) becomes (-1, 0)
    assert out.position_m == pytest.approx((0.5, -2.6), abs=1e-9)
    assert out.velocity_mps == pytest.approx((-1.0, 0.0), abs=1e-9)


class _Ego:
    """Perception's egomotion stand-in: the robot drives straight at v from t = 0."""

    def __init__(self, v):
        self.v = v

    def motion_between(self, t0_ns, t1_ns):
        return (self.v * (t1_ns - t0_ns) / 1e9, 0.0, 0.0)


def test_stage_runs_every_other_frame_and_reports_tracks_on_every_frame():
    from hal.interfaces import Frame
    from robotapp.perception.moving_stage import MovingStage
    person = Cylinder(4.0, -1.2, vy_mps=1.2, seed=7)
    world = World(cylinders=[person], backdrop_radius_m=14.0)
    stage = MovingStage(CAM.info(), CAM.settings(), MovingParams(scale=1.0, run_every=2))
    rng = np.random.default_rng(0)
    v = 0.6
    ran, good, reported = [], 0, 0
    for k in range(40):
        pose = (v * k * DT, 0.0, 0.0)
        img = render(world, CAM, k * DT, pose, rng=rng)[0]
        t_ns = int(k * DT * 1e9)
        tracks = stage.process(Frame(t_ns, k, img), _Ego(v))
        ran.append(stage.ran)
        if k >= 2:                          # (frame 0 starts it, frame 1 is between runs)
            # which pixels moved, for perception's phantom test (movers.py): the last run's,
            # of this frame when it ran, of the frame before when not
            assert stage.movers(t_ns) is stage.result and stage.result.near_rho is not None
            assert stage.result_t_ns == (t_ns if stage.ran else int((k - 1) * DT * 1e9))
        truth = robot_frame(pose, person.xy_at(k * DT))
        if tracks:
            reported += 1
            good += min(math.dist(t.position_m, truth) for t in tracks) < 0.6
    assert ran[1::2] == [False] * 20 and all(ran[2::2])        # the first frame only starts it
    assert reported >= 15 and good >= 0.8 * reported
    assert stage.movers(stage.result_t_ns + 200_000_000) is stage.result
    assert stage.movers(stage.result_t_ns + 250_000_000) is None          # too old to say what moves now
    assert stage.movers(stage.result_t_ns - 1) is None                    # ... or of a later frame
    # a gap in the frames resets it: no tracks across the gap
    img = render(world, CAM, 3.0, (1.8, 0.0, 0.0), rng=rng)[0]
    assert stage.process(Frame(int(3.0 * 1e9), 99, img), _Ego(v)) == [] and not stage.ran


def test_fast_turn_in_place_of_a_static_scene_flags_no_people():
    """A 0.8 rad/s turn in place shifts the view ~40 px over the flow's frames, more than the
    dense flow follows on weak texture: the rotation is taken out before the flow is measured
    (derotated_flow), so the static scene still fits and no track is confirmed."""
    world = World(cylinders=[Cylinder(3.0, -0.8, radius_m=0.25, height_m=2.0, seed=3)], backdrop_radius_m=12.0)
    fractions = []
    for _k, _pose, res, _sid in drive(world, 10, v_mps=0.0, omega_rps=0.8):
        fractions.append(res.mask.mean())
        assert not res.confirmed
    assert np.mean(fractions) < 0.01, fractions


def test_derotated_flow_leaves_only_the_parallax_of_a_turn():
    """A turn about the axle, warped by its own rotation: what the dense flow still has to find
    is the small parallax of the camera's lever arm, a fraction of the turn's own shift."""
    world = World(cylinders=[], backdrop_radius_m=12.0)
    det = MovingObjectDetector(CAM.info(), CAM.settings(), MovingParams(scale=1.0))
    g = det.geom
    rng = np.random.default_rng(2)
    base = render(world, CAM, 0.0, (0.0, 0.0, 0.0), rng=rng)[0]
    yaw = 0.12
    img = render(world, CAM, 0.2, (0.0, 0.0, yaw), rng=rng)[0]
    R, t = g.camera_motion(PlanarMotion(0.0, 0.0, yaw, 0.2, 0.0, 0.0))
    flow, mu, _mv = det.derotated_flow(img, base, g.rotated_rays(R))
    inner = (slice(40, g.height - 40), slice(60, g.width - 60))
    turn_px = np.median(np.abs(mu[inner] - g.u[inner]))
    assert turn_px > 10                                             # the turn itself was large
    assert np.median(np.abs(flow[inner][..., 0])) < 0.15 * turn_px


def test_slow_approach_of_a_static_box_is_not_a_moving_object():
    """At walking-start speed the floor test cannot tell a box's lower part from the floor; the
    contact bound takes that resolution in (_rho_resolution), so the box is not 'nearer than
    its contact' and no track is confirmed."""
    world = World(cylinders=[Cylinder(1.8, -0.5, radius_m=0.35, height_m=0.9, seed=4)], backdrop_radius_m=12.0)
    for _k, _pose, res, _sid in drive(world, 14, v_mps=0.25):
        assert not res.confirmed


# ------------------------------------------------------------------ near and far people (monocular)

class _PoseEgo:
    """Perception's egomotion stand-in from a list of poses, one per frame (DT apart)."""

    def __init__(self, poses):
        self.poses = poses

    def motion_between(self, t0_ns, t1_ns):
        a = self.poses[int(round(t0_ns / 1e9 / DT))]
        b = self.poses[int(round(t1_ns / 1e9 / DT))]
        c, s = math.cos(a[2]), math.sin(a[2])
        dx, dy = b[0] - a[0], b[1] - a[1]
        return (c * dx + s * dy, -s * dx + c * dy, b[2] - a[2])


def _stage_blobs(person, v_mps, n=16, seed=0):
    """The robot's stage (default params: half scale, runs every other frame) on a drive past
    `person`; yields (true centre in the robot frame, the blob nearest it) per detector run."""
    from hal.interfaces import Frame
    from robotapp.perception.moving_stage import MovingStage
    rng = np.random.default_rng(seed)
    world = World(cylinders=[person], backdrop_radius_m=14.0)
    stage = MovingStage(CAM.info(), CAM.settings(), MovingParams())
    poses = [(v_mps * k * DT, 0.0, 0.0) for k in range(n + 1)]
    ego = _PoseEgo(poses)
    for k in range(n + 1):
        img = render(world, CAM, k * DT, poses[k], rng=rng)[0]
        stage.process(Frame(int(round(k * DT * 1e9)), k, img), ego)
        truth = robot_frame(poses[k], person.xy_at(k * DT))
        if stage.ran and stage.result.blobs:
            yield truth, min(stage.result.blobs, key=lambda b: math.dist(b.position_m, truth))


def test_a_person_whose_feet_are_below_the_view_is_placed_inside_the_bound():
    """A person at arm's length (centre 0.6-0.8 m: the feet are below the image's bottom, which
    sees the floor from ~0.76 m on) is placed between the robot and the floor range of the
    view's lowest row, not at that row as if its feet stood there (measured: within 0.15 m;
    the old placement was 0.2-0.45 m too far)."""
    person = Cylinder(0.75, 0.35, radius_m=0.22, vy_mps=-0.8, seed=7)
    errs = [math.dist(b.position_m, truth) for truth, b in _stage_blobs(person, 0.0)]
    assert len(errs) >= 4
    assert np.median(errs) < 0.15, errs


def test_a_far_contact_has_the_range_sigma_of_its_pixel_through_the_floor():
    """A floor contact a pixel off at 6 m is ~0.7 m of range at the work scale (at 2 m ~0.07 m):
    the blob's range sigma grows with the ground plane's geometry (~r^2), not 8 % of r."""
    det = MovingObjectDetector(CAM.info(), CAM.settings(), MovingParams())
    g = det.geom
    u = g.cx
    sig = {}
    for r_want in (2.0, 6.0):
        # the row whose floor point is r_want from the camera
        col = g.rho_floor[:, int(round(u))]
        rows = np.flatnonzero(col > 0)
        ranges = [math.hypot(*(np.array(g.floor_point(u, v)) - g.mount_m[:2])) for v in rows]
        v = float(rows[int(np.argmin(np.abs(np.array(ranges) - r_want)))])
        pos = g.floor_point_sub(u, v)
        sig[r_want] = det._contact_range_sigma(u, v, pos)
    fy = g.fy
    h = CAM.mount_height_m
    # |dr/dv| ~ r^2 / (h f) per px, for the combined pixel sigma
    s_v = math.hypot(1 / math.sqrt(12), MovingParams().contact_sigma_px * MovingParams().scale)
    assert sig[6.0] == pytest.approx(36.0 / (h * fy) * s_v, rel=0.35)
    assert sig[6.0] / sig[2.0] > 6.0


def test_a_person_who_walks_out_of_the_view_is_predicted_for_guidance():
    """A person crossing 2 m ahead to the right leaves the camera's view at its side while the
    robot creeps on; the stage stops reporting it (nothing is seen) but keeps it, predicted at
    constant velocity, in `tracks` for guidance, near where it truly is."""
    from hal.interfaces import Frame
    from robotapp.perception.moving_stage import MovingStage
    person = Cylinder(2.2, 0.4, radius_m=0.22, vy_mps=-1.2, seed=7)
    world = World(cylinders=[person], backdrop_radius_m=14.0)
    stage = MovingStage(CAM.info(), CAM.settings(), MovingParams())
    rng = np.random.default_rng(0)
    v = 0.3
    poses = [(v * k * DT, 0.0, 0.0) for k in range(61)]
    ego = _PoseEgo(poses)
    half_fov = math.radians(CAM.hfov_deg / 2)
    seen_once = False
    for k in range(61):
        img = render(world, CAM, k * DT, poses[k], rng=rng)[0]
        seen = stage.process(Frame(int(round(k * DT * 1e9)), k, img), ego)
        seen_once |= bool(seen)
    truth = robot_frame(poses[60], person.xy_at(60 * DT))
    assert abs(math.atan2(truth[1], truth[0] - CAM.mount_x_m)) > half_fov + 0.1     # out of view now
    assert seen_once and not any(math.dist(t.position_m, truth) < 0.8 for t in stage.seen)
    predicted = [t for t in stage.tracks if t.predicted_s > 0]
    assert predicted
    best = min(predicted, key=lambda t: math.dist(t.position_m, truth))
    assert math.dist(best.position_m, truth) < 0.8                       # the scoring gate (measured 0.62)
    # its covariance grows while unseen: the same track predicted a second later is less sure
    from robotapp.perception.moving_stage import predict_unseen
    later = predict_unseen(best, 1.0, 0.3, 0.0, 0.0, MovingParams().unseen_accel_sigma_mps2)
    assert np.linalg.eigvalsh(later.position_cov_m2 - best.position_cov_m2).min() > 0


def test_the_point_gate_equals_the_segment_gate_of_zero_length():
    """_gate takes a shortcut when the depth is one value (lo is hi): the segment's middle is
    its end, whose projection it reuses. A segment of zero length (a copy of the same depth)
    goes the general way and must give the same d^2 to the bit; and the gate of a selection
    of pixels is the whole image's gate there."""
    world = World(cylinders=[Cylinder(3.0, 0.2, 0.3, vy_mps=-1.2)])
    det = MovingObjectDetector(CAM.info(), CAM.settings(), MovingParams(scale=1.0))
    rng = np.random.default_rng(3)
    prev = render(world, CAM, 0.0, (0.0, 0.0, 0.0), rng=rng)[0]
    img = render(world, CAM, DT, (0.03, 0.0, 0.01), rng=rng)[0]
    det.update(prev, img, Egomotion(0.9, 0.3, DT, 0.02, 0.005))
    g = det.geom
    motion = PlanarMotion.compose([Egomotion(0.9, 0.3, DT, 0.02, 0.005)], 0.02, 0.005)
    R, t = g.camera_motion(motion)
    A = g.rotated_rays(R)
    _, mu, mv = det.derotated_flow(img, prev, A)
    ca, cb, cc = det.gradient_covariance(img)
    gens = det._ego_generators(motion, R, t)
    rho = g.rho_floor32
    srho = np.float32(0.03) * rho
    t32 = t.astype(np.float32)
    every = np.s_[:, :]
    d2_point = det._gate(every, mu, mv, ca, cb, cc, A, t32, gens, rho, rho, srho)
    d2_seg = det._gate(every, mu, mv, ca, cb, cc, A, t32, gens, rho, rho.copy(), srho)
    assert np.array_equal(d2_point, d2_seg)
    assert np.isfinite(d2_point).all() and (d2_point >= 0).all()
    # on a selection of pixels (a row band, a scattered mask) the same values to the bit,
    # with the end points given or computed
    band = np.s_[g.height // 3:]
    assert np.array_equal(det._gate(band, mu, mv, ca, cb, cc, A, t32, gens, rho, rho, srho), d2_point[band])
    pick = np.random.default_rng(4).random(rho.shape) < 0.3
    ends = (det._ends(A, t32, rho), det._ends(A, t32, rho))
    assert np.array_equal(det._gate(pick, mu, mv, ca, cb, cc, A, t32, gens, rho, rho.copy(), srho, ends), d2_seg[pick])


def _head_on(person, v_mps, params, stop_m=2.5, perception=None, near_m=0.8, keep=lambda track: True):
    """The stage on a camera driving at v_mps toward `person` (with the looming test when given
    the perception parameters): per detector run, the person's true range and the reported
    tracks near it (within near_m of its true centre), and the reported tracks elsewhere
    (those `keep` picks)."""
    from hal.interfaces import Frame
    from robotapp.perception.moving_stage import MovingStage
    world = World(cylinders=[person], backdrop_radius_m=14.0)
    stage = MovingStage(CAM.info(), CAM.settings(), params, perception)
    rng = np.random.default_rng(0)
    runs = []
    for k in range(400):
        pose = (v_mps * k * DT, 0.0, 0.0)
        img = render(world, CAM, k * DT, pose, rng=rng)[0]
        tracks = stage.process(Frame(int(k * DT * 1e9), k, img), _Ego(v_mps))
        truth = robot_frame(pose, person.xy_at(k * DT))
        rng_m = math.hypot(*truth)
        if stage.ran:
            tracks = [t for t in tracks if keep(t)]
            near = [t for t in tracks if math.dist(t.position_m, truth) < near_m]
            runs.append((rng_m, near, [t for t in tracks if t not in near]))
        if rng_m < stop_m:
            break
    return runs


HEAD_ON = MovingParams(dis_finest_scale=0, column_test=True)


def test_a_head_on_walker_is_confirmed_with_its_velocity_toward_the_camera_by_the_column_test():
    """A person walking at 1.3 m/s straight at a camera driving at 0.9 m/s: its flow alone is a
    static thing's at the meeting point, and near the horizon the floor test cannot place its
    foot; the column test finds the foot below the floor contact and the thing too near for a
    static one standing there. Confirmed from 6 m with a velocity toward the camera; not with
    the test off (the monocular limit the test removes)."""
    person = Cylinder(9.0, 0.5, vx_mps=-1.3, seed=7)
    runs = _head_on(person, 0.9, HEAD_ON)
    first = next((r for r, near, _ in runs if near), None)
    assert first is not None and first >= 4.5, first
    conf = [t for r, near, _ in runs if r < first + 1e-9 for t in near]
    assert all(t.velocity_mps[0] < -0.5 for t in conf[len(conf) // 3:])      # toward, once settled
    assert sum(len(other) for _, _, other in runs) <= 0.1 * len(runs)
    off = _head_on(person, 0.9, dataclasses.replace(HEAD_ON, column_test=False), stop_m=4.0)
    assert not any(near for _, near, _ in off)


def test_a_static_cylinder_ahead_is_not_confirmed_by_the_column_test():
    for y0 in (0.0, 0.5):
        runs = _head_on(Cylinder(8.0, y0, seed=7), 0.9, HEAD_ON)
        assert not any(near or other for _, near, other in runs), y0
