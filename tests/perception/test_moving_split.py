"""A group of moving pixels that holds two objects at different ranges side by side in the
image (one walker passing behind another; the dense flow's smear joins them) is cut where its
foot row steps, so that each is placed by its own foot (MovingObjectDetector._split_at_foot_steps)."""
from __future__ import annotations

import dataclasses

import numpy as np

from robotapp.perception.moving import MovingObjectDetector, MovingParams
from robotapp.perception.moving_synth import Cylinder, Scenario, SynthCamera, World, evaluate

CAM = SynthCamera()


def detector(**kw) -> MovingObjectDetector:
    return MovingObjectDetector(CAM.info(), CAM.settings(), MovingParams(**kw))


def group(columns_bottoms, top=5):
    """Pixels of a group: for each (first column, last column, foot row), every row from top to
    the foot (work image px)."""
    xs, ys = [], []
    for c0, c1, foot in columns_bottoms:
        for c in range(c0, c1 + 1):
            rows = np.arange(top, foot + 1)
            xs.append(np.full(rows.size, c))
            ys.append(rows)
    return np.concatenate(xs), np.concatenate(ys)


def test_a_near_and_a_far_object_side_by_side_are_cut_at_the_step():
    det = detector()                   # work image 160 x 120 at the default scale 0.5
    # near: foot at row 90 (~1.1 m), far: foot at row 60 (~2.5 m), joined in one group
    xs, ys = group([(20, 59, 90), (60, 99, 60)])
    pieces = det._split_at_foot_steps(xs, ys, min_area=10)
    assert len(pieces) == 2
    spans = sorted((int(px.min()), int(px.max())) for px, _ in pieces)
    w = round(det.p.split_window_px * det.p.scale)
    assert abs(spans[0][1] - 59) <= w and abs(spans[1][0] - 60) <= w
    assert sum(px.size for px, _ in pieces) == xs.size


def test_one_object_with_the_smears_rounded_corners_stays_whole():
    det = detector()
    # one foot row (62, ~2.3 m), its sides' lowest rows 3 columns wide up near the horizon (45,
    # ~7 m: the flow's smear): steps in range and rows large enough to cut, but the pieces
    # they would leave at the sides are narrower than twice the window (without that rule: 3)
    xs, ys = group([(30, 32, 45), (33, 70, 62), (71, 73, 45)])
    assert len(det._split_at_foot_steps(xs, ys, min_area=10)) == 1


def test_a_step_of_a_row_or_two_near_the_horizon_is_no_cut():
    det = detector()
    # rows 40 and 42 are ~15 m and ~10 m of floor: a large ratio, but only the smear's jitter
    xs, ys = group([(20, 59, 42), (60, 99, 40)])
    assert len(det._split_at_foot_steps(xs, ys, min_area=10)) == 1


def test_a_walker_passing_behind_a_nearer_one_is_tracked_where_it_walks():
    """Two walkers crossing each other's line of sight from the robot: 1.8 m and 4.2 m ahead.
    Cut, the farther one is placed by its own foot while their images touch; whole, the group
    sits at the nearer one's foot and the farther walker is missed in those frames (measured:
    frame recall 0.73 cut, 0.63 whole; precision 1.0 both)."""
    sc = Scenario("pass-behind", World(cylinders=[
        Cylinder(1.8, 0.9, vy_mps=-0.6, seed=31),
        Cylinder(4.2, -1.6, vy_mps=1.3, seed=32),
    ], backdrop_radius_m=15.0), v_mps=0.3, duration_s=3.0)
    cut = evaluate(sc, params=MovingParams())
    whole = evaluate(sc, params=dataclasses.replace(MovingParams(), split_range_ratio=0.0))
    assert cut["moving.precision"] >= 0.95
    assert cut["moving.frame_recall"] >= 0.70
    assert cut["moving.frame_recall"] >= whole["moving.frame_recall"] + 0.05
