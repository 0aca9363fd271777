"""From matched points to depth: derotation, FOE, TTC and depth, the floor.

Derotation (seed 001 eq. 2, exact for a finite rotation): a point of the newest frame is
re-projected as if the camera had kept its base-frame orientation, b' = R_c b; what remains
is translational flow, radial from the FOE e = (Tx/Tz, Ty/Tz).

TTC and depth (seed 000 section 3, seed 001 eq. 6-8, seed 002's time to transit): with d0,
d1 the distances of a point to the FOE before and after, d1/d0 = Z0/(Z0 - Tz), so the time to
contact of the point measured now is tau = dt * d0 / (d1 - d0) and its depth along the
base-frame axis is Z = tau * (Tz/dt), the TTC times the camera's forward speed from the
encoders. Work is in undistorted pixels scaled isotropically by fx, so px thresholds hold.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotapp.perception.camera import CameraModel
from robotapp.perception.stopwatch import Stopwatch
from robotapp.perception.trackers import FlowField


@dataclass(eq=False)
class FoeEstimate:
    x_px: float             # in the (undistorted) image of the base frame
    y_px: float
    source: str             # "measured" | "predicted" | "none"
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


def derotate(cam: CameraModel, field: FlowField, R_c: np.ndarray):
    """Undistort the matched points, then remove the rotation. Returns base-frame
    normalised coords (x0, y0) and derotated newest-frame normalised coords (x1, y1)."""
    ux0, uy0 = cam.undistort_px(field.x0, field.y0)
    ux1, uy1 = cam.undistort_px(field.x1, field.y1)
    x0, y0 = cam.normalise(ux0, uy0)
    x1, y1 = cam.normalise(ux1, uy1)
    b = np.stack([x1, y1, np.ones_like(x1)], axis=1) @ R_c.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return x0, y0, b[:, 0] / b[:, 2], b[:, 1] / b[:, 2]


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
    prior = 1.0 / pc.foe_prior_px ** 2 if pred is not None else 0.0
    robust = np.ones_like(w)
    for _ in range(5):
        d0 = np.maximum(np.hypot(px - e[0], py - e[1]), 5.0)
        sig = pc.flow_noise_px * d0 / mag                      # line residual noise, px
        r = (nx * e[0] + ny * e[1] - c) / sig
        robust = 1.0 / (1.0 + (r / 2.0) ** 2)
        ww = w * robust / sig ** 2
        A = np.array([[np.sum(ww * nx * nx), np.sum(ww * nx * ny)], [np.sum(ww * nx * ny), np.sum(ww * ny * ny)]])
        b = np.array([np.sum(ww * nx * c), np.sum(ww * ny * c)])
        if pred is not None:
            A += prior * np.eye(2)
            b += prior * np.asarray(pred)
        try:
            e = np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            return (np.nan, np.nan, 0.0, 0.0, False)
    # direction spread: the smaller eigenvalue share of the unweighted-by-noise normal matrix
    wn = w * robust
    S = np.array([[np.sum(wn * nx * nx), np.sum(wn * nx * ny)], [np.sum(wn * nx * ny), np.sum(wn * ny * ny)]])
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
            watch: "Stopwatch | None" = None) -> DepthResult:
        """T_c, R_c: the newest camera's position and orientation in base-camera coordinates
        (from egomotion)."""
        pc, cam = self.pc, self.cam
        tick = watch.lap if watch is not None else (lambda name: None)
        n = field.size
        dt = max((field.t1_ns - field.t0_ns) / 1e9, 1e-6)
        x0, y0, x1, y1 = derotate(cam, field, R_c)
        f = cam.fx
        # isotropic px units around the principal point
        px0, py0, px1, py1 = x0 * f, y0 * f, x1 * f, y1 * f
        du, dv = px1 - px0, py1 - py0
        tick("derotation_ms")
        pred = self.predicted_foe_px(T_c)
        foe = FoeEstimate(np.nan, np.nan, "none", 0.0, 0.0, n)
        if pred is not None:
            foe = FoeEstimate(pred[0], pred[1], "predicted", 0.0, 0.0, n)
            ex, ey, spread, inl, ok = estimate_foe(px0, py0, du, dv, field.weight, pred, pc)
            if (ok and spread >= pc.foe_min_spread and inl >= pc.foe_min_inliers
                    and np.hypot(ex - pred[0], ey - pred[1]) <= pc.foe_gate_px):
                foe = FoeEstimate(ex, ey, "measured", min(1.0, spread * 2) * inl, inl, n)
        tick("foe_ms")
        nan = np.full(n, np.nan)
        depth, ttc, height = nan.copy(), nan.copy(), nan.copy()
        xy = np.full((n, 2), np.nan)
        valid = np.zeros(n, bool)
        floor = np.zeros(n, bool)
        incons = np.zeros(n, bool)
        weight = field.weight.copy()
        Tz = float(T_c[2])
        if foe.source != "none" and Tz > 1e-6 and n:
            ex, ey = foe.x_px, foe.y_px
            rx, ry = px0 - ex, py0 - ey
            d0 = np.hypot(rx, ry)
            with np.errstate(divide="ignore", invalid="ignore"):
                ux, uy = rx / d0, ry / d0
                radial = du * ux + dv * uy
                across = np.abs(-du * uy + dv * ux)
                tau_frames = d0 / radial
                ttc = tau_frames * dt
                Zp = Tz * tau_frames                             # depth now, base orientation
            incons = across > pc.perp_tol_px + pc.perp_tol_rel * np.abs(radial)
            near = d0 < pc.foe_exclusion_px                      # seed 001 section 8
            weight = weight * d0 ** 2 / (d0 ** 2 + pc.foe_soft_px ** 2) * np.clip(radial / (4 * pc.flow_noise_px), 0, 1)
            # 3D point now (base orientation, relative to the newest camera), then the newest camera's frame
            P = np.stack([Zp * x1, Zp * y1, Zp], axis=1)
            with np.errstate(invalid="ignore"):
                P1 = P @ R_c                                     # = (R_c^T P^T)^T
                height = cam.height_m - P @ cam.down_c
            depth = P1[:, 2]
            ok = (~near) & (~incons) & (radial >= pc.min_radial_px) & np.isfinite(depth)
            ok &= (depth >= pc.min_range_m) & (depth <= pc.max_range_m)
            valid = ok & trust_depth
            # the floor's flow, predicted from the camera height, pitch and egomotion
            zf = cam.floor_depth(x0, y0)
            below = np.isfinite(zf)
            with np.errstate(invalid="ignore", divide="ignore"):
                Pf = np.stack([zf * x0 - T_c[0], zf * y0 - T_c[1], zf - T_c[2]], axis=1)
                fx1, fy1 = f * Pf[:, 0] / Pf[:, 2], f * Pf[:, 1] / Pf[:, 2]
            pdisp = np.hypot(fx1 - px0, fy1 - py0)
            ferr = np.hypot(fx1 - px1, fy1 - py1)
            floor = below & (Pf[:, 2] > 0) & (ferr <= pc.floor_tol_px + pc.floor_tol_rel * pdisp)
            floor |= ok & (height < pc.floor_height_m)
            with np.errstate(invalid="ignore"):
                xy = cam.camera_to_robot(P1)[:, :2]
        tick("depth_ms")
        obstacle = valid & ~floor & (height <= pc.max_obstacle_height_m)
        ux1, uy1 = field.x1, field.y1
        return DepthResult(n, ux1, uy1, du, dv, valid, np.where(valid, depth, np.nan), ttc, weight,
                           floor, obstacle, incons, height, xy, foe, Tz / dt)
