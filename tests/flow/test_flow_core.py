"""Behaviour of the flow core: exact shifts, sub-pixel accuracy, the candidate bound,
parameters, inputs and the fallback to the reference."""
import dataclasses
import logging

import numpy as np
import pytest

import robotapp.flow.core as core_mod
from robotapp.flow import FlowCore, FlowParams, FlowResult, reference, synth

BACKENDS = ["reference"]
try:
    import robotapp.flow._flowcore  # noqa: F401

    BACKENDS.insert(0, "c")
except ImportError:
    pass


@pytest.fixture(scope="module")
def base():
    return synth.texture(96, 128, seed=3)


def interior(f, h, w, margin):
    return (f.x >= margin) & (f.x < w - margin) & (f.y >= margin) & (f.y < h - margin)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shift", [(1, 0), (0, -2), (3, -1), (-5, 4), (7, 2)])
def test_exact_integer_shift_is_found_exactly(base, backend, shift):
    dx, dy = shift
    prev = synth.to_u8(base, 0.0, None)
    curr = np.roll(prev, (dy, dx), axis=(0, 1))
    f = FlowCore(FlowParams(), backend=backend).compute(prev, curr)
    # away from the border (where the rolled-in content differs) every vector is exact
    m = interior(f, *prev.shape, margin=abs(dx) + abs(dy) + 6)
    assert m.sum() > 200
    np.testing.assert_array_equal(f.u_q8[m], 256 * dx)
    np.testing.assert_array_equal(f.v_q8[m], 256 * dy)


# Bound stated in the README: noise-free sub-pixel translations, default setting.
SUBPIXEL_MEAN_EPE_PX = 0.04
SUBPIXEL_P95_EPE_PX = 0.08


@pytest.mark.parametrize("shift", [(0.25, 0.0), (0.35, -0.2), (0.5, 0.5), (1.6, 0.9), (-2.3, 1.2)])
def test_subpixel_translation_within_bound(base, shift):
    prev = synth.to_u8(base, 0.0, None)
    curr = synth.to_u8(synth.translate(base, *shift), 0.0, None)
    f = FlowCore(FlowParams(), backend=BACKENDS[0]).compute(prev, curr)
    m = interior(f, *prev.shape, margin=6)
    epe = np.hypot(f.u[m] - shift[0], f.v[m] - shift[1])
    assert epe.mean() <= SUBPIXEL_MEAN_EPE_PX
    assert np.percentile(epe, 95) <= SUBPIXEL_P95_EPE_PX


def test_large_motion_is_found_through_the_pyramid():
    b = synth.texture(240, 320, seed=8)
    rng = np.random.default_rng(1)
    prev = synth.to_u8(b, 2.0, rng)
    curr = synth.to_u8(synth.translate(b, 6.2, -3.9), 2.0, rng)
    f = FlowCore(FlowParams(), backend=BACKENDS[0]).compute(prev, curr)
    m = interior(f, 240, 320, margin=12)
    epe = np.hypot(f.u[m] - 6.2, f.v[m] + 3.9)
    assert np.median(epe) < 0.1
    assert (epe < 0.5).mean() > 0.95
    # one level cannot reach 6 px with N = 3: the pyramid is what finds it
    f1 = FlowCore(FlowParams(levels=1), backend=BACKENDS[0]).compute(prev, curr)
    assert (np.hypot(f1.u - 6.2, f1.v + 3.9) < 0.5).mean() < 0.5


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_candidate_count_bound(n):
    b = synth.texture(120, 160, seed=4)
    rng = np.random.default_rng(2)
    prev = synth.to_u8(b, 2.0, rng)
    curr = synth.to_u8(synth.translate(b, 1.3, -0.7), 2.0, rng)
    f = FlowCore(FlowParams(search_radius=n), backend=BACKENDS[0]).compute(prev, curr)
    assert len(f) > 100
    assert f.candidates.min() >= 1
    assert f.candidates.max() <= 2 * (2 * n + 1)
    if n == 3:
        assert f.candidates_mean <= 14
    assert f.candidates_mean < (2 * n + 1) ** 2 / 2  # far fewer than the full search


def test_candidate_mask_follows_the_constraint_line():
    # Ex = 2, Ey = 0, Et = -3: the line u = 1.5, so each row marks u = 2 (tie -> later)
    m = reference.candidate_mask(np.array([2]), np.array([0]), np.array([-3]), 3)[0]
    assert m.sum() == 7
    assert np.all(m[:, 3 + 2])
    # a line outside the grid (c > 0 everywhere): the least |c| point alone
    m = reference.candidate_mask(np.array([1]), np.array([1]), np.array([100]), 3)[0]
    assert m.sum() == 1 and m[0, 0]


def test_parabola_q8():
    # symmetric costs: vertex at 0; costs 4, 1, 0 (c0 not the minimum): clamped to +1/2 px
    assert reference.parabola_q8(np.array([5]), np.array([1]), np.array([5]))[0] == 0
    assert reference.parabola_q8(np.array([4]), np.array([1]), np.array([0]))[0] == 128
    # (cm - cp) / (2 (cm - 2c0 + cp)) = 4 / 16 = 1/4 px = 64 in Q8
    assert reference.parabola_q8(np.array([8]), np.array([2]), np.array([4]))[0] == 64


@pytest.mark.parametrize("backend", BACKENDS)
def test_caller_points_and_quality_threshold(base, backend):
    rng = np.random.default_rng(3)
    prev = synth.to_u8(base, 2.0, rng)
    curr = synth.to_u8(synth.translate(base, 0.8, 0.4), 2.0, rng)
    pts = np.array([[0, 0], [127, 95], [64, 48], [5, 90], [64, 48]])
    f = FlowCore(FlowParams(), backend=backend).compute(prev, curr, points=pts)
    np.testing.assert_array_equal(f.x, pts[:, 0])
    np.testing.assert_array_equal(f.y, pts[:, 1])
    assert f.u_q8[2] == f.u_q8[4] and f.v_q8[2] == f.v_q8[4]
    np.testing.assert_array_equal(f.u, (f.u_q8 / 256).astype(np.float32))
    assert f.u.dtype == np.float32 and f.v.dtype == np.float32
    full = FlowCore(FlowParams(), backend=backend).compute(prev, curr)
    cut = int(np.median(full.quality))
    g = FlowCore(FlowParams(min_quality=cut), backend=backend).compute(prev, curr)
    assert g.n_tracked == len(full) and 0 < len(g) < len(full)
    assert g.quality.min() >= cut
    keep = full.quality >= cut
    np.testing.assert_array_equal(g.u_q8, full.u_q8[keep])


def test_quality_is_higher_where_the_match_is_right(base):
    rng = np.random.default_rng(4)
    prev = synth.to_u8(base, 2.0, rng)
    curr = synth.to_u8(synth.translate(base, 1.0, 0.5), 2.0, rng)
    f = FlowCore(FlowParams(), backend=BACKENDS[0]).compute(prev, curr)
    unrelated = synth.to_u8(synth.texture(96, 128, seed=99), 2.0, rng)
    g = FlowCore(FlowParams(), backend=BACKENDS[0]).compute(prev, unrelated)
    assert np.median(f.quality) > 4 * np.median(g.quality)


def test_selection_is_bounded_and_spread(base):
    prev = synth.to_u8(base, 0.0, None)
    for max_points in (1, 50, 400):
        f = FlowCore(FlowParams(max_points=max_points), backend=BACKENDS[0]).compute(prev, prev)
        assert 0 < len(f) <= max_points
    f = FlowCore(FlowParams(max_points=100), backend=BACKENDS[0]).compute(prev, prev)
    # spread: every quarter of the frame holds some points
    for qx in (f.x < 64, f.x >= 64):
        for qy in (f.y < 48, f.y >= 48):
            assert (qx & qy).sum() >= 10
    # a flat frame has no gradient: nothing passes min_gradient
    flat = np.full((96, 128), 90, np.uint8)
    assert len(FlowCore(FlowParams(), backend=BACKENDS[0]).compute(flat, flat)) == 0


def test_params_defaults_and_validation():
    p = FlowParams()
    assert (p.search_radius, p.patch_radius) == (3, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.levels = 5  # type: ignore[misc]
    bad = [dict(search_radius=0), dict(search_radius=16), dict(patch_radius=-1),
           dict(levels=0), dict(min_gradient=511), dict(max_points=0), dict(refine_radius=0),
           dict(refine_iters=-1), dict(min_quality=-1), dict(cell_px=-2),
           dict(grid_cell_px=-1), dict(levels=True), dict(search_radius=2.5),
           dict(max_points="600")]
    for kw in bad:
        with pytest.raises(ValueError, match=next(iter(kw))):
            FlowParams(**kw)


def test_compute_rejects_bad_inputs():
    core = FlowCore(FlowParams(), backend="reference")
    a = np.zeros((20, 30), np.uint8)
    with pytest.raises(ValueError, match="uint8"):
        core.compute(a.astype(np.float32), a)
    with pytest.raises(ValueError, match="size"):
        core.compute(a, np.zeros((20, 31), np.uint8))
    with pytest.raises(ValueError, match="inside"):
        core.compute(a, a, points=np.array([[30, 0]]))
    with pytest.raises(ValueError, match="points"):
        core.compute(a, a, points=np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="backend"):
        FlowCore(FlowParams(), backend="gpu")
    tall = np.zeros((32768, 1), np.uint8)   # the C kernel keeps rows in 16 bits
    with pytest.raises(ValueError, match="32767"):
        core.compute(tall, tall)


def test_falls_back_to_reference_with_one_warning(monkeypatch, caplog):
    def missing():
        raise ImportError("No module named 'robotapp.flow._flowcore'")

    monkeypatch.setattr(core_mod, "_load_c", missing)
    with caplog.at_level(logging.WARNING, logger="robotapp.flow.core"):
        core = FlowCore(FlowParams(), backend="auto")
        assert core.backend == "reference"
        b = synth.to_u8(synth.texture(48, 64, seed=1), 0.0, None)
        for _ in range(3):  # the warning is per core, not per frame
            f = core.compute(b, np.roll(b, 1, axis=1))
    assert isinstance(f, FlowResult) and f.backend == "reference" and len(f) > 0
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "reference" in warnings[0].getMessage()
    with pytest.raises(ImportError):
        FlowCore(FlowParams(), backend="c")


@pytest.mark.skipif("c" not in BACKENDS, reason="C kernel not built")
def test_auto_uses_the_c_kernel_when_built(caplog):
    with caplog.at_level(logging.WARNING):
        assert FlowCore().backend == "c"
    assert not caplog.records


@pytest.mark.skipif("c" not in BACKENDS, reason="C kernel not built")
def test_kernel_built_from_older_source_still_runs_with_one_warning(monkeypatch, caplog):
    # An installed kernel older than core.py (API 1: compute returns the count only, no
    # API_VERSION) gives the same result through the old path, and one warning per core.
    import types

    import robotapp.flow._flowcore as kernel

    def compute_api1(*args):
        res = kernel.compute(*args)
        return res if isinstance(res, int) else res[0]

    old = types.SimpleNamespace(compute=compute_api1, fullsearch=kernel.fullsearch)
    monkeypatch.setattr(core_mod, "_load_c", lambda: old)
    b = synth.to_u8(synth.texture(60, 80, seed=2), 2.0, np.random.default_rng(0))
    c = np.roll(b, (1, -2), axis=(0, 1))
    with caplog.at_level(logging.WARNING, logger="robotapp.flow.core"):
        core = FlowCore(FlowParams(), backend="auto")
        fs = [core.compute(b, c) for _ in range(3)]
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "older source" in warnings[0].getMessage()
    monkeypatch.undo()
    new = FlowCore(FlowParams(), backend="c").compute(b, c)
    for f in fs:
        assert f.backend == "c"
        for k in ("x", "y", "u_q8", "v_q8", "quality", "candidates"):
            np.testing.assert_array_equal(getattr(f, k), getattr(new, k))
        assert (f.candidates_mean, f.evaluations_mean, f.n_tracked) == (
            new.candidates_mean, new.evaluations_mean, new.n_tracked)
