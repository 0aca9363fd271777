"""The C kernel and the NumPy reference must agree bit for bit on every input."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robotapp.flow import FlowCore, FlowParams, synth
from robotapp.flow.fullsearch import fullsearch

pytest.importorskip("robotapp.flow._flowcore", reason="C kernel not built")

FIELDS = ("x", "y", "u_q8", "v_q8", "quality", "candidates")


def assert_identical(params, prev, curr, points=None):
    a = FlowCore(params, backend="c").compute(prev, curr, points)
    b = FlowCore(params, backend="reference").compute(prev, curr, points)
    assert a.backend == "c" and b.backend == "reference"
    for k in FIELDS:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert a.candidates_mean == b.candidates_mean
    assert a.evaluations_mean == b.evaluations_mean
    assert a.n_tracked == b.n_tracked


@st.composite
def frame_pairs(draw):
    h = draw(st.integers(1, 40))
    w = draw(st.integers(1, 48))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["texture", "noise", "flat", "extreme"]))
    if kind == "texture" and h >= 2 and w >= 2:
        base = synth.texture(h, w, seed=seed % 1000)
        prev = synth.to_u8(base, 2.0, rng)
        tx, ty = draw(st.floats(-6, 6)), draw(st.floats(-6, 6))
        curr = synth.to_u8(synth.translate(base, tx, ty), 2.0, rng)
    elif kind == "flat":
        prev = np.full((h, w), draw(st.integers(0, 255)), np.uint8)
        curr = np.full((h, w), draw(st.integers(0, 255)), np.uint8)
    elif kind == "extreme":  # saturated 0/255 images stress the integer ranges
        prev = (rng.integers(0, 2, (h, w)) * 255).astype(np.uint8)
        curr = (rng.integers(0, 2, (h, w)) * 255).astype(np.uint8)
    else:
        prev = rng.integers(0, 256, (h, w), dtype=np.uint8)
        dx, dy = draw(st.integers(-4, 4)), draw(st.integers(-4, 4))
        curr = np.roll(prev, (dy, dx), axis=(0, 1))
        curr = np.clip(curr.astype(int) + rng.integers(-3, 4, (h, w)), 0, 255).astype(np.uint8)
    return prev, curr


params_st = st.builds(
    FlowParams,
    search_radius=st.integers(1, 5),
    patch_radius=st.integers(0, 3),
    levels=st.integers(1, 4),
    min_gradient=st.integers(0, 120),
    max_points=st.integers(1, 80),
    cell_px=st.integers(0, 7),
    refine_radius=st.integers(1, 5),
    refine_iters=st.integers(0, 4),
    grid_cell_px=st.integers(0, 9),
    coarse_refine_iters=st.integers(0, 3),
)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pair=frame_pairs(), params=params_st, data=st.data())
def test_c_equals_reference_on_random_inputs(pair, params, data):
    prev, curr = pair
    h, w = prev.shape
    points = None
    if data.draw(st.booleans(), label="caller points"):
        n = data.draw(st.integers(0, 30), label="n points")
        # half of them on the border rows and columns, where every window is clamped
        xs = data.draw(st.lists(st.sampled_from(sorted({0, w - 1, *range(w)})), min_size=n, max_size=n))
        ys = data.draw(st.lists(st.sampled_from(sorted({0, h - 1, *range(h)})), min_size=n, max_size=n))
        points = np.array(list(zip(xs, ys)), dtype=np.int64).reshape(-1, 2)
    assert_identical(params, prev, curr, points)


@pytest.mark.parametrize("size", [(480, 640), (240, 320), (61, 97)])  # VGA: the robot's largest frame
@pytest.mark.parametrize("motion", [(0.35, -0.2), (6.2, -3.9)])
def test_c_equals_reference_on_camera_sized_frames(size, motion):
    h, w = size
    base = synth.texture(h, w, seed=11)
    rng = np.random.default_rng(5)
    prev = synth.to_u8(base, 2.0, rng)
    curr = synth.to_u8(synth.translate(base, *motion), 2.0, rng)
    assert_identical(FlowParams(), prev, curr)
    assert_identical(FlowParams(levels=2, refine_radius=3, max_points=2000), prev, curr)


@settings(max_examples=60, deadline=None)
@given(pair=frame_pairs(), radius=st.integers(0, 4), patch=st.integers(0, 2), data=st.data())
def test_fullsearch_c_equals_reference(pair, radius, patch, data):
    prev, curr = pair
    h, w = prev.shape
    n = data.draw(st.integers(0, 20))
    xs = np.array(data.draw(st.lists(st.integers(0, w - 1), min_size=n, max_size=n)), np.int64)
    ys = np.array(data.draw(st.lists(st.integers(0, h - 1), min_size=n, max_size=n)), np.int64)
    uc, vc = fullsearch(prev, curr, xs, ys, radius, patch, backend="c")
    ur, vr = fullsearch(prev, curr, xs, ys, radius, patch, backend="reference")
    np.testing.assert_array_equal(uc, ur)
    np.testing.assert_array_equal(vc, vr)


# Widths on both sides of the kernel's 32-pixel row chunks (smoothing, halving) at every
# level: 33-35 and 65-69 px at level 0, 66-70 and 130-140 px reach them at levels 1 and 2.
# A pixel per cell at every level, so every smoothed pixel reaches some output.
@pytest.mark.parametrize("size", [(40, 33), (40, 34), (37, 35), (45, 66), (41, 67), (36, 69),
                                  (50, 133), (44, 140), (23, 257)])
def test_c_equals_reference_across_row_chunk_widths(size):
    h, w = size
    base = synth.texture(h, w, seed=3)
    rng = np.random.default_rng(7)
    prev = synth.to_u8(base, 2.0, rng)
    curr = synth.to_u8(synth.translate(base, 1.3, -0.7), 2.0, rng)
    dense = FlowParams(levels=3, min_gradient=0, max_points=1 << 16, cell_px=1, grid_cell_px=1,
                       refine_radius=2)
    assert_identical(dense, prev, curr)


# The selection's cell maxima go 32 columns at a time over the interior (w - 2 x margin
# columns; margin 3 here): interiors of 31 to 33 and 63 to 65 px, with cells that straddle
# the chunks (5 px) and a pixel per cell (1 px), strongest-pixel ties included ("flat").
@pytest.mark.parametrize("w", [37, 38, 39, 69, 70, 71])
@pytest.mark.parametrize("cell", [1, 5])
@pytest.mark.parametrize("kind", ["texture", "flat"])
def test_c_equals_reference_across_selection_chunk_widths(w, cell, kind):
    h = 29
    base = synth.texture(h, w, seed=w)
    rng = np.random.default_rng(cell)
    prev = synth.to_u8(base, 2.0, rng)
    if kind == "flat":  # two grey levels: many cells whose strongest pixels tie
        prev = np.where(prev > 128, 200, 40).astype(np.uint8)
    curr = synth.to_u8(synth.translate(base, -0.8, 1.4), 2.0, rng)
    params = FlowParams(levels=2, min_gradient=0, max_points=1 << 16, cell_px=cell,
                        grid_cell_px=3, refine_radius=2)
    assert_identical(params, prev, curr)


# The cell maxima keep a cell's strength and row in one int16 key for cells of up to 64
# rows (the row in 1 to 6 bits) and apart for larger ones: cells on both sides of each
# bit boundary and of the 64-row limit, for the selection (cell_px) and the coarse grids
# (grid_cell_px), with ties between the strongest pixels ("flat"), the largest strengths
# (0/255 blocks: |Ex| + |Ey| up to 510 fills the key's top bits) and plain texture.
@pytest.mark.parametrize("cell", [2, 3, 4, 5, 33, 64, 65, 100])
@pytest.mark.parametrize("kind", ["texture", "flat", "saturated"])
def test_c_equals_reference_across_cell_key_widths(cell, kind):
    h, w = 150, 210
    base = synth.texture(h, w, seed=cell)
    rng = np.random.default_rng(cell)
    prev = synth.to_u8(base, 2.0, rng)
    if kind == "flat":
        prev = np.where(prev > 128, 200, 40).astype(np.uint8)
    if kind == "saturated":
        blocks = rng.integers(0, 2, (h // 2 + 1, w // 2 + 1)) * 255
        prev = np.kron(blocks, np.ones((2, 2)))[:h, :w].astype(np.uint8)
    curr = synth.to_u8(synth.translate(base, 1.6, -0.9), 2.0, rng)
    params = FlowParams(levels=2, min_gradient=0, max_points=1 << 16, cell_px=cell,
                        grid_cell_px=cell, refine_radius=2)
    assert_identical(params, prev, curr)


# The eq. 4 candidates are counted 8 lines at a time in int16 lanes: the largest search
# radius (31 lines, four chunks) with saturated 0/255 frames, which give the largest
# gradients and temporal differences, and so the largest |c| = |Ex u + Ey v + Et|.
@pytest.mark.parametrize("radius", [7, 8, 15])
@pytest.mark.parametrize("seed", [0, 1])
def test_c_equals_reference_at_large_search_radii(radius, seed):
    rng = np.random.default_rng(seed)
    prev = (rng.integers(0, 2, (48, 56)) * 255).astype(np.uint8)
    curr = (rng.integers(0, 2, (48, 56)) * 255).astype(np.uint8)
    params = FlowParams(search_radius=radius, levels=1, min_gradient=0, max_points=200)
    assert_identical(params, prev, curr)
    base = synth.texture(48, 56, seed=seed)
    prev = synth.to_u8(base, 2.0, rng)
    curr = synth.to_u8(synth.translate(base, 5.5, -4.5), 2.0, rng)
    assert_identical(FlowParams(search_radius=radius, levels=2, min_gradient=0, max_points=200), prev, curr)
