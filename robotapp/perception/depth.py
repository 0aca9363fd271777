"""From matched points to depth: derotation, FOE, TTC and depth, the floor.

Derotation (seed 001 eq. 2, exact for a finite rotation): a point of the newest frame is
re-projected as if the camera had kept its base-frame orientation, b' = R_c b; what remains
is translational flow, radial from the FOE e = (Tx/Tz, Ty/Tz).

TTC and depth (seed 000 section 3, seed 001 eq. 6-8, seed 002's time to transit): with d0,
d1 the distances of a point to the FOE before and after, d1/d0 = Z0/(Z0 - Tz), so the time to
contact of the point measured now is tau = dt * d0 / (d1 - d0) and its depth along the
base-frame axis is Z = tau * (Tz/dt), the TTC times the camera's forward speed from the
encoders. Work is in undistorted pixels scaled isotropically by fx, so px thresholds hold.

The aperture problem: on a straight edge or a striped texture (wood planks, tiles' grout,
a skirting board) only the flow across the edge is measured; along it the matcher returns
anything. With the local structure tensor M of the image (trace 1) the radial flow is the
weighted least-squares fit s = (r' M f) / (r' M r) of the radial direction r to the flow f,
which is the plain projection on textured points and the normal flow divided by the
cosine on an edge; a point whose edge runs along its radial direction has no depth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from robotapp.perception.arrays import stack_columns
from robotapp.perception.camera import CameraModel
from robotapp.perception.stopwatch import Stopwatch
from robotapp.perception.trackers import FlowField


@dataclass(eq=False)
class FoeEstimate:
    x_px: float             # in the (undistorted) image of the base frame
    y_px: float
    source: str             # "measured" | "predicted" | "carried" (from another field) | "none"
    quality: float          # 0..1: direction spread x inlier share (0 when predicted)
    inliers: float
    n: int


@dataclass(eq=False)
class DepthResult:
    n: int
    x1_px: np.ndarray       # newest-frame pixel (as delivered, distorted) of each vector
    y1_px: np.ndarray
    du_px: np.ndarray       # derotated flow in px (isotropic units)
    dv_px: np.ndarray
    valid: np.ndarray       # bool: has a trusted depth
    depth_m: np.ndarray     # Z in the newest camera frame (nan where not valid)
    ttc_s: np.ndarray       # time to contact (nan where not defined)
    weight: np.ndarray
    floor: np.ndarray       # bool
    obstacle: np.ndarray    # bool: valid, above the floor, below the top
    inconsistent: np.ndarray  # bool: flow across the radial direction (moving or mismatched)
    height_m: np.ndarray
    xy_robot_m: np.ndarray  # (n,2) robot-frame position at the newest frame
    foe: FoeEstimate
    speed_fwd_mps: float    # camera speed along its axis
    radial_px: np.ndarray | None = None   # derotated flow along the radial direction (nan where undefined)
    radial_info: np.ndarray | None = None  # share of the image structure along the radial direction (0..1)
    floor_xy_m: np.ndarray | None = None   # (n,2) robot frame: where the ray meets the floor (nan above the
                                           # horizon; all nan unless [perception] floor_at_ray)

    def joined(self, other: "DepthResult") -> "DepthResult":
        """This result with another field's vectors after its own (FlowField.short); the FOE
        and the camera's speed stay this one's."""
        parts = {}
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            parts[f.name] = np.concatenate([a, b]) if isinstance(a, np.ndarray) and isinstance(b, np.ndarray) else a
        parts["n"] = self.n + other.n
        return DepthResult(**parts)


def normalised_points(cam: CameraModel, field: FlowField) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undistort the matched points: base-frame normalised coords (x0, y0) and the newest
    frame's homogeneous rays (n,3) (x1, y1, 1), ready for `derotate`."""
    ux0, uy0 = cam.undistort_px(field.x0, field.y0)
    ux1, uy1 = cam.undistort_px(field.x1, field.y1)
    x0, y0 = cam.normalise(ux0, uy0)
    rays1 = np.empty((field.size, 3))
    rays1[:, 0], rays1[:, 1] = cam.normalise(ux1, uy1)
    rays1[:, 2] = 1.0
    return x0, y0, rays1


def derotate(rays1: np.ndarray, R_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove the rotation: the newest-frame rays re-projected as if the camera had kept its
    base-frame orientation (normalised coords x1, y1). The caller ignores division warnings."""
    b = rays1 @ R_c.T
    return b[:, 0] / b[:, 2], b[:, 1] / b[:, 2]


def structure_tensor(gray: np.ndarray, x_px: np.ndarray, y_px: np.ndarray, half: int = 3) -> np.ndarray:
    """(n,3) Mxx, Mxy, Myy of the image gradients (central differences) over a
    (2 half + 1)^2 window at each point, normalised to trace 1 (isotropic texture:
    diag(0.5, 0.5); a straight edge: g g'). Only the points' patches are touched."""
    h, w = gray.shape
    n = x_px.size
    if n == 0:
        return np.zeros((0, 3))
    r = half + 1
    xi = np.clip(np.round(x_px).astype(np.int64), r, w - 1 - r)
    yi = np.clip(np.round(y_px).astype(np.int64), r, h - 1 - r)
    off = np.arange(-r, r + 1)
    # one gather by flat index (the same pixels as gray[rows, cols], a cheaper indexing path)
    flat = (yi * w + xi)[:, None, None] + (off[:, None] * w + off[None, :])[None]
    patch = np.take(gray, flat).astype(np.float32)
    gx = patch[:, 1:-1, 2:] - patch[:, 1:-1, :-2]
    gy = patch[:, 2:, 1:-1] - patch[:, :-2, 1:-1]
    out = stack_columns((gx * gx).sum(axis=(1, 2)), (gx * gy).sum(axis=(1, 2)), (gy * gy).sum(axis=(1, 2))).astype(np.float64)
    tr = out[:, 0] + out[:, 2]
    ok = tr > 1e-6
    if ok.all():                  # the usual case: no masked copies
        out /= tr[:, None]
    else:
        out[ok] /= tr[ok, None]
        out[~ok] = (0.5, 0.0, 0.5)
    return out


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


def refine_rotation(px0: np.ndarray, py0: np.ndarray, x1: np.ndarray, y1: np.ndarray, f: float, w: np.ndarray,
                    pred: tuple[float, float], axes: tuple[np.ndarray, ...], pc) -> np.ndarray:
    """The rotation the gyro and odometry got wrong, from the flow itself. After derotation
    the flow must be radial from the FOE that egomotion predicts (the direction of travel is
    what odometry knows best); what crosses the radial direction is the rotation error (plus
    noise and moving things). Robust least squares (Cauchy) for small angles about `axes`
    (camera coordinates: the robot's vertical, the camera's x), with a prior toward zero.
    Returns the angles (rad)."""
    k = len(axes)
    rx, ry = px0 - pred[0], py0 - pred[1]
    d0 = np.hypot(rx, ry)
    use = (d0 > 20.0) & (w > 0)
    if use.sum() < pc.foe_min_vectors:
        return np.zeros(k)
    nx, ny = -ry[use] / d0[use], rx[use] / d0[use]
    xs, ys = x1[use], y1[use]
    # image motion (px) per radian about each axis: d/d(angle) of the projection of R b, with
    # c = a x b written out for b = (x, y, 1) (np.cross's own products, without its overhead)
    cols = []
    for a in axes:
        c0, c1, c2 = a[1] - a[2] * ys, a[2] * xs - a[0], a[0] * ys - a[1] * xs
        cols.append(nx * (f * (c0 - xs * c2)) + ny * (f * (c1 - ys * c2)))
    A = np.stack(cols, axis=1)                                                                  # (m,k)
    e0 = nx * (f * xs - px0[use]) + ny * (f * ys - py0[use])                                    # n . flow
    ww = w[use]
    sig = pc.flow_noise_px
    delta = np.zeros(k)
    prior = (sig / pc.rot_prior_rad) ** 2 * np.eye(k)
    for _ in range(4):
        r = (e0 + A @ delta) / sig
        wr = ww / (1.0 + (r / 2.0) ** 2)
        Aw_T = (A * wr[:, None]).T
        H = Aw_T @ A + prior
        g = Aw_T @ e0
        delta = -np.linalg.solve(H, g)
    return np.clip(delta, -pc.rot_max_rad, pc.rot_max_rad)


def _row_sums(w: np.ndarray, nx: np.ndarray, ny: np.ndarray, c: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The sums of w nx nx, w nx ny, w ny ny, w nx c, w ny c in one reduction (each row is
    summed as np.sum sums it alone: the same bits). The products go into `rows`, a (5,m)
    scratch array the caller reuses, instead of five new arrays and np.stack's copy."""
    wnx, wny = np.multiply(w, nx, out=rows[3]), np.multiply(w, ny, out=rows[4])
    np.multiply(wnx, nx, out=rows[0])
    np.multiply(wnx, ny, out=rows[1])
    np.multiply(wny, ny, out=rows[2])
    np.multiply(wnx, c, out=rows[3])        # w nx is not needed after this row...
    np.multiply(wny, c, out=rows[4])        # ... nor w ny after this one
    return rows.sum(axis=1)


def estimate_foe(px0: np.ndarray, py0: np.ndarray, du: np.ndarray, dv: np.ndarray, w: np.ndarray,
                 pred: tuple[float, float] | None, pc) -> tuple[float, float, float, float, bool]:
    """Robust least squares (Cauchy IRLS) for the point all translational vectors point away
    from, with the predicted FOE as a Gaussian prior. Each vector gives the line through its
    point along its direction; its residual's noise grows with the distance to the FOE over
    the vector's length. Returns (x, y, spread, inlier share, usable)."""
    mag = np.hypot(du, dv)
    use = (mag > 2 * pc.flow_noise_px) & (w > 0)
    if use.sum() < pc.foe_min_vectors:
        return (np.nan, np.nan, 0.0, 0.0, False)
    px, py, du, dv, mag, w = px0[use], py0[use], du[use], dv[use], mag[use], w[use]
    nx, ny = -dv / mag, du / mag
    c = nx * px + ny * py
    e = np.array(pred if pred is not None else (np.average(px, weights=w), np.average(py, weights=w)))
    if pred is not None:                 # the prior's terms, the same every iteration
        prior = 1.0 / pc.foe_prior_px ** 2
        prior_A, prior_b = prior * np.eye(2), prior * np.asarray(pred)
    rows = np.empty((5, px.size))
    robust = np.ones_like(w)
    for _ in range(5):
        d0 = np.maximum(np.hypot(px - e[0], py - e[1]), 5.0)
        sig = pc.flow_noise_px * d0 / mag                      # line residual noise, px
        r = (nx * e[0] + ny * e[1] - c) / sig
        robust = 1.0 / (1.0 + (r / 2.0) ** 2)
        ww = w * robust / sig ** 2
        sxx, sxy, syy, sxc, syc = _row_sums(ww, nx, ny, c, rows)
        A = np.array([[sxx, sxy], [sxy, syy]])
        b = np.array([sxc, syc])
        if pred is not None:
            A += prior_A
            b += prior_b
        try:
            e = np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            return (np.nan, np.nan, 0.0, 0.0, False)
    # direction spread: the smaller eigenvalue share of the unweighted-by-noise normal matrix
    sxx, sxy, syy, _, _ = _row_sums(w * robust, nx, ny, c, rows)
    S = np.array([[sxx, sxy], [sxy, syy]])
    spread = float(np.linalg.eigvalsh(S)[0] / max(np.trace(S), 1e-12))
    outward = (px - e[0]) * du + (py - e[1]) * dv > 0           # expansion, not contraction
    inl = float(np.sum(w * ((np.abs(r) < 3.0) & outward)) / np.sum(w))
    return (float(e[0]), float(e[1]), spread, inl, True)


class DepthStage:
    def __init__(self, cam: CameraModel, pc):
        self.cam = cam
        self.pc = pc

    def predicted_foe_px(self, T_c: np.ndarray) -> tuple[float, float] | None:
        if T_c[2] <= 1e-6:
            return None
        f = self.cam.fx
        return (f * T_c[0] / T_c[2], f * T_c[1] / T_c[2])

    def run(self, field: FlowField, R_c: np.ndarray, T_c: np.ndarray, trust_depth: bool,
            watch: "Stopwatch | None" = None, foe_offset_px: tuple[float, float] | None = None) -> DepthResult:
        """T_c, R_c: the newest camera's position and orientation in base-camera coordinates
        (from egomotion). foe_offset_px: take the FOE as predicted plus this offset, with no
        rotation refinement (a few vectors over another span than a field already measured)."""
        # nan and inf are expected (points at or behind the FOE, rays above the horizon): one
        # errstate for the whole stage is cheaper than one per expression
        with np.errstate(divide="ignore", invalid="ignore"):
            return self._run(field, R_c, T_c, trust_depth, watch, foe_offset_px)

    def run_short(self, main: DepthResult, field: FlowField, R_c: np.ndarray, T_c: np.ndarray,
                  T_main: np.ndarray, trust_depth: bool) -> DepthResult:
        """Depth of a field over a shorter span (FlowField.short) with the FOE that the main
        field measured: its offset from the prediction carried over (a handful of vectors
        gives no FOE of its own). The rotation fix is the main field's business."""
        pred = self.predicted_foe_px(T_main)
        off = (0.0, 0.0)
        if pred is not None and main.foe.source == "measured":
            off = (main.foe.x_px - pred[0], main.foe.y_px - pred[1])
        return self.run(field, R_c, T_c, trust_depth, None, off)

    def _run(self, field: FlowField, R_c: np.ndarray, T_c: np.ndarray, trust_depth: bool,
             watch: "Stopwatch | None", foe_offset_px: tuple[float, float] | None) -> DepthResult:
        pc, cam = self.pc, self.cam
        tick = watch.lap if watch is not None else (lambda name: None)
        n = field.size
        dt = max((field.t1_ns - field.t0_ns) / 1e9, 1e-6)
        x0, y0, rays1 = normalised_points(cam, field)
        x1, y1 = derotate(rays1, R_c)
        f = cam.fx
        pred = self.predicted_foe_px(T_c)
        w_foe = field.weight
        if field.tensor is not None:              # edges constrain one flow component only
            T = field.tensor
            lam_min = 0.5 - np.sqrt(np.maximum(0.25 - (T[:, 0] * T[:, 2] - T[:, 1] ** 2), 0.0))
            w_foe = w_foe * np.clip(2 * lam_min, 0.0, 1.0)
        self.rotation_fix_rad = np.zeros(2)
        if pred is not None and pc.rot_refine and n >= pc.rot_min_vectors and foe_offset_px is None:
            axes = (-cam.down_c, np.array([1.0, 0.0, 0.0]))   # the robot's yaw axis, the camera's pitch axis
            delta = refine_rotation(x0 * f, y0 * f, x1, y1, f, w_foe, pred, axes, pc)
            if np.any(delta != 0):
                Rfix = _axis_rotation(axes[1], delta[1]) @ _axis_rotation(axes[0], delta[0])
                R_c = Rfix @ R_c
                x1, y1 = derotate(rays1, R_c)
                self.rotation_fix_rad = delta
        # isotropic px units around the principal point
        px0, py0, px1, py1 = x0 * f, y0 * f, x1 * f, y1 * f
        du, dv = px1 - px0, py1 - py0
        tick("derotation_ms")
        foe = FoeEstimate(np.nan, np.nan, "none", 0.0, 0.0, n)
        if pred is not None and foe_offset_px is not None:
            foe = FoeEstimate(pred[0] + foe_offset_px[0], pred[1] + foe_offset_px[1], "carried", 0.0, 0.0, n)
        elif pred is not None:
            foe = FoeEstimate(pred[0], pred[1], "predicted", 0.0, 0.0, n)
            ex, ey, spread, inl, ok = estimate_foe(px0, py0, du, dv, w_foe, pred, pc)
            if (ok and spread >= pc.foe_min_spread and inl >= pc.foe_min_inliers
                    and np.hypot(ex - pred[0], ey - pred[1]) <= pc.foe_gate_px):
                foe = FoeEstimate(ex, ey, "measured", min(1.0, spread * 2) * inl, inl, n)
        tick("foe_ms")
        nan = np.full(n, np.nan)
        depth, ttc, height = nan.copy(), nan.copy(), nan.copy()
        xy = np.full((n, 2), np.nan)
        floor_xy = np.full((n, 2), np.nan)
        valid = np.zeros(n, bool)
        floor = np.zeros(n, bool)
        incons = np.zeros(n, bool)
        radial, a = nan.copy(), nan.copy()
        weight = field.weight.copy()
        Tz = float(T_c[2])
        if foe.source != "none" and Tz > 1e-6 and n:
            ex, ey = foe.x_px, foe.y_px
            rx, ry = px0 - ex, py0 - ey
            d0 = np.hypot(rx, ry)
            M = field.tensor if field.tensor is not None else np.tile((0.5, 0.0, 0.5), (n, 1))
            ux, uy = rx / d0, ry / d0
            a = M[:, 0] * ux * ux + 2 * M[:, 1] * ux * uy + M[:, 2] * uy * uy    # information along r
            radial = (ux * (M[:, 0] * du + M[:, 1] * dv) + uy * (M[:, 1] * du + M[:, 2] * dv)) / a
            ex_, ey_ = du - radial * ux, dv - radial * uy                      # residual across r
            rMr = M[:, 0] * ex_ * ex_ + 2 * M[:, 1] * ex_ * ey_ + M[:, 2] * ey_ * ey_
            across = np.sqrt(np.maximum(rMr, 0.0) / np.maximum(1.0 - a, 1e-3))
            tau_frames = d0 / radial
            ttc = tau_frames * dt
            Zp = Tz * tau_frames                             # depth now, base orientation
            incons = across > pc.perp_tol_px + pc.perp_tol_rel * np.abs(radial)
            aperture = a < pc.aperture_min                       # the edge runs along the radial direction
            # seed 001 section 8: near the FOE the radial flow is small and the depth is noise.
            # The zone grows as the baseline shrinks: a point at foe_exclusion_range_m must move
            # at least foe_exclusion_sigmas flow-noise units. (Gating on the measured flow alone
            # would keep just the vectors that noise lengthened: too near, all of them.)
            excl = max(pc.foe_exclusion_px, pc.foe_exclusion_sigmas * pc.flow_noise_px * pc.foe_exclusion_range_m / Tz)
            near = d0 < excl
            gain = np.sqrt(np.clip(a, 1e-3, 1.0) / 0.5)           # radial noise ~ flow noise / sqrt(2a)
            weight = weight * d0 ** 2 / (d0 ** 2 + pc.foe_soft_px ** 2) * np.clip(radial * gain / (4 * pc.flow_noise_px), 0, 1)
            # 3D point now (base orientation, relative to the newest camera), then the newest camera's frame
            P = stack_columns(Zp * x1, Zp * y1, Zp)
            P1 = P @ R_c                                     # = (R_c^T P^T)^T
            height = cam.height_m - P @ cam.down_c
            depth = P1[:, 2]
            ok = (~near) & (~incons) & (~aperture) & (radial * gain >= pc.min_radial_px) & np.isfinite(depth)
            ok &= (depth >= pc.min_range_m) & (depth <= pc.max_range_m)
            valid = ok & trust_depth
            # the floor's flow, predicted from the camera height, pitch and egomotion
            zf = cam.floor_depth(x0, y0)
            below = np.isfinite(zf)
            Pf = stack_columns(zf * x0 - T_c[0], zf * y0 - T_c[1], zf - T_c[2])
            fx1, fy1 = f * Pf[:, 0] / Pf[:, 2], f * Pf[:, 1] / Pf[:, 2]
            pdisp = np.hypot(fx1 - px0, fy1 - py0)
            ferr = np.hypot(fx1 - px1, fy1 - py1)
            floor = below & (Pf[:, 2] > 0) & (ferr <= pc.floor_tol_px + pc.floor_tol_rel * pdisp)
            floor |= ok & (height < pc.floor_height_m)
            xy = cam.camera_to_robot(P1)[:, :2]
            if pc.floor_at_ray:                   # only its user needs it (pipeline.py)
                floor_xy = np.where(below[:, None], cam.camera_to_robot(Pf @ R_c)[:, :2], np.nan)
        tick("depth_ms")
        # an obstacle needs a depth good to a few per cent. The gate on the least radial flow
        # lets through the far points that noise lengthened (never those it shortened), and
        # they land too near, in the robot's way: measured in the sim (doorway), a fifth of the
        # obstacle points with less than 3 px of radial flow were 15 % or more too near.
        sure = np.zeros(n, bool)
        if n and foe.source != "none" and Tz > 1e-6:
            sure = radial * gain * pc.obstacle_max_rel_error >= pc.flow_noise_px
        obstacle = valid & ~floor & (height <= pc.max_obstacle_height_m) & sure
        ux1, uy1 = field.x1, field.y1
        return DepthResult(n, ux1, uy1, du, dv, valid, np.where(valid, depth, np.nan), ttc, weight,
                           floor, obstacle, incons, height, xy, foe, Tz / dt, radial, a, floor_xy)
