"""Speed over the ground from a camera (seed 003), and wheel slip against the encoders.

Seed 003 looks straight down at the ground, picks n "good features to track" (Shi-Tomasi),
tracks them with Lucas-Kanade windows (width 15 was its best), averages their flow d over
the n windows, turns it into a speed with V = Z v / f (its eq. 13, v = d * frame rate) and
smooths that with a 3rd-order IIR low-pass filter. This module does the same, generalised:

- One camera model for both roles. Every tracked point is back-projected through the
  (undistorted) pinhole model onto the floor plane z = 0, using the mount height, pitch and
  position of the camera. For a camera looking straight down this *is* eq. 13
  (dX = Z dx / f); for the forward camera it is the ground-plane homography, and only the
  floor region below the horizon (and nearer than `max_range_m`) is used.
- Tracking against a key frame, not frame to frame: the points found in a key frame are
  tracked into every later frame (pyramidal LK, seeded with the predicted motion) until the
  median image displacement exceeds `rekey_px`. Each frame then gives the robot's
  displacement since the key frame directly, so errors do not accumulate, and at 2.5 mm/s
  (about 0.1 px per frame at 250 mm) the displacement grows to several pixels before it is
  differenced.
- The raw speed is the least-squares slope of the robot's position over a sliding window
  that grows until the positions span `slope_span_px` of image motion (capped at
  `slope_max_s`): a few frames at walking speed, up to 1.5 s at a crawl, where the
  sub-pixel tracking bias (periodic in the image motion) needs pixels of travel to average
  out. A change of speed bends the position track: each frame the window is tested for the
  one break that explains the positions better than a line does (two lines joined at the
  break, against the position noise measured from the track's own second differences; a
  chi-squared test). From a break on, the speed is the slope of the positions after it,
  and the low-pass restarts there: seed 003's filter is for steady state, and its memory of
  the old speed would otherwise outlast the step.
- The n windows are combined robustly: a consensus gate (RANSAC over 2-point rigid motions
  of the floor; 1-point translations when a gyro rate is given) throws out points that do
  not move with the floor (people, the robot's own parts, bad tracks), a second gate at 4x
  the inliers' robust (median) spread follows, then an inverse-variance weighted rigid fit
  (rotation + translation in the floor plane) gives the displacement. Too few or too loosely
  agreeing inliers (sensor noise on a blank floor) give no measurement at all.
- The 3rd-order Butterworth low-pass (scipy.signal.butter, cutoff `cutoff_hz`, default 6 Hz
  at 30 fps: about 50 ms of delay) runs per sample as a difference equation. The encoder speed passes through an
  identical filter, so the slip ratio compares signals with the same lag. The time each raw
  speed stands for (the middle of its fit window) goes through the same filter too: the
  output is the same weighted mean of those times as of the speeds, so the stated latency
  is right through steps, restarts and windows of any length.

Conventions: robot frame REP 103 (x forward, y left). A camera pitched down by 90 degrees
has the top of its image towards the front of the robot and image x to the robot's right:
driving forward moves the floor towards the image bottom.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from hal.interfaces import Frame
from hal.schema import setting
from hal.settings import CameraSettings, camera_info


@dataclass(frozen=True)
class GroundSpeedConfig:
    window_px: int = setting(15, ge=3, le=61, doc="Lucas-Kanade window width, odd (seed 003: 15)")
    n_windows: int = setting(150, ge=4, le=1000, doc="features tracked per key frame (seed 003: 20)")
    pyramid_levels: int = setting(3, ge=0, le=6, doc="LK pyramid levels above the full image")
    min_features: int = setting(8, ge=3, doc="fewer inliers than this: no measurement")
    feature_quality: float = setting(0.005, gt=0, lt=1, doc="Shi-Tomasi quality level")
    min_feature_distance_px: float = setting(6.0, gt=0)
    border_px: int = setting(12, ge=0, doc="features this close to the image edge are not used")
    blur_sigma_px: float = setting(1.3, ge=0, le=5, doc="Gaussian pre-blur; damps the bias of bilinear interpolation on pixel-scale grain")
    min_image_std: float = setting(2.0, ge=0, doc="a frame flatter than this (grey levels) is not measured")
    gate_min_px: float = setting(0.05, gt=0, doc="smallest outlier gate, in image pixels")
    ransac_px: float = setting(0.3, gt=0, doc="consensus threshold of the first outlier gate, image px")
    max_residual_px: float = setting(0.5, gt=0, doc="inliers spread wider than this about the fit: no measurement")
    min_inlier_fraction: float = setting(0.3, gt=0, le=1, doc="fewer of the tracked points agreeing: no measurement")
    gyro_key_max_s: float = setting(0.5, gt=0, doc="key frame older than this: the gyro's integrated yaw no longer seeds the outlier gate")
    rekey_px: float = setting(10.0, gt=0, doc="median image motion since the key frame that starts a new one")
    key_max_age_s: float = setting(3.0, gt=0, doc="a key frame older than this is replaced")
    slope_span_px: float = setting(8.0, gt=0, doc="image motion the speed-fit window must span")
    slope_max_s: float = setting(1.5, gt=0, doc="longest speed-fit window (bounds the lag at a crawl)")
    change_chi2: float = setting(30.0, gt=0, doc="a bend in the position track that explains this much more of it than "
                                                 "one line (chi-squared, 2 dof): the speed changed there")
    position_noise_min_px: float = setting(0.004, gt=0, doc="floor of the position noise the change test assumes, image px")
    max_range_m: float = setting(2.5, gt=0, doc="floor farther than this from the camera is not used")
    cutoff_hz: float = setting(6.0, gt=0, doc="cutoff of the 3rd-order Butterworth low-pass")
    filter_order: int = setting(3, ge=1, le=8, doc="order of the low-pass (seed 003: 3)")
    reset_after_s: float = setting(0.5, gt=0, doc="no measurement this long: forget the filter state")
    slip_ratio: float = setting(0.10, gt=0, lt=1, doc="|encoder - ground| / |encoder| that is slip")
    slip_samples: int = setting(5, ge=1, doc="consecutive samples over slip_ratio that raise the flag")
    slip_min_speed_mps: float = setting(0.05, gt=0, doc="below this encoder speed slip is not judged")

    def __post_init__(self):
        if self.window_px % 2 == 0:
            raise ValueError(f"window_px must be odd, got {self.window_px}")


@dataclass(frozen=True, slots=True)
class GroundSpeed:
    t_ns: int                       # capture time of the frame this estimate ends at
    speed_mps: float                # forward (robot x), signed, low-pass filtered
    lateral_mps: float              # leftward (robot y), filtered
    raw_speed_mps: float            # before the low-pass: the windowed slope
    raw_lateral_mps: float
    n_features: int                 # inlier windows that went into this estimate
    quality: float                  # 0..1: inlier count vs n_windows, times the inlier fraction
    residual_px: float              # robust spread of the inliers about the fit, image px
    latency_s: float = 0.0          # how far the filtered speed lags t_ns: the low-pass's
                                    # delay plus half the fit window (compare it with the truth
                                    # at t_ns - latency when the speed is changing)
    encoder_speed_mps: float | None = None   # the encoder speed through the same low-pass
    slip_ratio: float | None = None # (encoder - ground) / |encoder|; + wheels spin, - they skid
    slipping: bool = False


# ------------------------------------------------------------------ the low-pass filter

def butterworth_lowpass(order: int, cutoff_hz: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of a digital Butterworth low-pass, a[0] == 1."""
    from scipy.signal import butter  # only the design needs scipy; the filter runs without it
    if not 0 < cutoff_hz < fs_hz / 2:
        raise ValueError(f"cutoff {cutoff_hz} Hz must lie in (0, {fs_hz / 2}) for fs = {fs_hz} Hz")
    b, a = butter(order, cutoff_hz, btype="low", fs=fs_hz)
    return np.asarray(b, float) / a[0], np.asarray(a, float) / a[0]


class IIRFilter:
    """y[n] = sum b[k] x[n-k] - sum_{k>=1} a[k] y[n-k], one sample at a time (transposed
    direct form II), on a vector of independent channels. The first sample sets the state to
    the steady state of a constant input, so the output starts at the input, not at zero."""

    def __init__(self, b, a, channels: int = 1):
        b = np.asarray(b, float)
        a = np.asarray(a, float)
        n = max(len(a), len(b))
        self.b = np.pad(b, (0, n - len(b))) / a[0]
        self.a = np.pad(a, (0, n - len(a))) / a[0]
        self.channels = channels
        self._z: np.ndarray | None = None

    @property
    def dc_gain(self) -> float:
        return float(self.b.sum() / self.a.sum())

    @property
    def group_delay_samples(self) -> float:
        """Delay of slow signals through the filter: d/dw of the phase at w = 0."""
        k = np.arange(len(self.a))
        return float((k * self.b).sum() / self.b.sum() - (k * self.a).sum() / self.a.sum())

    def reset(self) -> None:
        self._z = None

    @property
    def primed(self) -> bool:
        return self._z is not None

    def step(self, x) -> np.ndarray:
        x = np.asarray(x, float).reshape(self.channels)
        b, a = self.b, self.a
        n = len(a) - 1
        if self._z is None:
            # Steady state of a constant input x with output y = dc_gain * x.
            y0 = self.dc_gain * x
            z = np.zeros((n, self.channels))
            acc = np.zeros(self.channels)
            for i in range(n - 1, -1, -1):
                acc = acc + b[i + 1] * x - a[i + 1] * y0
                z[i] = acc
            self._z = z
        z = self._z
        y = b[0] * x + (z[0] if n else 0.0)
        for i in range(n - 1):
            z[i] = b[i + 1] * x + z[i + 1] - a[i + 1] * y
        if n:
            z[n - 1] = b[n] * x - a[n] * y
        return y


# ------------------------------------------------------------------ camera and floor

class FloorGeometry:
    """Pinhole camera on the robot, pitched down, over the floor plane z = 0."""

    def __init__(self, s: CameraSettings):
        self.info = camera_info(s)
        self.K = self.info.camera_matrix()
        self.dist = np.asarray(s.distortion, float)
        self.has_distortion = bool(np.any(self.dist != 0))
        th = math.radians(s.pitch_down_deg)
        c, sn = math.cos(th), math.sin(th)
        # Columns: the camera's x (image right), y (image down), z (optical axis) in the robot frame.
        self.R_rc = np.array([[0.0, -sn, c],
                              [-1.0, 0.0, 0.0],
                              [0.0, -c, -sn]])
        self.C = np.array([s.mount_x_m, s.mount_y_m, s.mount_height_m])
        self.height_m = s.mount_height_m

    def normalized(self, pts_px: np.ndarray) -> np.ndarray:
        pts = np.asarray(pts_px, np.float64).reshape(-1, 2)
        if self.has_distortion:
            return cv2.undistortPoints(pts.reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)
        return np.column_stack(((pts[:, 0] - self.info.cx) / self.info.fx,
                                (pts[:, 1] - self.info.cy) / self.info.fy))

    def to_floor(self, pts_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Floor points (N, 2) in the robot frame and a mask of rays that hit the floor ahead."""
        n = self.normalized(pts_px)
        d = np.column_stack((n, np.ones(len(n)))) @ self.R_rc.T
        down = d[:, 2] < -1e-9
        lam = np.where(down, -self.C[2] / np.where(down, d[:, 2], -1.0), np.nan)
        g = self.C[None, :2] + lam[:, None] * d[:, :2]
        return g, down

    def to_image(self, floor_xy: np.ndarray) -> np.ndarray:
        g = np.column_stack((floor_xy, np.zeros(len(floor_xy))))
        pc = (g - self.C) @ self.R_rc          # camera coordinates
        if self.has_distortion:
            rvec = np.zeros(3)
            out, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), rvec, rvec, self.K, self.dist)
            return out.reshape(-1, 2)
        z = np.where(pc[:, 2] > 1e-9, pc[:, 2], np.nan)
        return np.column_stack((self.info.fx * pc[:, 0] / z + self.info.cx,
                                self.info.fy * pc[:, 1] / z + self.info.cy))

    def metres_per_px(self, pts_px: np.ndarray) -> np.ndarray:
        """Largest singular value of d(floor)/d(pixel) at each point: how far a one-pixel
        tracking error moves the floor point (its standard deviation scales with this)."""
        return self.floor_and_metres_per_px(pts_px)[2]

    def floor_and_metres_per_px(self, pts_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """to_floor and metres_per_px of the same points, sharing the floor points."""
        pts = np.asarray(pts_px, np.float64).reshape(-1, 2)
        g0, down = self.to_floor(pts)
        gx, _ = self.to_floor(pts + (0.5, 0.0))
        gy, _ = self.to_floor(pts + (0.0, 0.5))
        J = np.stack(((gx - g0) * 2, (gy - g0) * 2), axis=2)   # (N, 2, 2)
        bad = ~np.isfinite(J).all(axis=(1, 2))
        J[bad] = 0.0
        out = np.linalg.norm(J.reshape(-1, 4), axis=1) / math.sqrt(2) * np.sqrt(1 + _anisotropy(J))
        out[bad] = np.nan
        return g0, down, out

    def floor_mask(self, max_range_m: float, border_px: int) -> np.ndarray:
        h, w = self.info.height, self.info.width
        ys, xs = np.mgrid[0:h, 0:w]
        pts = np.column_stack((xs.ravel(), ys.ravel())).astype(np.float64)
        g, down = self.to_floor(pts)
        rng = np.hypot(g[:, 0] - self.C[0], g[:, 1] - self.C[1])
        ok = down & (rng <= max_range_m)
        mask = ok.reshape(h, w).astype(np.uint8) * 255
        if border_px:
            mask[:border_px] = 0
            mask[-border_px:] = 0
            mask[:, :border_px] = 0
            mask[:, -border_px:] = 0
        return mask


def _anisotropy(J: np.ndarray) -> np.ndarray:
    # (s_max^2 - s_min^2) / (s_max^2 + s_min^2): turns the Frobenius norm into s_max.
    fro2 = np.einsum("nij,nij->n", J, J)
    det = np.abs(np.linalg.det(J))
    disc = np.sqrt(np.clip(fro2 ** 2 - 4 * det ** 2, 0, None))
    return disc / np.maximum(fro2, 1e-30)


def _median(x: np.ndarray) -> float:
    """np.median of all of x, the same bits (the middle one or the mean of the middle two; nan
    if any is nan) at a quarter of its overhead on the few hundred values here."""
    x = np.asarray(x).ravel()
    n = x.size
    if n == 0:
        return math.nan
    h = n // 2
    p = np.partition(x, (h, n - 1) if n % 2 else (h - 1, h, n - 1))
    if np.isnan(p[-1]):
        return float(p[-1])
    return float(p[h] if n % 2 else (p[h - 1] + p[h]) / 2)


def _rigid_fit(src: np.ndarray, dst: np.ndarray, w: np.ndarray, phi: float | None):
    """dst ~ R(phi) src + t, weighted least squares; phi estimated when not given."""
    sw = w.sum()
    cs = (w[:, None] * src).sum(0) / sw
    cd = (w[:, None] * dst).sum(0) / sw
    if phi is None:
        a, b = src - cs, dst - cd
        phi = math.atan2(float((w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])).sum()),
                         float((w * (a * b).sum(1)).sum()))
    c, s = math.cos(phi), math.sin(phi)
    R = np.array([[c, -s], [s, c]])
    return cd - R @ cs, phi, R


def _consensus(src: np.ndarray, dst: np.ndarray, mpp: np.ndarray, phi: float | None,
               thresh_px: float, rng, hypotheses: int = 40) -> np.ndarray:
    """Inlier mask of the rigid motion dst ~ R src + t that most points agree with."""
    n = len(src)
    if phi is None:
        i = rng.integers(0, n, hypotheses)
        j = rng.integers(0, n, hypotheses)
        a, b = src[j] - src[i], dst[j] - dst[i]
        ang = np.arctan2(b[:, 1], b[:, 0]) - np.arctan2(a[:, 1], a[:, 0])
        ok = (i != j) & (np.hypot(a[:, 0], a[:, 1]) > 1e-9)
        i, ang = i[ok], ang[ok]
        if len(i) == 0:
            return np.zeros(n, bool)
    else:
        i = rng.choice(n, min(n, hypotheses), replace=False)
        ang = np.full(len(i), phi)
    c, s = np.cos(ang), np.sin(ang)
    # t_k = dst_i - R_k src_i; residual of every point under every hypothesis (K, N).
    tx = dst[i, 0] - (c * src[i, 0] - s * src[i, 1])
    ty = dst[i, 1] - (s * src[i, 0] + c * src[i, 1])
    px = c[:, None] * src[None, :, 0] - s[:, None] * src[None, :, 1] + tx[:, None]
    py = s[:, None] * src[None, :, 0] + c[:, None] * src[None, :, 1] + ty[:, None]
    r = np.hypot(px - dst[None, :, 0], py - dst[None, :, 1]) / mpp[None, :]
    inl = r < thresh_px
    return inl[int(np.argmax(inl.sum(1)))]


# ------------------------------------------------------------------ the estimator

class GroundSpeedEstimator:
    """Call `update(frame, encoder_speed_mps)` on every new frame of one camera."""

    def __init__(self, camera_settings: CameraSettings, role: str = "ground",
                 window_px: int | None = None, n_windows: int | None = None,
                 config: GroundSpeedConfig | None = None):
        if role not in ("ground", "forward"):
            raise ValueError(f"role must be 'ground' or 'forward', got {role!r}")
        cfg = config or GroundSpeedConfig()
        if window_px is not None or n_windows is not None:
            cfg = dataclasses.replace(cfg, window_px=window_px or cfg.window_px,
                                      n_windows=n_windows or cfg.n_windows)
        self.config = cfg
        self.role = role
        self.geometry = FloorGeometry(camera_settings)
        self.mask = self.geometry.floor_mask(cfg.max_range_m, max(cfg.border_px, cfg.window_px // 2 + 1))
        # Every 7th floor pixel, in raster order: the sample that sets a key frame's contrast stretch.
        self._mask_sample = np.flatnonzero(self.mask.ravel() > 0)[::7]
        if int(self.mask.sum()) == 0:
            raise ValueError(f"the {role} camera sees no floor within {cfg.max_range_m} m "
                             f"(pitch {camera_settings.pitch_down_deg} deg, height {camera_settings.mount_height_m} m)")
        self.fps = camera_settings.fps
        b, a = butterworth_lowpass(cfg.filter_order, cfg.cutoff_hz, self.fps)
        self.filter = IIRFilter(b, a, channels=2)
        self.encoder_filter = IIRFilter(b, a, channels=1)
        self.time_filter = IIRFilter(b, a, channels=1)     # the times the raw speeds stand for
        self._tau_ref_s = 0.0
        self._lk_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-4)
        self.last: GroundSpeed | None = None
        self.frames_seen = 0
        self.frames_rejected = 0
        self._seq: int | None = None
        self._last_ok_ns: int | None = None
        self._slip_count = 0
        self._rng = np.random.default_rng(0)    # RANSAC samples: reproducible runs
        self._reset_track()

    # ---------------------------------------------------------------- state
    def _reset_track(self) -> None:
        self._key_img = None
        self._key_pts = None           # (N, 1, 2) float32, image px
        self._key_floor = None         # (N, 2) floor points, robot frame at key time
        self._key_w = None             # (N,) inverse-variance weights
        self._key_mpp = None           # (N,) metres per pixel
        self._key_mpp_median = math.nan   # their median: the slope window's px scale
        self._key_t_ns = 0
        self._key_yaw_rad = 0.0        # gyro yaw integrated since the key frame
        # Robot positions (t_s, x_m, y_m) in the current key frame's robot axes.
        self._hist: collections.deque = collections.deque(maxlen=256)
        self._enc_hist: collections.deque = collections.deque(maxlen=256)   # encoder speed per entry
        self._prev_t_ns: int | None = None
        self._v_pred = None            # last raw velocity (2,), for the LK initial guess
        self._break_t: float | None = None   # time (s) of the newest detected change of speed
        self._phi_pred = 0.0           # last fitted rotation since the key, for the same
        self._gain, self._offset = 1.0, 0.0

    def _reset_filters(self) -> None:
        self.filter.reset()
        self.encoder_filter.reset()
        self.time_filter.reset()

    def reset(self) -> None:
        self._reset_track()
        self._reset_filters()
        self._slip_count = 0
        self.last = None

    # ---------------------------------------------------------------- the update
    def update(self, frame: Frame | None, encoder_speed_mps: float | None = None,
               yaw_rate_rps: float | None = None) -> GroundSpeed | None:
        """A new estimate, or None when this frame gave none (no frame, the same frame
        again, a blank or broken image, too few trackable points). The encoder speed is the
        robot's forward speed from the wheels; the gyro yaw rate, when given, replaces the
        rotation the fit would otherwise estimate from the points."""
        if frame is None or frame.seq == self._seq:
            return None
        self._seq = frame.seq
        self.frames_seen += 1
        img = self._prepare(frame)
        if img is None:
            return self._no_measurement(frame.t_ns)
        t_ns = frame.t_ns
        if self._prev_t_ns is not None and t_ns <= self._prev_t_ns:
            return self._no_measurement(t_ns)
        if yaw_rate_rps is not None and self._prev_t_ns is not None and math.isfinite(yaw_rate_rps):
            self._key_yaw_rad += yaw_rate_rps * (t_ns - self._prev_t_ns) / 1e9
        if self._key_img is None:
            self._start(img, t_ns, encoder_speed_mps)
            return None
        meas = self._measure(self._to_u8(img), t_ns, yaw_rate_rps is not None)
        self._prev_t_ns = t_ns
        if meas is None:
            # Lost the key frame's points: start over from this frame.
            self._start(img, t_ns, encoder_speed_mps)
            return self._no_measurement(t_ns)
        t_vec, phi, n_in, n_valid, resid_px, median_px = meas
        t_s = (t_ns - self._key_t_ns) / 1e9
        enc_ok = encoder_speed_mps is not None and math.isfinite(encoder_speed_mps)
        self._hist.append((t_ns / 1e9, float(t_vec[0]), float(t_vec[1])))
        self._enc_hist.append(float(encoder_speed_mps) if enc_ok else math.nan)
        fit = self._slope(self._key_mpp_median)
        if fit is None:
            return None
        v_key, t_mid_s, n_win, changed = fit
        if changed:
            # A new speed: the filters restart from it instead of easing out of the old one.
            self._reset_filters()
        # The slope is in the key frame's axes; turn it into the current robot axes.
        c, s = math.cos(phi), math.sin(phi)
        v_raw = np.array([c * v_key[0] + s * v_key[1], -s * v_key[0] + c * v_key[1]])
        self._v_pred = v_key
        self._phi_pred = phi
        self._last_ok_ns = t_ns
        v_f = self.filter.step(v_raw)
        latency_s = self._filtered_latency(t_ns / 1e9, t_mid_s)
        enc_f = ratio = None
        slipping = False
        if enc_ok:
            # The slope is the mean speed over its window: compare it with the encoder's mean
            # over the same frames, so a change of speed does not look like slip.
            recent = [e for e in list(self._enc_hist)[-n_win:] if math.isfinite(e)] or [encoder_speed_mps]
            enc_f = float(self.encoder_filter.step(sum(recent) / len(recent))[0])
            if abs(enc_f) >= self.config.slip_min_speed_mps:
                ratio = (enc_f - float(v_f[0])) / abs(enc_f)
        if ratio is not None and abs(ratio) > self.config.slip_ratio:
            self._slip_count += 1
        else:
            self._slip_count = 0
        slipping = self._slip_count >= self.config.slip_samples
        quality = min(1.0, n_in / self.config.n_windows) * (n_in / max(n_valid, 1))
        self.last = GroundSpeed(t_ns=t_ns, speed_mps=float(v_f[0]), lateral_mps=float(v_f[1]),
                                raw_speed_mps=float(v_raw[0]), raw_lateral_mps=float(v_raw[1]),
                                n_features=n_in, quality=float(quality), residual_px=float(resid_px),
                                latency_s=latency_s,
                                encoder_speed_mps=enc_f, slip_ratio=ratio, slipping=slipping)
        # A new key frame once the points have moved far (or grown old): re-express the
        # position history in the new key's axes so the slope window runs on unbroken.
        if median_px >= self.config.rekey_px or t_s >= self.config.key_max_age_s \
                or n_in < max(self.config.min_features, len(self._key_pts) // 2):
            self._rekey(img, t_ns, t_vec, phi)
        return self.last

    def _start(self, f: np.ndarray, t_ns: int, encoder_speed_mps: float | None) -> None:
        self._reset_track()
        self._prev_t_ns = t_ns
        self._set_key(f, t_ns)
        self._hist.append((t_ns / 1e9, 0.0, 0.0))
        ok = encoder_speed_mps is not None and math.isfinite(encoder_speed_mps)
        self._enc_hist.append(float(encoder_speed_mps) if ok else math.nan)

    def _no_measurement(self, t_ns: int) -> None:
        self.frames_rejected += 1
        if self._last_ok_ns is not None and (t_ns - self._last_ok_ns) / 1e9 > self.config.reset_after_s:
            self._reset_filters()
            self._slip_count = 0
            self._v_pred = None
            self._last_ok_ns = None
        return None

    # ---------------------------------------------------------------- pieces
    def _prepare(self, frame: Frame) -> np.ndarray | None:
        """The blurred image as float32, or None when the frame cannot be measured."""
        g = frame.gray
        info = self.geometry.info
        if not isinstance(g, np.ndarray) or g.dtype != np.uint8 or g.ndim != 2 \
                or g.shape != (info.height, info.width):
            return None
        if float(g[::4, ::4].std()) < self.config.min_image_std:
            return None
        f = g.astype(np.float32)
        if self.config.blur_sigma_px > 0:
            f = cv2.GaussianBlur(f, (0, 0), self.config.blur_sigma_px)
        return f

    def _to_u8(self, f: np.ndarray) -> np.ndarray:
        # LK takes 8-bit images. The blur leaves low-contrast floors (fine sand) with a few
        # grey levels of texture; a fixed contrast stretch per key frame keeps the fraction
        # that rounding would lose. Key and current frame share the stretch, so brightness
        # constancy holds.
        return np.clip(f * self._gain + self._offset, 0, 255).astype(np.uint8)

    def _set_key(self, f: np.ndarray, t_ns: int) -> bool:
        cfg = self.config
        sub = f.ravel()[self._mask_sample]
        mean, std = float(sub.mean()), max(float(sub.std()), 1e-3)
        self._gain = min(8.0, 127.0 / (4.0 * std))
        self._offset = 128.0 - self._gain * mean
        img = self._to_u8(f)
        pts = cv2.goodFeaturesToTrack(img, maxCorners=cfg.n_windows, qualityLevel=cfg.feature_quality,
                                      minDistance=cfg.min_feature_distance_px, mask=self.mask,
                                      blockSize=7)
        self._key_img = img
        self._key_t_ns = t_ns
        self._key_yaw_rad = 0.0
        if pts is None or len(pts) < cfg.min_features:
            self._key_pts = None
            return False
        pts = pts.astype(np.float32)
        floor, ok, mpp = self.geometry.floor_and_metres_per_px(pts.reshape(-1, 2))
        ok &= np.isfinite(mpp) & (mpp > 0)
        self._key_pts = pts[ok]
        self._key_floor = floor[ok]
        self._key_mpp = mpp[ok]
        self._key_mpp_median = _median(self._key_mpp) if len(self._key_mpp) else math.nan
        self._key_w = 1.0 / mpp[ok] ** 2
        return len(self._key_pts) >= cfg.min_features

    def _rekey(self, img: np.ndarray, t_ns: int, t_vec: np.ndarray, phi: float) -> None:
        c, s = math.cos(phi), math.sin(phi)
        R = np.array([[c, -s], [s, c]])
        # Old-key positions -> new-key axes, R^T (p - t), all rows at once. Written out rather
        # than as a matrix product: BLAS kernels differ by CPU (fused multiply-add or not), and
        # the rows must be what the per-row formula gives on every machine.
        arr = np.array(self._hist, dtype=np.float64).reshape(-1, 3)
        px, py = arr[:, 1] - t_vec[0], arr[:, 2] - t_vec[1]
        hist = collections.deque(zip(arr[:, 0].tolist(), (c * px + s * py).tolist(), (c * py - s * px).tolist()),
                                 maxlen=self._hist.maxlen)
        if self._v_pred is not None:
            self._v_pred = R.T @ self._v_pred
        enc = self._enc_hist
        self._set_key(img, t_ns)
        self._phi_pred = 0.0
        self._hist = hist
        self._enc_hist = enc

    def _predict(self, t_ns: int) -> np.ndarray | None:
        """Where the key points should be now if the robot kept its last speed."""
        if self._v_pred is None:
            return None
        dt = (t_ns - self._key_t_ns) / 1e9
        t = self._v_pred * dt
        phi = self._phi_pred
        c, s = math.cos(phi), math.sin(phi)
        R = np.array([[c, -s], [s, c]])
        g1 = (self._key_floor - t) @ R          # R^T (g0 - t), row-wise
        p = self.geometry.to_image(g1)
        if not np.all(np.isfinite(p)):
            return None
        return p.astype(np.float32).reshape(-1, 1, 2)

    def _measure(self, img: np.ndarray, t_ns: int, have_yaw: bool):
        cfg = self.config
        if self._key_pts is None or len(self._key_pts) < cfg.min_features:
            return None
        win = (cfg.window_px, cfg.window_px)
        guess = self._predict(t_ns)
        flags = 0
        if guess is not None:
            flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        else:
            guess = self._key_pts.copy()
        p1, st, _ = cv2.calcOpticalFlowPyrLK(self._key_img, img, self._key_pts, guess.copy(),
                                             winSize=win, maxLevel=cfg.pyramid_levels,
                                             criteria=self._lk_criteria, flags=flags)
        h, w = img.shape
        p1f = p1.reshape(-1, 2)
        m = cfg.window_px // 2 + 1
        ok = (st.ravel() == 1) & (p1f[:, 0] >= m) & (p1f[:, 0] < w - m) & (p1f[:, 1] >= m) & (p1f[:, 1] < h - m)
        if ok.sum() < cfg.min_features:
            return None
        # No forward-backward check: a point occluded, off the floor or locked onto the wrong
        # texture does not move with the floor, and the consensus gate below drops it. The
        # check cost a second LK pass (a third of this estimator's time at walking speed) and
        # changed neither terrain grid's error.
        g1, down = self.geometry.to_floor(p1f[ok])
        idx = np.flatnonzero(ok)[down]
        g1 = g1[down]
        if len(idx) < cfg.min_features:
            return None
        g0 = self._key_floor[idx]
        wts = self._key_w[idx]
        mpp = self._key_mpp[idx]
        # The gyro's yaw since the key frame carries its bias times the key's age (at a crawl
        # a key lasts seconds): it seeds the outlier gate only while the key is young, and
        # the fits take the rotation from the points, which measure it without drift.
        young = (t_ns - self._key_t_ns) / 1e9 <= cfg.gyro_key_max_s
        phi_known = self._key_yaw_rad if (have_yaw and young) else None
        # Gate 1: the floor motion most points agree with (RANSAC on 2-point rigid motions,
        # or 1-point translations when the gyro gives the rotation). A median would do for
        # pure translation, but turning spreads the points' displacements apart.
        keep = _consensus(g1, g0, mpp, phi_known, cfg.ransac_px, self._rng)
        if keep.sum() < cfg.min_features:
            return None
        # Gate 2: about a weighted rigid fit, at the robust spread of the inliers.
        t_vec, phi, R = _rigid_fit(g1[keep], g0[keep], wts[keep], None)
        r = np.linalg.norm(g0 - (g1 @ R.T + t_vec), axis=1) / mpp
        scale = 1.4826 * _median(r[keep])
        keep = r < max(4.0 * scale, cfg.gate_min_px)
        if keep.sum() < cfg.min_features:
            return None
        t_vec, phi, R = _rigid_fit(g1[keep], g0[keep], wts[keep], None)
        r = np.linalg.norm(g0[keep] - (g1[keep] @ R.T + t_vec), axis=1) / mpp[keep]
        # Points that agree by chance (sensor noise on a blank floor) agree loosely and few.
        spread_px = 1.4826 * _median(r)
        if spread_px > cfg.max_residual_px or keep.sum() < cfg.min_inlier_fraction * len(idx):
            return None
        motion_px = np.linalg.norm(p1f[idx] - self._key_pts.reshape(-1, 2)[idx], axis=1)
        return t_vec, phi, int(keep.sum()), len(idx), spread_px, _median(motion_px)

    def _filtered_latency(self, t_s: float, t_mid_s: float) -> float:
        """How far the filtered speed lags t_s: the raw speeds' stand-for times through the
        same filter (relative to the first since the filter restarted, to keep them small)."""
        if not self.time_filter.primed:
            self._tau_ref_s = t_mid_s
        tau = float(self.time_filter.step(t_mid_s - self._tau_ref_s)[0]) + self._tau_ref_s
        return max(0.0, t_s - tau)

    def _slope(self, mpp: float):
        """The velocity (2,) in the key frame's axes from the newest positions, the time it
        stands for (s), how many positions went into it, and whether a new change of speed
        was found. The window grows back until it spans slope_span_px of image motion or
        slope_max_s, never past the last change of speed."""
        cfg = self.config
        h = self._hist
        if len(h) < 2:
            return None
        t_new, x_new, y_new = h[-1]
        j = len(h) - 2
        while j > 0:
            t_j, x_j, y_j = h[j]
            if t_new - t_j >= cfg.slope_max_s or math.hypot(x_new - x_j, y_new - y_j) / mpp >= cfg.slope_span_px:
                break
            j -= 1
        if t_new - h[j][0] > cfg.slope_max_s and j < len(h) - 2:
            j += 1
        arr = np.array([h[k] for k in range(j, len(h))])
        changed = False
        sigma_m = max(_position_noise(arr), cfg.position_noise_min_px * mpp)
        # A new break is looked for after the last one: since it, the null is one line.
        k0 = 0 if self._break_t is None else int(np.searchsorted(arr[:, 0], self._break_t - 1e-9))
        k = _change_point(arr[k0:], sigma_m, cfg.change_chi2)
        if k is not None:
            self._break_t = float(arr[k0 + k, 0])
            changed = True
        if self._break_t is not None:
            # From the break on only: a line joined to the old segment would be pinned by
            # positions that are not on a line when the speed changed smoothly (a ramp).
            arr = arr[int(np.searchsorted(arr[:, 0], self._break_t - 1e-9)):]
        fit = _line_fit(arr)
        if fit is None:
            return None
        return fit[0], 0.5 * (arr[0, 0] + arr[-1, 0]), len(arr), changed


def _position_noise(arr: np.ndarray) -> float:
    """Robust standard deviation (m) of white noise on the positions, from their second
    differences (a steady speed has none; a change of speed spoils only one or two of them)."""
    if len(arr) < 5:
        return 0.0
    t, p = arr[:, 0], arr[:, 1:3]
    dt = np.diff(t)
    # Second differences, zero on a line however the frames are spaced (a dropped frame);
    # white noise sigma gives them a variance of sigma^2 (1 + (1 + r)^2 + r^2), 6 sigma^2 evenly.
    r = dt[1:] / dt[:-1]
    d2 = p[2:] - p[1:-1] - (p[1:-1] - p[:-2]) * r[:, None]
    scale = np.sqrt(1 + (1 + r) ** 2 + r ** 2)
    return float(1.4826 * _median(np.abs(d2 / scale[:, None])))


def _change_point(arr: np.ndarray, sigma_m: float, chi2: float) -> int | None:
    """Index of the break that best explains the positions as two lines joined there rather
    than one, when it explains chi2 (in units of the noise variance) more; else None. A break
    has at least two positions on either side."""
    n = len(arr)
    if n < 5 or sigma_m <= 0:
        return None
    t = arr[:, 0] - arr[-1, 0]
    p = arr[:, 1:3] - arr[-1, 1:3]
    ks = np.arange(2, n - 2)
    if not len(ks):
        return None
    rss1 = _rss(np.column_stack((np.ones(n), t))[None], p)[0]
    tk = t[ks][:, None]
    A = np.stack((np.ones((len(ks), n)), np.minimum(t[None] - tk, 0.0), np.maximum(t[None] - tk, 0.0)), axis=2)
    rss2 = _rss(A, p)
    i = int(np.argmin(rss2))
    var = sigma_m ** 2
    if n >= 8:
        # and no less than what the two lines leave (an F test): the positions' error is not
        # white (a sub-pixel bias that comes and goes with the motion's phase) and second
        # differences see only its white part, so a steady speed's slow wobble passed for a
        # bend. Not from fewer positions: just after a break their misfit is mostly where
        # that break was placed, and a real second change must still be seen at once
        var = max(var, float(rss2[i]) / (2 * (n - 3)))
    return int(ks[i]) if (rss1 - rss2[i]) / var > chi2 else None


def _rss(A: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Residual sum of squares of the least-squares fits p ~ A_k c (A: (K, n, m), p: (n, 2))."""
    AtA = np.einsum("kni,knj->kij", A, A)
    Atp = np.einsum("kni,nd->kid", A, p)
    c = np.linalg.solve(AtA + 1e-18 * np.eye(A.shape[2]), Atp)
    r = p[None] - np.einsum("kni,kid->knd", A, c)
    return np.einsum("knd,knd->k", r, r)


def _line_fit(arr: np.ndarray):
    """Least-squares velocity (2,) of positions (t_s, x_m, y_m) rows, and the largest
    distance of a position from the fitted line, m."""
    t = arr[:, 0] - arr[:, 0].mean()
    den = float((t * t).sum())
    if den <= 0:
        return None
    xy = arr[:, 1:3] - arr[:, 1:3].mean(axis=0)
    v = (t[:, None] * xy).sum(axis=0) / den
    resid = np.linalg.norm(xy - t[:, None] * v[None, :], axis=1)
    return v, float(resid.max())
