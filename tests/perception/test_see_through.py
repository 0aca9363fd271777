"""Floor seen beyond a remembered obstacle, along the same line of sight, is evidence that the
obstacle is not there (ObstacleMemory.see_through): a tall thing hides the floor behind it,
a low one does not."""
import math

import numpy as np

from robotapp.perception.maps import ObstacleMemory

POSE = (0.0, 0.0, 0.0)
CAM_M = np.array([0.1, 0.0, 0.45])     # as boards/sim.toml: 0.10 m ahead of the centre, 0.45 m up
MS = 1_000_000


def _memory():
    return ObstacleMemory(200, memory_s=5.0, in_view_s=5.0, cell_m=0.15, min_frames=2, settled_frames=8)


def _along(bearing_rad, ranges_m):
    """Floor points from the camera out along a bearing (robot frame)."""
    r = np.asarray(ranges_m, float)
    return np.stack([CAM_M[0] + r * math.cos(bearing_rad), CAM_M[1] + r * math.sin(bearing_rad)], axis=1)


def _cell_at(range_m, bearing_rad=0.0):
    return _along(bearing_rad, [range_m])


def test_a_phantom_the_floor_is_seen_through_is_forgotten():
    """Two frames of a 1 m tall 'thing' 0.8 m ahead, then floor seen 2 m out behind it: it
    could not have been seen past a thing that tall, and goes within two frames."""
    mem = _memory()
    for k in range(2):
        mem.add(_cell_at(0.8), k * 33 * MS, height_m=np.array([1.0]))
    assert len(mem.points_robot(POSE)) == 1
    floor = _along(0.0, [1.6, 2.0])
    assert mem.see_through(floor, POSE, CAM_M, 0.05) == 0      # one frame of it: one count less
    assert mem.see_through(floor, POSE, CAM_M, 0.05) == 1
    assert len(mem.points_robot(POSE, confirmed=False)) == 0


def test_a_low_thing_the_ray_passes_over_is_kept():
    """A 0.15 m kerb stone 0.8 m ahead: the ray to floor 2 m out passes 0.27 m over it."""
    mem = _memory()
    for k in range(2):
        mem.add(_cell_at(0.8), k * 33 * MS, height_m=np.array([0.15]))
    for _ in range(5):
        assert mem.see_through(_along(0.0, [2.0]), POSE, CAM_M, 0.05) == 0
    assert len(mem.points_robot(POSE)) == 1


def test_floor_before_it_beside_it_or_not_twice_as_far_is_no_evidence():
    """Flow depth can read a real thing at half its range (crate-gap's crates, 1.06 m off, at
    0.55 m), with the floor in front of it truly seen: only floor beyond twice the cell's
    range (see_through_depth_ratio) counts, and only within a quarter cell of its line of
    sight (floor seen through a gap just past its edge does not)."""
    mem = _memory()
    for k in range(2):
        mem.add(_cell_at(1.5), k * 33 * MS, height_m=np.array([1.0]))
    nearer = _along(0.0, [0.6, 1.0, 1.4])                # in front of it
    beside = _along(math.radians(15), [4.0, 5.0])        # another line of sight
    past_edge = _along(math.atan2(0.05, 1.5), [4.0])     # 5 cm beside its centre: still in its cell
    short_of_twice = _along(0.0, [1.6, 2.5, 3.1])        # beyond it, but less than twice as far
    for floor in (nearer, beside, past_edge, short_of_twice):
        for _ in range(3):
            assert mem.see_through(floor, POSE, CAM_M, 0.05) == 0
    assert len(mem.points_robot(POSE)) == 1
    assert mem.see_through(_along(0.0, [3.2]), POSE, CAM_M, 0.05) == 0      # twice as far and a cell more
    assert mem.see_through(_along(0.0, [3.2]), POSE, CAM_M, 0.05) == 1


def test_a_settled_wall_a_contact_and_a_thing_of_unknown_height_are_kept():
    mem = _memory()
    for k in range(8):                                   # seen in 8 frames: settled
        mem.add(_cell_at(1.0), k * 33 * MS, height_m=np.array([1.0]))
    mem.add(_cell_at(1.0, math.radians(20)), 0, certain=True, height_m=np.array([0.3]))
    for k in range(2):
        mem.add(_cell_at(1.0, math.radians(-20)), k * 33 * MS)
    floor = np.concatenate([_along(b, [3.0]) for b in (0.0, math.radians(20), math.radians(-20))])
    for _ in range(10):
        assert mem.see_through(floor, POSE, CAM_M, 0.05) == 0
    assert len(mem.points_robot(POSE)) == 3


def test_each_frame_takes_one_count_whatever_the_floor_points_behind():
    """Many floor points behind one cell in one frame are one frame's evidence."""
    mem = _memory()
    for k in range(4):
        mem.add(_cell_at(0.8), k * 33 * MS, height_m=np.array([0.6]))
    floor = _along(0.0, np.linspace(1.5, 3.0, 20))
    assert [mem.see_through(floor, POSE, CAM_M, 0.05) for _ in range(4)] == [0, 0, 0, 1]


def test_the_pose_turns_the_memory_into_the_robot_frame():
    """A cell remembered at odometry (3, 1) seen from (2, 1) facing +x: it lies straight ahead."""
    mem = _memory()
    for k in range(2):
        mem.add(np.array([[3.0, 1.0]]), k * 33 * MS, height_m=np.array([1.0]))
    pose = (2.0, 1.0, 0.0)
    assert mem.see_through(_along(math.radians(30), [3.0]), pose, CAM_M, 0.05) == 0   # not its line of sight
    assert mem.see_through(_along(0.0, [3.0]), pose, CAM_M, 0.05) == 0
    assert mem.see_through(_along(0.0, [3.0]), pose, CAM_M, 0.05) == 1
