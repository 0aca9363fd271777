"""The camera renderer: vertical extruded 2-D geometry, a floor and a ceiling (or sky).

Per frame it casts M horizontal rays (M = 2 x width) against every segment and cylinder in
2-D and keeps the K nearest surfaces per ray. A pixel's ray has a fixed direction in the
robot's level frame (the camera only yaws with the robot), so its ray parameter t (lateral
over forward) and its slope (up over forward) are computed once: per pixel the frame work is
a few gathers from the K layers (1/s and u/s are interpolated in t, which is exact for planar
walls), a height test per layer, the floor/ceiling plane by inverse projection, then one
cv2.remap from the multi-scale texture atlas with a per-pixel level of detail.

Truth per frame (never through the Camera interface): depth Z along the optical axis (m, inf
for the sky), the object id of every pixel, and the flow from the previous frame (computed on
demand by reprojection, see FrameTruth.flow_px).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hal.sim import textures as T
from hal.sim.geometry import FLOOR_CELL_M, StaticGeometry

K_LAYERS = 4
ID_FLOOR, ID_CEILING, ID_SKY = -1, -2, -3
PERSON_ID0 = 1000        # object id of person i is PERSON_ID0 + i


@dataclass(frozen=True)
class CameraModel:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...]
    mount_x_m: float
    mount_y_m: float
    mount_height_m: float
    pitch_down_deg: float
    noise_std: float = 0.0
    lateral_m: float = 0.0        # extra offset to the left (the right stereo eye is negative)


@dataclass
class People:
    """The people visible in one frame: centres (P, 2), radius, height, ids (object ids)."""
    center: np.ndarray
    radius: np.ndarray
    height: np.ndarray
    ids: np.ndarray
    shade: np.ndarray

    @staticmethod
    def none() -> "People":
        z = np.zeros(0)
        return People(np.zeros((0, 2)), z, z, np.zeros(0, np.int32), z)


@dataclass
class FrameTruth:
    """What the world knows about one rendered frame."""
    seq: int
    t_ns: int
    pose: tuple[float, float, float]            # robot x, y, yaw at capture
    prev_pose: tuple[float, float, float]       # robot pose at the previous frame's capture time
    depth_m: np.ndarray                         # (H, W) float32, Z along the optical axis
    object_id: np.ndarray                       # (H, W) int32, see ID_* and PERSON_ID0
    person_shift: dict[int, tuple[float, float]]  # person object id -> its motion (m) since prev frame
    renderer: "Renderer" = field(repr=False)
    _flow: np.ndarray | None = field(default=None, repr=False)

    def flow_px(self) -> np.ndarray:
        """(H, W, 2) float32: flow[y, x] = (u, v) means the scene point seen at (x, y) in this
        frame was at (x - u, y - v) in the previous frame (frame seq - 1). Static points and
        the people's own motion are both included; the sky moves by rotation only."""
        if self._flow is None:
            self._flow = self.renderer.flow(self)
        return self._flow

    def moving_mask(self) -> np.ndarray:
        return self.object_id >= PERSON_ID0


def _abs_grad(img: np.ndarray, axis: int) -> np.ndarray:
    """|d img| per pixel along an axis: the smaller of the forward and backward differences
    (so a discontinuity does not count), same shape as img."""
    d = np.abs(np.diff(img, axis=axis))
    out = np.empty_like(img)
    if axis == 1:
        out[:, 1:-1] = np.minimum(d[:, :-1], d[:, 1:])
        out[:, 0], out[:, -1] = d[:, 0], d[:, -1]
    else:
        out[1:-1] = np.minimum(d[:-1], d[1:])
        out[0], out[-1] = d[0], d[-1]
    return out


# channels of a layer-table row (one gather fetches them all)
_INV_B, _INV_S, _UOS_B, _UOS_S, _ZB, _ZT, _DUDT, _PPM, _SHADE, _SLOT, _OBJ, _SID = range(12)
_NCH = 12


class Renderer:
    def __init__(self, geom: StaticGeometry, cam: CameraModel, *, ceiling_m: float | None, ceiling_texture: str,
                 person_texture: str, seed: int = 0):
        import cv2
        self.geom, self.cam = geom, cam
        self.ceiling_m = ceiling_m
        H, W = cam.height, cam.width
        names = sorted(set(geom.seg_texture) | set(geom.cyl_texture) | set(geom.floor_textures)
                       | {ceiling_texture, person_texture})
        self.atlas = T.build_atlas(tuple(names))
        ai = self.atlas.index
        self.L = self.atlas.levels

        # ---- per-pixel rays (undistorted when the lens has distortion)
        xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        if any(cam.distortion):
            pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
            K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]])
            und = cv2.undistortPoints(pts, K, np.array(cam.distortion, np.float64)).reshape(-1, 2)
            a, b = und[:, 0].astype(np.float64), und[:, 1].astype(np.float64)
            xd, yd = (xs.ravel() - cam.cx) / cam.fx, (ys.ravel() - cam.cy) / cam.fy
            for _ in range(20):     # refine with this module's own lens model, so project() inverts it exactly
                px, py = self._distort(a, b, cam.distortion)
                a, b = a - (px - xd), b - (py - yd)
        else:
            a = ((xs - cam.cx) / cam.fx).ravel()
            b = ((ys - cam.cy) / cam.fy).ravel()
        th = math.radians(cam.pitch_down_deg)
        self.ct, self.st = math.cos(th), math.sin(th)
        F = self.ct - b * self.st           # level-frame components of the ray with camera z = 1
        Lc = -a
        U = -b * self.ct - self.st
        self.a, self.b = a, b
        self.F, self.Lc, self.U = F, Lc, U
        self.h = cam.mount_height_m
        # rays that look forward enough are cast against walls; the others see floor/ceiling only
        wall_ok = F > 0.05
        # rays that look forward enough are cast against walls; the others see floor/ceiling only
        self.M = max(2 * W, 64)
        tw = (Lc / np.where(wall_ok, F, 1))[wall_ok]
        self.t_min = float(tw.min()) - 1e-6 if len(tw) else -1.0
        self.t_max = float(tw.max()) + 1e-6 if len(tw) else 1.0
        self.t_grid = np.linspace(self.t_min, self.t_max, self.M)
        t = np.where(wall_ok, Lc / np.where(wall_ok, F, 1), 0.0)
        m = (t - self.t_min) / (self.t_max - self.t_min) * (self.M - 1)
        m0 = np.clip(np.floor(m).astype(np.int64), 0, self.M - 2)
        fr = m - m0
        # half-interval row of the layer tables: 2*m0 (lower half) or 2*m0+1 (upper); rows
        # 2M-2.. are "never hit" rows for the rays that are not cast
        self.jj = np.where(wall_ok, 2 * m0 + (fr >= 0.5), 2 * self.M - 2).astype(np.intp)
        self.fr = np.where(wall_ok, fr, 0).astype(np.float32)
        self.slope = np.where(wall_ok, U / np.where(wall_ok, F, 1), 0).astype(np.float32)
        self.Finv = np.where(wall_ok, 1.0 / np.where(wall_ok, F, 1), 0).astype(np.float32)
        tt = t.reshape(H, W)
        self.dtdx = _abs_grad(tt, 1).ravel().astype(np.float32)
        self.dslopedy = _abs_grad((U / np.where(wall_ok, F, 1)).reshape(H, W), 0).ravel().astype(np.float32)
        # floor (down) and ceiling (up) planes along each ray: lambda is Z (camera z = 1 scaling)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam_f = np.where(U < -1e-6, -self.h / U, np.inf)
            lam_c = np.where(U > 1e-6, (ceiling_m - self.h) / U, np.inf) if ceiling_m else np.full_like(U, np.inf)
        self.down = U < -1e-6
        lam = np.where(self.down, lam_f, lam_c)
        self.plane_ok = np.isfinite(lam)
        lam0 = np.where(self.plane_ok, lam, 0.0)
        self.plane_lam = lam.astype(np.float32)
        self.PF = (lam0 * F).astype(np.float32)
        self.PL = (lam0 * Lc).astype(np.float32)
        pf, pl = self.PF.reshape(H, W).astype(np.float64), self.PL.reshape(H, W).astype(np.float64)
        fpx = np.hypot(_abs_grad(pf, 1), _abs_grad(pl, 1))
        fpy = np.hypot(_abs_grad(pf, 0), _abs_grad(pl, 0))
        self.plane_log2fp = np.log2(np.maximum(np.maximum(fpx, fpy), 1e-9)).ravel().astype(np.float32)
        self.sky_az = np.arctan2(Lc, F).astype(np.float32)
        self.sky_el = np.arctan2(U, np.hypot(F, Lc)).astype(np.float32)
        fsa = np.hypot(_abs_grad(self.sky_az.reshape(H, W), 1), _abs_grad(self.sky_el.reshape(H, W), 0))
        self.sky_log2fp = np.log2(np.maximum(fsa, 1e-9)).ravel().astype(np.float32)

        # ---- surface tables: segments, static cylinders, then people (appended per frame)
        self.nseg = len(geom.p0)
        self.ncyl = len(geom.cyl_center)
        self.seg_tex = np.array([ai[n] for n in geom.seg_texture], np.int32)
        self.cyl_tex = np.array([ai[n] for n in geom.cyl_texture], np.int32)
        self.person_tex = ai[person_texture]
        self.floor_tex = np.array([ai[n] for n in geom.floor_textures], np.int32)
        self.ceil_tex = ai[ceiling_texture]
        self.static_zb = np.concatenate([geom.zb, np.zeros(self.ncyl)])
        self.static_zt = np.concatenate([geom.zt, geom.cyl_height])
        self.static_tex = np.concatenate([self.seg_tex, self.cyl_tex])
        self.static_shade = np.concatenate([geom.seg_shade, geom.cyl_shade])
        self.static_obj = np.concatenate([geom.seg_object, geom.cyl_object]).astype(np.int32)
        self.one_sided = np.any(geom.normal != 0, axis=1)
        self.ppm = self.atlas.ppm
        self.floor_cells_flat = geom.floor_cells.ravel()
        self.log2ppm = np.log2(self.atlas.ppm).astype(np.float32)
        self.plane_tex = np.where(self.down, -1, self.ceil_tex).astype(np.int32)   # -1: the floor map decides
        self.outdoor_sky = ceiling_m is None
        # the floor/ceiling per pixel when the floor has one texture (the common case)
        self.plane_slot = np.where(self.down, self.floor_tex[0], self.ceil_tex).astype(np.int32)
        self.plane_ppm = self.ppm[self.plane_slot]
        self.plane_log2fp_tex = self.plane_log2fp + self.log2ppm[self.plane_slot]
        self.plane_obj = np.where(self.down, ID_FLOOR, ID_CEILING).astype(np.int32)
        self.plane_shade = np.where(self.down, 1.0, 0.92).astype(np.float32)
        self.origin_xy = (self.atlas.origin_x + 1j * self.atlas.origin_y).astype(np.complex64)
        self.xs = np.tile(np.arange(W, dtype=np.float64), H)
        self.ys = np.repeat(np.arange(H, dtype=np.float64), W)
        self.noise_rng = np.random.default_rng(seed)
        self._noise = (self.noise_rng.standard_normal(H * W + 65536).astype(np.float32) * cam.noise_std
                       if cam.noise_std > 0 else None)

    # ------------------------------------------------------------------ 2-D ray cast
    def _cast(self, cxw: float, cyw: float, cyaw: float, syaw: float, people: People, props: np.ndarray):
        """The K nearest surfaces along each of the M rays, as K tables of 2M-1 half-interval
        rows (the last never hit). props: (n + 1, 6) per-surface zb, zt, ppm, shade, slot, obj."""
        g = self.geom
        t = self.t_grid
        M = self.M
        dx = (cyaw - t * syaw)[:, None]
        dy = (syaw + t * cyaw)[:, None]
        cols_s, cols_u = [], []
        if self.nseg:
            qx = g.p0[:, 0] - cxw
            qy = g.p0[:, 1] - cyw
            ex, ey = g.edge[:, 0], g.edge[:, 1]
            den = dx * ey - dy * ex
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (qx * ey - qy * ex) / den
                w = (qx * dy - qy * dx) / den
            ok = (s > 1e-3) & (w >= 0) & (w <= 1)
            ok &= ~self.one_sided | ((dx * g.normal[:, 0] + dy * g.normal[:, 1]) < 0)   # back faces culled
            cols_s.append(np.where(ok, s, np.inf))
            cols_u.append(g.u0 + w * g.length)
        centers = np.concatenate([g.cyl_center, people.center]) if len(people.center) else g.cyl_center
        radii = np.concatenate([g.cyl_radius, people.radius]) if len(people.center) else g.cyl_radius
        if len(centers):
            qx = cxw - centers[:, 0]
            qy = cyw - centers[:, 1]
            A = 1.0 + t * t
            B = dx * qx + dy * qy
            C = qx * qx + qy * qy - radii * radii
            disc = B * B - A[:, None] * C
            with np.errstate(invalid="ignore"):
                s = (-B - np.sqrt(disc)) / A[:, None]
            ok = (disc > 0) & (s > 1e-3) & (C > 0)
            cols_s.append(np.where(ok, s, np.inf))
            cols_u.append(np.arctan2(qy + s * dy, qx + s * dx) * radii)
        K = K_LAYERS
        tables = np.zeros((K, 2 * M - 1, _NCH), np.float32)
        tables[:, :, _ZB] = np.inf          # rows that never hit (no surface)
        tables[:, :, _ZT] = -np.inf
        tables[:, :, _SID] = -1
        if not cols_s:
            return tables.view(f"V{4 * _NCH}").reshape(K, -1), 0
        S = np.concatenate(cols_s, axis=1)
        Uc = np.concatenate(cols_u, axis=1)
        n = S.shape[1]
        k = min(K, n)
        if n > k:
            part = np.argpartition(S, k - 1, axis=1)[:, :k]
            order = np.argsort(np.take_along_axis(S, part, axis=1), axis=1)
            sid = np.take_along_axis(part, order, axis=1)
        else:
            sid = np.argsort(S, axis=1)
        sk = np.take_along_axis(S, sid, axis=1).T          # (k, M)
        uk = np.take_along_axis(Uc, sid, axis=1).T
        sid = sid.T
        miss = ~np.isfinite(sk)
        sid = np.where(miss, n, sid)                         # n: the "none" surface
        inv = np.where(miss, 0.0, 1.0 / np.where(miss, 1.0, sk))
        uos = np.where(miss, 0.0, uk) * inv
        same = (sid[:, :-1] == sid[:, 1:]) & ~miss[:, :-1]   # (k, M-1): interval m..m+1 on one surface
        u_abs = np.where(miss, 0.0, uk)
        dudt = np.abs(np.diff(u_abs, axis=1)) / (t[1] - t[0])
        dudt = np.where(same, dudt, 0.0)
        dudt_lo = np.concatenate([dudt[:, :1], dudt], axis=1)  # per sample, from its intervals
        dudt_hi = np.concatenate([dudt, dudt[:, -1:]], axis=1)
        dudt_s = np.maximum(dudt_lo, dudt_hi)
        tab = tables[:k]
        for half in (0, 1):
            rows = tab[:, half:2 * M - 2:2]                  # (k, M-1, ch) rows 2m + half
            src = np.arange(M - 1) + half                     # the sample a non-shared interval uses
            d_inv = np.where(same, inv[:, 1:] - inv[:, :-1], 0.0)
            d_uos = np.where(same, uos[:, 1:] - uos[:, :-1], 0.0)
            base_i = np.where(same, inv[:, :-1], inv[:, src])
            base_u = np.where(same, uos[:, :-1], uos[:, src])
            # on a shared interval the value is base + fr * delta; otherwise the nearest sample
            # (fr is the fraction from sample m; the upper half subtracts nothing from it)
            rows[..., _INV_B] = base_i
            rows[..., _INV_S] = d_inv
            rows[..., _UOS_B] = base_u
            rows[..., _UOS_S] = d_uos
            ss = np.where(same, sid[:, :-1], sid[:, src])
            pss = props[ss]
            rows[..., _ZB:_ZT + 1] = pss[..., 0:2]
            rows[..., _PPM:_OBJ + 1] = pss[..., 2:6]
            rows[..., _DUDT] = np.where(same, dudt_s[:, :-1], dudt_s[:, src])
            rows[..., _SID] = ss
        # a non-shared interval must not add fr * 0 to the wrong base: fr is from sample m, and
        # the upper half uses sample m + 1 as a constant, which is what INV_S = 0 gives
        return tables.view(f"V{4 * _NCH}").reshape(K, -1), k

    # ------------------------------------------------------------------ a frame
    def _render(self, pose: tuple[float, float, float], people: People | None = None):
        """(gray uint8 HxW, depth_m float32 HxW, object_id int32 HxW) for the robot at pose."""
        cam = self.cam
        H, W = cam.height, cam.width
        people = people or People.none()
        x, y, yaw = pose
        cyaw, syaw = math.cos(yaw), math.sin(yaw)
        my = cam.mount_y_m + cam.lateral_m
        cxw = x + cyaw * cam.mount_x_m - syaw * my
        cyw = y + syaw * cam.mount_x_m + cyaw * my

        npp = len(people.center)
        props = np.empty((len(self.static_zb) + npp + 1, 6), np.float64)
        props[:, 0] = np.concatenate([self.static_zb, np.zeros(npp), [np.inf]])
        props[:, 1] = np.concatenate([self.static_zt, people.height, [-np.inf]])
        slots = np.concatenate([self.static_tex, np.full(npp, self.person_tex, np.int32), [0]])
        props[:, 2] = self.ppm[slots]
        props[:, 3] = np.concatenate([self.static_shade, people.shade, [1.0]])
        props[:, 4] = slots
        props[:, 5] = np.concatenate([self.static_obj, people.ids.astype(np.int32), [ID_SKY]])
        tables, k_layers = self._cast(cxw, cyw, cyaw, syaw, people, props)

        # ---- layer 0 for every pixel; the few rays that pass over or under it go on
        h = np.float32(self.h)
        import cv2
        R = cv2.transpose(tables[0].take(self.jj).view(np.float32).reshape(-1, _NCH))   # (ch, P), fast
        fr, slope = self.fr, self.slope
        with np.errstate(divide="ignore", invalid="ignore"):
            s = 1.0 / (R[_INV_B] + fr * R[_INV_S])
            z = h + s * slope
        uos = R[_UOS_B] + fr * R[_UOS_S]
        hit = (z >= R[_ZB]) & (z <= R[_ZT])
        stop = hit | (z < 0)
        if self.ceiling_m:
            stop |= z > self.ceiling_m
        rest = np.flatnonzero(~stop & (R[_SID] >= 0))
        for k in range(1, k_layers):
            if not len(rest):
                break
            Rk = tables[k].take(self.jj[rest]).view(np.float32).reshape(-1, _NCH).T
            frk = fr[rest]
            with np.errstate(divide="ignore", invalid="ignore"):
                sk = 1.0 / (Rk[_INV_B] + frk * Rk[_INV_S])
                zk = h + sk * slope[rest]
            hk = (zk >= Rk[_ZB]) & (zk <= Rk[_ZT])
            idx = rest[hk]
            if len(idx):
                s[idx], z[idx] = sk[hk], zk[hk]
                uos[idx] = Rk[_UOS_B][hk] + frk[hk] * Rk[_UOS_S][hk]
                for ch in (_DUDT, _PPM, _SHADE, _SLOT, _OBJ):
                    R[ch, idx] = Rk[ch][hk]
                hit[idx] = True
            stopk = hk | (zk < 0)
            if self.ceiling_m:
                stopk |= zk > self.ceiling_m
            rest = rest[~stopk & (Rk[_SID] >= 0)]

        # ---- floor / ceiling / sky everywhere, then the wall hits on top
        X = cxw + self.PF * cyaw - self.PL * syaw
        Y = cyw + self.PF * syaw + self.PL * cyaw
        g = self.geom
        if len(g.floor_textures) > 1:
            ny, nx = g.floor_cells.shape
            ix = np.clip(((X - g.floor_origin[0]) * (1 / FLOOR_CELL_M)).astype(np.int32), 0, nx - 1)
            iy = np.clip(((Y - g.floor_origin[1]) * (1 / FLOOR_CELL_M)).astype(np.int32), 0, ny - 1)
            slot = self.plane_slot.copy()
            np.copyto(slot, self.floor_tex.take(self.floor_cells_flat.take(iy * nx + ix)), where=self.down)
            ppm = self.ppm.take(slot)
            log2fp = self.plane_log2fp + self.log2ppm.take(slot)
        else:
            slot, ppm, log2fp = self.plane_slot.copy(), self.plane_ppm, self.plane_log2fp_tex.copy()
        tu = X * ppm
        tv = Y * ppm
        depth = self.plane_lam.copy()
        obj = self.plane_obj.copy()
        shade = self.plane_shade.copy()
        if self.outdoor_sky:
            sky = ~self.plane_ok
            psky = self.ppm[self.ceil_tex]
            np.copyto(tu, (yaw + self.sky_az) * psky, where=sky)
            np.copyto(tv, self.sky_el * psky, where=sky)
            np.copyto(log2fp, self.sky_log2fp + self.log2ppm[self.ceil_tex], where=sky)
            np.copyto(obj, ID_SKY, where=sky)
            np.copyto(shade, np.float32(1.0), where=sky)
        if hit.any():
            wppm = R[_PPM]
            np.copyto(tu, uos * s * wppm, where=hit)
            np.copyto(tv, z * wppm, where=hit)
            np.copyto(slot, R[_SLOT].astype(np.int32), where=hit)
            np.copyto(shade, R[_SHADE], where=hit)
            np.copyto(obj, R[_OBJ].astype(np.int32), where=hit)
            np.copyto(depth, s * self.Finv, where=hit)
            with np.errstate(divide="ignore"):
                wl = np.log2(np.maximum(R[_DUDT] * self.dtdx, s * self.dslopedy) * wppm)
            np.copyto(log2fp, wl, where=hit)
        gray = self._sample(tu, tv, slot, shade, log2fp)
        return gray, depth.reshape(H, W), obj.reshape(H, W)

    def render(self, pose, people=None):
        # rays that miss every layer carry inf and 0 through the arithmetic; they are masked out
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return self._render(pose, people)

    def _sample(self, tu, tv, slot, shade, log2fp):
        import cv2
        H, W = self.cam.height, self.cam.width
        # at most one texel per pixel (the lens blurs finer detail): no aliasing, so motion stays sub-pixel exact
        level = np.clip(np.ceil(log2fp), 0, self.L - 1).astype(np.int32)
        scale = np.ldexp(np.float32(T.SIZE), -level).astype(np.float32)     # tile size at that level
        qu = (tu * np.float32(1.0 / T.SIZE)).astype(np.float32)
        qv = (tv * np.float32(1.0 / T.SIZE)).astype(np.float32)
        qu -= np.floor(qu)
        qv -= np.floor(qv)
        oxy = self.origin_xy.take(slot * self.L + level)
        mx = (qu * scale + oxy.real).reshape(H, W)
        my = (qv * scale + oxy.imag).reshape(H, W)
        img = cv2.remap(self.atlas.image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self._noise is not None:
            off = int(self.noise_rng.integers(0, 65536))
            out = cv2.multiply(img, shade.reshape(H, W), dtype=cv2.CV_32F)
            out += self._noise[off:off + out.size].reshape(out.shape)
            return cv2.convertScaleAbs(out) if False else np.clip(out, 0, 255).astype(np.uint8)
        return cv2.multiply(img, shade.reshape(H, W), dtype=cv2.CV_8U)

    # ------------------------------------------------------------------ truth flow
    def camera_pose(self, pose):
        """Camera centre (3,) and rotation camera->world (3x3) for a robot pose."""
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        cam = self.cam
        my = cam.mount_y_m + cam.lateral_m
        C = np.array([x + c * cam.mount_x_m - s * my, y + s * cam.mount_x_m + c * my, cam.mount_height_m])
        # camera axes (x right, y down, z forward) in the level frame (forward, left, up)
        lev = np.array([[0.0, -self.st, self.ct], [-1.0, 0.0, 0.0], [0.0, -self.ct, -self.st]])
        yawm = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return C, yawm @ lev

    @staticmethod
    def _distort(xn, yn, distortion):
        d = list(distortion) + [0.0] * (5 - len(distortion))
        k1, k2, p1, p2, k3 = d[:5]
        r2 = xn * xn + yn * yn
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
        return (xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn),
                yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn)

    def project(self, Pc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points (..., 3) -> pixel x, y, with the lens distortion."""
        cam = self.cam
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Pc[..., 0] / Pc[..., 2]
            yn = Pc[..., 1] / Pc[..., 2]
        if any(cam.distortion):
            xn, yn = self._distort(xn, yn, cam.distortion)
        return cam.fx * xn + cam.cx, cam.fy * yn + cam.cy

    def flow(self, truth: FrameTruth) -> np.ndarray:
        H, W = self.cam.height, self.cam.width
        Z = truth.depth_m.reshape(-1).astype(np.float64)
        rays = np.stack([self.a, self.b, np.ones_like(self.a)], axis=1)
        C1, R1 = self.camera_pose(truth.pose)
        C0, R0 = self.camera_pose(truth.prev_pose)
        finite = np.isfinite(Z)
        Pw = np.where(finite[:, None], C1 + (rays * np.where(finite, Z, 0)[:, None]) @ R1.T, 0.0)
        ids = truth.object_id.reshape(-1)
        for pid, (sx, sy) in truth.person_shift.items():
            m = ids == pid
            Pw[m, 0] -= sx
            Pw[m, 1] -= sy
        Pc0 = (Pw - C0) @ R0
        # the sky (infinitely far) moves by the rotation only
        dirs = (rays @ R1.T) @ R0
        Pc0 = np.where(finite[:, None], Pc0, dirs)
        x0, y0 = self.project(Pc0)
        xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        flow = np.stack([xs.ravel() - x0, ys.ravel() - y0], axis=1)
        flow[Pc0[:, 2] <= 1e-6] = np.nan     # was behind the previous camera
        return flow.reshape(H, W, 2).astype(np.float32)
