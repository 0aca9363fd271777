"""Ground speed (seed 003): the low-pass, the floor geometry, known sub-pixel motion, slip
timing in samples, and frames that cannot be measured."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from hal.interfaces import Frame
from hal.settings import CameraSettings
from robotapp.perception.ground_speed import (FloorGeometry, GroundSpeedConfig, GroundSpeedEstimator,
                                              IIRFilter, butterworth_lowpass)
from robotapp.perception.ground_speed_sim import (DownwardRenderer, ForwardRenderer, SensorNoise,
                                                  ground_texture)

FPS = 30.0
DOWN = CameraSettings(width=320, height=240, fps=FPS, hfov_deg=62.0, mount_height_m=0.25,
                      pitch_down_deg=90.0, mount_x_m=0.10)
FORWARD = CameraSettings(width=320, height=240, fps=FPS, hfov_deg=62.0, mount_height_m=0.45,
                         pitch_down_deg=10.0, mount_x_m=0.10)


def frame(i: int, gray) -> Frame:
    return Frame(t_ns=int(round(i * 1e9 / FPS)), seq=i, gray=gray)


@pytest.fixture
def sand_renderer():
    # one per test: the sensor noise's generator runs on, so a module-wide renderer gave each
    # test noise that depended on which tests ran before it
    tex = ground_texture("coarse_sand", 512, DOWN.mount_height_m / DOWN.fy_px, seed=11)
    return DownwardRenderer(tex, DOWN.width, DOWN.height, noise=SensorNoise(seed=12))


def px_per_frame(speed_mps: float) -> float:
    return speed_mps * DOWN.fy_px / DOWN.mount_height_m / FPS   # seed 003 eq. 13 inverted


# ------------------------------------------------------------------ the filter

def test_butterworth_dc_gain_is_one_and_step_response_matches_lfilter():
    b, a = butterworth_lowpass(3, 3.0, FPS)
    f = IIRFilter(b, a)
    assert f.dc_gain == pytest.approx(1.0, abs=1e-12)
    x = np.r_[np.zeros(5), np.ones(60)]
    y = np.array([f.step(v)[0] for v in x])
    np.testing.assert_allclose(y, lfilter(b, a, x), atol=1e-12)
    step = y[5:]
    assert step[-1] == pytest.approx(1.0, abs=1e-3)
    # A 3rd-order Butterworth overshoots by about 8 %; it settles within 2 % in ~0.5 s at 3 Hz.
    assert 0.05 < step.max() - 1.0 < 0.11
    settled = np.flatnonzero(np.abs(step - 1.0) > 0.02).max() + 1
    assert settled <= 15
    # It does remove noise: white noise of unit variance comes out with far less.
    rng = np.random.default_rng(0)
    g = IIRFilter(b, a)
    out = np.array([g.step(v)[0] for v in rng.standard_normal(3000)])
    assert 0.05 < out[100:].std() < 0.5


def test_filter_starts_at_its_first_input_and_runs_channels_independently():
    b, a = butterworth_lowpass(3, 3.0, FPS)
    f = IIRFilter(b, a, channels=2)
    for _ in range(10):
        y = f.step([2.5, -1.0])
        np.testing.assert_allclose(y, [2.5, -1.0], atol=1e-12)


def test_group_delay_matches_the_lag_of_a_ramp():
    # Through a filter of unit DC gain a ramp comes out shifted by the group delay.
    b, a = butterworth_lowpass(3, 6.0, FPS)
    f = IIRFilter(b, a)
    x = np.arange(200.0)
    y = np.array([f.step(v)[0] for v in np.r_[np.zeros(1), x]])[1:]
    assert x[-1] - y[-1] == pytest.approx(f.group_delay_samples, rel=1e-6)
    assert 0.5 < f.group_delay_samples < 3.0


def test_cutoff_above_nyquist_is_refused():
    with pytest.raises(ValueError):
        butterworth_lowpass(3, 16.0, FPS)


# ------------------------------------------------------------------ geometry

def test_straight_down_camera_is_seed_eq_13():
    geo = FloorGeometry(DOWN)
    p = np.array([[160.0, 120.0], [160.0, 130.0], [175.0, 120.0]])
    g, ok = geo.to_floor(p)
    assert ok.all()
    z_over_f = DOWN.mount_height_m / DOWN.fx_px
    # Image down is robot backwards, image right is robot right.
    assert g[0, 0] - g[1, 0] == pytest.approx(10 * z_over_f, rel=1e-9)
    assert g[0, 1] - g[2, 1] == pytest.approx(15 * z_over_f, rel=1e-9)
    np.testing.assert_allclose(geo.to_image(g), p, atol=1e-9)


def test_forward_camera_floor_mask_lies_below_the_horizon():
    geo = FloorGeometry(FORWARD)
    mask = geo.floor_mask(2.5, 8)
    horizon_row = FORWARD.cy_px - FORWARD.fy_px * math.tan(math.radians(FORWARD.pitch_down_deg))
    rows = np.flatnonzero(mask.any(axis=1))
    assert rows.min() > horizon_row + 5
    assert rows.max() == FORWARD.height - 9
    g, ok = geo.to_floor(np.array([[160.0, horizon_row - 3]]))
    assert not ok[0]


# ------------------------------------------------------------------ known motion

def run(renderer, est, n, dx_pf, dy_pf, encoder=None):
    out = []
    for i in range(n):
        img = renderer.render(i * dx_pf, i * dy_pf, 0.5 * dx_pf, 0.5 * dy_pf)
        enc = encoder(i) if encoder else None
        out.append(est.update(frame(i, img), encoder_speed_mps=enc))
    return out


@pytest.mark.parametrize("speed_mps", [2.5e-3, 0.03, 0.5])
def test_known_subpixel_forward_motion_is_recovered(sand_renderer, speed_mps):
    # 0.09, 1.06 and 17.7 px per frame. Bound: every filtered sample after 1 s within 1 %,
    # their mean within 0.3 % (the bench measures ~0.1 % on this floor).
    est = GroundSpeedEstimator(DOWN, role="ground")
    out = run(sand_renderer, est, 60, 0.0, px_per_frame(speed_mps))
    steady = [g for g in out[30:] if g is not None]
    assert len(steady) >= 28
    v = np.array([g.speed_mps for g in steady])
    assert np.max(np.abs(v - speed_mps)) / speed_mps < 0.01
    assert abs(v.mean() - speed_mps) / speed_mps < 0.003
    assert np.max(np.abs([g.lateral_mps for g in steady])) < 0.01 * speed_mps
    assert min(g.n_features for g in steady) >= 8


def test_sideways_and_backward_motion_have_the_right_signs(sand_renderer):
    # Floor moving right in the image and up: the robot moves left and backwards.
    est = GroundSpeedEstimator(DOWN, role="ground")
    d = px_per_frame(0.02)
    out = run(sand_renderer, est, 45, 0.6 * d, -0.8 * d)
    g = out[-1]
    assert g.speed_mps == pytest.approx(-0.8 * 0.02, rel=0.01)
    assert g.lateral_mps == pytest.approx(0.6 * 0.02, rel=0.01)


def test_a_static_part_of_the_view_is_rejected(sand_renderer):
    # A quarter of the view does not move (say the robot's own bumper): the median gate
    # must keep it out of the average.
    est = GroundSpeedEstimator(DOWN, role="ground")
    d = px_per_frame(0.03)
    still = sand_renderer.render(40.0, 40.0, noisy=False)
    out = []
    for i in range(45):
        img = sand_renderer.render(0.0, i * d, 0.0, 0.5 * d, noisy=False)
        img[:, :80] = still[:, :80]
        img = sand_renderer.noise(img)
        out.append(est.update(frame(i, img)))
    v = np.array([g.speed_mps for g in out[30:] if g is not None])
    assert len(v) >= 10
    assert abs(v.mean() - 0.03) / 0.03 < 0.01


def test_forward_camera_through_the_homography():
    m_per_texel = 2.5e-3
    tex = ground_texture("coarse_sand", 512, m_per_texel, seed=3)
    rnd = ForwardRenderer(FORWARD, tex, m_per_texel, noise=SensorNoise(seed=4))
    est = GroundSpeedEstimator(FORWARD, role="forward")
    v = 0.8
    out = [est.update(frame(i, rnd.render(v * i / FPS, 0.0))) for i in range(40)]
    steady = np.array([g.speed_mps for g in out[30:] if g is not None])
    assert len(steady) >= 8
    assert abs(steady.mean() - v) / v < 0.01


# ------------------------------------------------------------------ slip

def test_twenty_percent_slip_is_flagged_within_fifteen_samples(sand_renderer):
    v = 0.3
    onset = 30
    est = GroundSpeedEstimator(DOWN, role="ground")
    out = run(sand_renderer, est, 60, 0.0, px_per_frame(v),
              encoder=lambda i: v * (1.2 if i >= onset else 1.0))
    assert not any(g.slipping for g in out[:onset] if g is not None)
    flagged = [i for i, g in enumerate(out) if g is not None and g.slipping]
    assert flagged, "slip never flagged"
    assert flagged[0] - onset <= 15          # 0.5 s at 30 fps
    g = out[-1]
    # Encoder 1.2 v over ground v: (1.2 - 1) / 1.2.
    assert g.slip_ratio == pytest.approx(0.2 / 1.2, abs=0.02)


def test_no_slip_judged_when_standing_still(sand_renderer):
    est = GroundSpeedEstimator(DOWN, role="ground")
    out = run(sand_renderer, est, 20, 0.0, 0.0, encoder=lambda i: 0.0)
    live = [g for g in out if g is not None]
    assert live and all(g.slip_ratio is None and not g.slipping for g in live)
    assert all(abs(g.speed_mps) < 1e-3 for g in live)


# ------------------------------------------------------------------ frames it cannot use

def test_bad_frames_give_none_and_the_estimator_recovers(sand_renderer):
    est = GroundSpeedEstimator(DOWN, role="ground")
    d = px_per_frame(0.03)
    results = []
    seq = 0
    for i in range(60):
        t_ns = int(round(i * 1e9 / FPS))
        if i == 10:
            f = None
        elif 11 <= i < 14:
            f = Frame(t_ns=t_ns, seq=i, gray=np.full((240, 320), 128, np.uint8))   # blank
        elif i == 14:
            f = Frame(t_ns=t_ns, seq=i, gray=np.zeros((10, 10), np.uint8))           # wrong size
        elif i == 15:
            f = Frame(t_ns=t_ns, seq=i, gray=np.zeros((240, 320), np.float32))       # wrong type
        elif i == 16:
            f = Frame(t_ns=t_ns, seq=seq, gray=sand_renderer.render(0, i * d))       # repeated seq
        else:
            f = Frame(t_ns=t_ns, seq=i, gray=sand_renderer.render(0, i * d, 0, 0.5 * d))
        if f is not None and i != 16:
            seq = f.seq
        results.append(est.update(f, encoder_speed_mps=0.03))
    assert all(r is None for r in results[10:17])
    assert est.frames_rejected >= 5
    tail = [r for r in results[45:] if r is not None]
    assert tail and abs(tail[-1].speed_mps - 0.03) / 0.03 < 0.01


@pytest.mark.parametrize("noise_dn", [0.5, 6.0])
def test_a_textureless_floor_never_measures(noise_dn):
    # Only sensor noise on a flat grey: at 0.5 DN the frame is too flat to try; at 6 DN
    # corners are found, but they do not move together from frame to frame.
    est = GroundSpeedEstimator(DOWN, role="ground")
    rng = np.random.default_rng(0)
    for i in range(30):
        img = np.clip(128 + rng.normal(0, noise_dn, (240, 320)), 0, 255).astype(np.uint8)
        assert est.update(frame(i, img), encoder_speed_mps=0.1) is None


def test_bad_settings_are_refused():
    with pytest.raises(ValueError):
        GroundSpeedEstimator(DOWN, role="sideways")
    with pytest.raises(ValueError):
        GroundSpeedConfig(window_px=14)
    up = CameraSettings(width=320, height=240, fps=FPS, pitch_down_deg=-30.0, mount_height_m=0.45)
    with pytest.raises(ValueError):
        GroundSpeedEstimator(up, role="forward")


# ------------------------------------------------------------------ changes of speed

def _track(v_of_t, sigma_m, n=40, fps=FPS, seed=0, drop=()):
    rng = np.random.default_rng(seed)
    t = np.array([i / fps for i in range(n) if i not in drop])
    x = np.cumsum(np.r_[0.0, [v_of_t(a) for a in t[1:]] * np.diff(t)])
    return np.column_stack((t, x + rng.normal(0, sigma_m, len(t)), rng.normal(0, sigma_m, len(t))))


def test_position_noise_is_measured_from_the_track_whatever_its_speed_and_gaps():
    from robotapp.perception.ground_speed import _position_noise
    arr = _track(lambda t: 0.02, 1e-5, n=200, drop=(50, 51, 120))
    assert _position_noise(arr) == pytest.approx(1e-5, rel=0.15)
    # one change of speed spoils a second difference or two, not the estimate
    arr = _track(lambda t: 0.02 if t < 3 else 0.05, 1e-5, n=200)
    assert _position_noise(arr) == pytest.approx(1e-5, rel=0.15)


def test_a_change_of_speed_is_found_where_it_happened_and_a_steady_track_has_none():
    from robotapp.perception.ground_speed import _change_point
    sigma = 2e-5
    steady = [_change_point(_track(lambda t: 0.0025, sigma, seed=s), sigma, 30.0) for s in range(20)]
    assert steady.count(None) >= 19
    arr = _track(lambda t: 0.0025 if t < 0.8 else 0.0068, sigma, n=30, seed=3)
    k = _change_point(arr, sigma, 30.0)
    assert k is not None and abs(arr[k, 0] - 0.8) <= 2 / FPS


def test_a_steady_speed_with_a_slow_wobble_has_no_change_and_a_step_on_it_is_still_found():
    """Tracked positions carry a sub-pixel bias that comes and goes with the motion's phase, a
    wobble the second differences (the white noise estimate) barely see: it is no change of
    speed (it was: a false break restarted the fit on a few positions, 6.6 % off)."""
    from robotapp.perception.ground_speed import _change_point
    sigma, period_s = 2e-5, 11 / FPS

    def wobbly(v_of_t, n, seed):
        arr = _track(v_of_t, sigma, n=n, seed=seed)
        phase = np.random.default_rng(seed).uniform(0, 2 * np.pi)
        arr[:, 1] += 3 * sigma * np.sin(2 * np.pi * arr[:, 0] / period_s + phase)
        return arr
    steady = [_change_point(wobbly(lambda t: 0.0025, 40, s), sigma, 30.0) for s in range(20)]
    assert steady.count(None) >= 19, steady
    for seed in range(5):
        arr = wobbly(lambda t: 0.0025 if t < 0.8 else 0.0068, 30, seed)
        k = _change_point(arr, sigma, 30.0)
        assert k is not None and abs(arr[k, 0] - 0.8) <= 2 / FPS + 1e-9, (seed, k)     # within two frames


def test_a_speed_step_restarts_the_fit_and_the_stated_latency_stays_after_it(sand_renderer):
    # 2.5 -> 6.8 mm/s (seed 003's two slowest speeds) at frame 45: within 0.3 s the estimate
    # is the new speed, and the time it says it stands for is after the step.
    est = GroundSpeedEstimator(DOWN, role="ground")
    v1, v2, step = 2.5e-3, 6.8e-3, 45
    y, out = 0.0, []
    for i in range(90):
        out.append(est.update(frame(i, sand_renderer.render(0.0, y))))
        y += px_per_frame(v1 if i + 1 < step else v2)
    t_step = (step - 1) / FPS
    late = [g for i, g in enumerate(out) if g is not None and i >= step + 9]
    assert len(late) >= 30
    v = np.array([g.speed_mps for g in late])
    assert np.max(np.abs(v - v2)) / v2 < 0.03
    assert all(g.t_ns / 1e9 - g.latency_s >= t_step - 1 / FPS for g in late)
    # before it, a second into the run at 0.09 px per frame: the mean is right
    before = np.array([g.speed_mps for g in out[30:step] if g is not None])
    assert abs(before.mean() - v1) / v1 < 0.03


def test_a_new_key_re_expresses_the_position_history_as_the_old_per_row_formula(sand_renderer):
    """_rekey turns every stored position into the new key's axes at once; each must be
    R^T (p - t) exactly as one position alone would give it (the slope window runs on it)."""
    est = GroundSpeedEstimator(DOWN)
    est.update(frame(0, sand_renderer.render(0.0, 0.0)))
    rng = np.random.default_rng(5)
    hist = [(0.1 * i, float(x), float(y)) for i, (x, y) in enumerate(rng.normal(0, 0.3, (40, 2)))]
    est._hist.clear()
    est._hist.extend(hist)
    t_vec, phi = np.array([0.031, -0.012]), 0.07
    img = est._prepare(frame(1, sand_renderer.render(0.01, 0.0)))
    est._rekey(img, frame(1, img).t_ns, t_vec, phi)
    c, s = math.cos(phi), math.sin(phi)
    tx, ty = map(float, t_vec)
    want = [(t, c * (x - tx) + s * (y - ty), c * (y - ty) - s * (x - tx)) for t, x, y in hist]
    assert list(est._hist) == want
    assert est._hist.maxlen == 256


def test_the_median_is_numpys_to_the_bit():
    from robotapp.perception.ground_speed import _median
    rng = np.random.default_rng(11)
    for n in list(range(1, 40)) + [135, 150, 256]:
        x = rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3)
        assert _median(x) == float(np.median(x))
        x2 = x.reshape(-1, 1) if n % 3 else x.reshape(-1, 3)
        assert _median(x2) == float(np.median(x2))       # all of a 2-D array, as np.median takes it
        x[rng.integers(n)] = np.nan
        assert math.isnan(_median(x))
    assert math.isnan(_median(np.zeros(0)))
