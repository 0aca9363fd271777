"""The seed tracker (robotapp/perception/trackers.py) on rendered wall images: a near thing
whose flow over the tracker's span of frames is beyond the flow core's reach gets vectors
over one frame instead, and the pipeline gives them their own baseline's depth."""
from __future__ import annotations

import dataclasses

import numpy as np

from hal.settings import CameraSettings, DriveSettings
from robotapp.perception.params import PerceptionConfig
from robotapp.perception.pipeline import Perception
from robotapp.perception.synthetic import wall_sequence
from robotapp.perception.trackers import SeedTracker
from tests.perception.test_depth import _drive

PC = PerceptionConfig(seed_short_gap_px=16)        # off by default (README)
# 0.9 m from the camera at 1.5 m/s: 9 px a frame at the image's edge, 27 px over 3 frames,
# beyond the core's reach of 21 px (3 levels of search radius 3)
NEAR_M, FAST_MPS = 0.9, 1.5


def _true_flow(scene, seq, k0: int, k1: int, x: np.ndarray, y: np.ndarray):
    """Where the wall's pixels (x, y) of frame k0 are in frame k1 (exact plane homographies;
    cv2.warpPerspective draws the texture point t at H t)."""
    H = [scene.homography(*seq[k][2]) @ scene.off for k in (k0, k1)]
    M = H[1] @ np.linalg.inv(H[0])
    p = M @ np.stack([x, y, np.ones_like(x)])
    return p[0] / p[2], p[1] / p[2]


def _tracked(pc, frames: int = 4):
    per = Perception(CameraSettings(), DriveSettings(), pc, "seed")
    scene, seq = wall_sequence(per.cam, NEAR_M, FAST_MPS, 0.0, frames, 30.0)
    trk = SeedTracker(pc)
    for t, gray, _ in seq:
        fld = trk.track(gray, t)
    return per, scene, seq, fld


def test_a_near_wall_beyond_reach_over_three_frames_is_matched_over_one():
    per, scene, seq, fld = _tracked(PC)
    assert fld.t1_ns - fld.t0_ns == seq[3][0] - seq[0][0]          # the main field spans 3 frames
    edge = lambda f: np.abs(f.x1 - per.cam.cx) > 110                 # noqa: E731  beyond 21 px over 3 frames
    short = fld.short
    assert short is not None and (short.t0_ns, short.t1_ns) == (seq[2][0], seq[3][0])
    assert edge(short).sum() >= 20 and edge(short).sum() > 3 * edge(fld).sum()
    tx, ty = _true_flow(scene, seq, 2, 3, short.x0, short.y0)
    err = np.hypot(short.x1 - tx, short.y1 - ty)
    assert np.median(err) < 0.5 and np.mean(err < 1.0) > 0.8
    # only where the main field has no vector within its grid cell
    g = PC.seed_short_gap_px
    main_cells = set(zip((fld.y1 // g).astype(int), (fld.x1 // g).astype(int)))
    assert not main_cells & set(zip((short.y1 // g).astype(int), (short.x1 // g).astype(int)))


def test_the_short_field_is_off_at_gap_zero_and_absent_over_one_frame():
    _, _, _, fld = _tracked(PerceptionConfig())
    assert fld.short is None
    _, _, _, fld = _tracked(dataclasses.replace(PC, track_frames=1))
    assert fld.short is None


def test_one_frame_vectors_get_the_depth_of_their_own_baseline():
    drive = DriveSettings()
    depths = {}
    for gap in (PC.seed_short_gap_px, 0):
        per = Perception(CameraSettings(), drive, dataclasses.replace(PC, seed_short_gap_px=gap), "seed")
        scene, seq = wall_sequence(per.cam, NEAR_M, FAST_MPS, 0.0, 6, 30.0)
        p, x = _drive(per, seq, drive, 0.0)
        dp = p.depth_points
        truth = scene.depth_at(dp[:, 0], dp[:, 1], x)
        edge = np.abs(dp[:, 0] - per.cam.cx) > 110
        depths[gap] = (edge.sum(), np.abs(dp[:, 2] - truth) / truth, edge)
    n, rel, edge = depths[PC.seed_short_gap_px]
    assert n >= 20 and n > 3 * depths[0][0]                          # the wall's edges have depth now
    assert np.median(rel[edge]) < 0.06 and np.median(rel) < 0.06


def test_when_nothing_holds_over_the_span_the_one_frame_field_is_the_field():
    # 0.6 m at 2 m/s: 18 px a frame at the edge, the whole view beyond reach over 3 frames
    per = Perception(CameraSettings(), DriveSettings(), PC, "seed")
    scene, seq = wall_sequence(per.cam, 0.6, 2.0, 0.0, 4, 30.0)
    trk = SeedTracker(PC)
    for t, gray, _ in seq:
        fld = trk.track(gray, t)
    long = SeedTracker(PerceptionConfig())
    for t, gray, _ in seq:
        plain = long.track(gray, t)
    assert plain.size == 0                       # without the one-frame field: no vector at all
    assert fld.size > 20 and (fld.t0_ns, fld.t1_ns) == (seq[2][0], seq[3][0]) and fld.short is None
