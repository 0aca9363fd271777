"""The static world as arrays: vertical segments (walls, lintels, box faces) and cylinders,
each with a height range, a texture and a shade; plus the floor-material grid and the
distance queries the collision check needs (robot rectangle and user circle to everything).

Everything is vertical and extruded from 2-D, so the renderer and the collision check work
on 2-D primitives with a [z_bottom, z_top] range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.errors import ConfigError
from hal.sim.scenario import Scenario

FLOOR_CELL_M = 0.05

MAX_EXTENT_M = 2000.0     # a building or a street: a larger world is a typo, not a scenario


@dataclass
class StaticGeometry:
    # segments, N
    p0: np.ndarray            # (N, 2)
    edge: np.ndarray          # (N, 2) p1 - p0
    length: np.ndarray        # (N,)
    u0: np.ndarray            # (N,) texture coordinate (m) at p0, continuous along polylines
    zb: np.ndarray            # (N,) bottom, m
    zt: np.ndarray            # (N,) top, m
    normal: np.ndarray        # (N, 2) outward normal for one-sided faces, (0, 0) for two-sided walls
    seg_texture: list[str]
    seg_shade: np.ndarray
    seg_object: np.ndarray    # (N,) object id (truth label)
    # cylinders, C
    cyl_center: np.ndarray    # (C, 2)
    cyl_radius: np.ndarray
    cyl_height: np.ndarray
    cyl_texture: list[str]
    cyl_shade: np.ndarray
    cyl_object: np.ndarray
    object_names: list[str]   # object id -> "wall:corridor-left", "box:crate", ...
    # floor material grid
    floor_origin: tuple[float, float]
    floor_cells: np.ndarray   # (ny, nx) int16 texture slot: 0 = the default floor, k = regions[k-1]
    floor_textures: list[str]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of everything


def _shade(normal_az: float, light) -> float:
    # walls facing the light are brighter; two-sided walls use the side facing the light
    c = abs(math.cos(normal_az - math.radians(light.azimuth_deg)))
    return light.exposure * (light.ambient + (1 - light.ambient) * (0.55 + 0.45 * c))


def build(sc: Scenario) -> StaticGeometry:
    file = sc.path or "<scenario>"
    segs: list[dict] = []
    names: list[str] = []

    def add_seg(a, b, zb, zt, tex, u0, obj, normal=(0.0, 0.0)):
        segs.append(dict(a=a, b=b, zb=zb, zt=zt, tex=tex, u0=u0, obj=obj, n=normal))

    # walls: polylines split into segments, u continuous along the polyline
    wall_segs: list[dict] = []
    for wi, w in enumerate(sc.walls):
        pts = list(w.points) + ([w.points[0]] if w.closed else [])
        obj = len(names)
        names.append(f"wall:{w.name or wi}")
        u = 0.0
        for a, b in zip(pts[:-1], pts[1:]):
            L = math.dist(a, b)
            if L < 1e-6:
                continue
            wall_segs.append(dict(a=a, b=b, zb=0.0, zt=w.height_m, tex=w.texture, u0=u, obj=obj, n=(0.0, 0.0), wall=wi))
            u += L
    # doorways cut their wall segment: two pieces, the lintel above, and a frame at each side
    frames = []
    for di, d in enumerate(sc.doorways):
        best = None
        for si, s in enumerate(wall_segs):
            a, b = np.array(s["a"]), np.array(s["b"])
            e = b - a
            L = float(np.linalg.norm(e))
            w = float(np.clip(np.dot(np.array(d.at) - a, e) / (L * L), 0, 1))
            dist = float(np.linalg.norm(a + w * e - np.array(d.at)))
            if best is None or dist < best[0]:
                best = (dist, si, w, L)
        if best is None or best[0] > 0.3:
            raise ConfigError(file, f"doorways[{di}].at", "expected a point on a wall (within 0.3 m of one)")
        _, si, w, L = best
        s = wall_segs[si]
        half = d.width_m / 2 / L
        if w - half < 0 or w + half > 1:
            raise ConfigError(file, f"doorways[{di}].width_m", "the opening runs past the end of its wall segment")
        if d.height_m >= s["zt"]:
            raise ConfigError(file, f"doorways[{di}].height_m", f"expected less than the wall height {s['zt']}")
        a, b = np.array(s["a"]), np.array(s["b"])
        e = b - a
        ga, gb = a + (w - half) * e, a + (w + half) * e
        pieces = [dict(s, b=tuple(ga)), dict(s, a=tuple(gb), u0=s["u0"] + (w + half) * L),
                  dict(s, a=tuple(ga), b=tuple(gb), zb=d.height_m, u0=s["u0"] + (w - half) * L)]
        wall_segs[si:si + 1] = pieces
        t_hat = e / L
        for c in (ga, gb):   # jambs: thin boxes centred on the wall line at the edges of the opening
            frames.append((tuple(c), (0.07, 0.14), math.degrees(math.atan2(t_hat[1], t_hat[0])), d.height_m,
                           d.frame_texture, f"doorframe:{di}"))
    for s in wall_segs:
        s.pop("wall", None)
        segs.append(s)

    boxes = [(b.center, b.size, b.yaw_deg, b.height_m, b.texture, f"box:{b.name or i}") for i, b in enumerate(sc.boxes)]
    for center, size, yaw_deg, height, tex, name in boxes + frames:
        obj = len(names)
        names.append(name)
        c, s_ = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        hx, hy = size[0] / 2, size[1] / 2
        corners = [(hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)]   # counter-clockwise
        pts = [(center[0] + c * x - s_ * y, center[1] + s_ * x + c * y) for x, y in corners]
        u = 0.0
        for k in range(4):
            a, b = pts[k], pts[(k + 1) % 4]
            ex, ey = b[0] - a[0], b[1] - a[1]
            L = math.hypot(ex, ey)
            n = (ey / L, -ex / L)       # outward for a counter-clockwise polygon
            add_seg(a, b, 0.0, height, tex, u, obj, n)
            u += L

    cyl_c, cyl_r, cyl_h, cyl_t, cyl_o = [], [], [], [], []
    for i, cy in enumerate(sc.cylinders):
        cyl_o.append(len(names))
        names.append(f"cylinder:{cy.name or i}")
        cyl_c.append(cy.center)
        cyl_r.append(cy.radius_m)
        cyl_h.append(cy.height_m)
        cyl_t.append(cy.texture)

    p0 = np.array([s["a"] for s in segs], np.float64).reshape(-1, 2)
    p1 = np.array([s["b"] for s in segs], np.float64).reshape(-1, 2)
    edge = p1 - p0
    normal = np.array([s["n"] for s in segs], np.float64).reshape(-1, 2)
    seg_shade = []
    for s, e, n in zip(segs, edge, normal):
        az = math.atan2(n[1], n[0]) if np.any(n) else math.atan2(-e[0], e[1])
        seg_shade.append(_shade(az, sc.light))

    # floor material grid (later regions win)
    pts_all = [p0, p1, np.array(cyl_c, np.float64).reshape(-1, 2), np.array([sc.robot.start])]
    for r in sc.floor.regions:
        pts_all.append(np.array([r.min_xy, r.max_xy]))
    for p in sc.people:
        pts_all.append(np.array([w[:2] for w in p.waypoints]))
    allp = np.vstack([p for p in pts_all if len(p)])
    xmin, ymin = allp.min(axis=0) - 3.0
    xmax, ymax = allp.max(axis=0) + 3.0
    if not (np.all(np.isfinite(allp)) and xmax - xmin <= MAX_EXTENT_M and ymax - ymin <= MAX_EXTENT_M):
        raise ConfigError(sc.path or "<scenario>", "(extent)",
                          f"expected the scenario within {MAX_EXTENT_M:g} x {MAX_EXTENT_M:g} m, "
                          f"got {xmax - xmin:.6g} x {ymax - ymin:.6g} m")
    floor_textures = [sc.floor.texture] + [r.texture for r in sc.floor.regions]
    nx = int(math.ceil((xmax - xmin) / FLOOR_CELL_M))
    ny = int(math.ceil((ymax - ymin) / FLOOR_CELL_M))
    cells = np.zeros((ny, nx), np.int16)
    for k, r in enumerate(sc.floor.regions, start=1):
        x0 = int(round((r.min_xy[0] - xmin) / FLOOR_CELL_M))
        x1 = int(round((r.max_xy[0] - xmin) / FLOOR_CELL_M))
        y0 = int(round((r.min_xy[1] - ymin) / FLOOR_CELL_M))
        y1 = int(round((r.max_xy[1] - ymin) / FLOOR_CELL_M))
        cells[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = k

    return StaticGeometry(
        p0=p0, edge=edge, length=np.linalg.norm(edge, axis=1), u0=np.array([s["u0"] for s in segs], np.float64),
        zb=np.array([s["zb"] for s in segs], np.float64), zt=np.array([s["zt"] for s in segs], np.float64),
        normal=normal, seg_texture=[s["tex"] for s in segs], seg_shade=np.array(seg_shade, np.float64),
        seg_object=np.array([s["obj"] for s in segs], np.int32),
        cyl_center=np.array(cyl_c, np.float64).reshape(-1, 2), cyl_radius=np.array(cyl_r, np.float64),
        cyl_height=np.array(cyl_h, np.float64), cyl_texture=cyl_t,
        cyl_shade=np.array([sc.light.exposure * (sc.light.ambient + (1 - sc.light.ambient) * 0.8)] * len(cyl_c)),
        cyl_object=np.array(cyl_o, np.int32), object_names=names,
        floor_origin=(float(xmin), float(ymin)), floor_cells=cells, floor_textures=floor_textures,
        bounds=(float(xmin), float(ymin), float(xmax), float(ymax)))


# ---------------------------------------------------------------- distance queries

def _point_rect_dist(px, py, hx, hy):
    dx = np.maximum(np.abs(px) - hx, 0.0)
    dy = np.maximum(np.abs(py) - hy, 0.0)
    return np.hypot(dx, dy)


def _point_seg_dist(px, py, ax, ay, ex, ey):
    """Distance from points (px, py) (broadcast) to segments a + w e, w in [0, 1]."""
    L2 = np.maximum(ex * ex + ey * ey, 1e-12)
    w = np.clip(((px - ax) * ex + (py - ay) * ey) / L2, 0.0, 1.0)
    return np.hypot(px - (ax + w * ex), py - (ay + w * ey))


def rect_clearance(x: float, y: float, yaw: float, half_l: float, half_w: float,
                   seg_a: np.ndarray, seg_e: np.ndarray, circ_c: np.ndarray, circ_r: np.ndarray
                   ) -> tuple[float, int]:
    """Distance from the robot's rectangle (centre x, y, heading yaw) to the nearest segment or
    circle (0 when they overlap), and the index of that obstacle (segments first, then circles;
    -1 when there is none)."""
    c, s = math.cos(yaw), math.sin(yaw)
    best, which = math.inf, -1
    if len(seg_a):
        ax = (seg_a[:, 0] - x) * c + (seg_a[:, 1] - y) * s
        ay = -(seg_a[:, 0] - x) * s + (seg_a[:, 1] - y) * c
        ex = seg_e[:, 0] * c + seg_e[:, 1] * s
        ey = -seg_e[:, 0] * s + seg_e[:, 1] * c
        bx, by = ax + ex, ay + ey
        d = np.minimum(_point_rect_dist(ax, ay, half_l, half_w), _point_rect_dist(bx, by, half_l, half_w))
        for cx, cy in ((half_l, half_w), (-half_l, half_w), (-half_l, -half_w), (half_l, -half_w)):
            d = np.minimum(d, _point_seg_dist(cx, cy, ax, ay, ex, ey))
        # separating axes: a segment crossing the rectangle without an end or a corner inside
        over_x = (np.minimum(ax, bx) <= half_l) & (np.maximum(ax, bx) >= -half_l)
        over_y = (np.minimum(ay, by) <= half_w) & (np.maximum(ay, by) >= -half_w)
        side = [ex * (cy - ay) - ey * (cx - ax) for cx, cy in
                ((half_l, half_w), (-half_l, half_w), (-half_l, -half_w), (half_l, -half_w))]
        smin = np.minimum.reduce(side)
        smax = np.maximum.reduce(side)
        crosses = over_x & over_y & (smin <= 0) & (smax >= 0)
        d = np.where(crosses, 0.0, d)
        i = int(np.argmin(d))
        best, which = float(d[i]), i
    if len(circ_c):
        px = (circ_c[:, 0] - x) * c + (circ_c[:, 1] - y) * s
        py = -(circ_c[:, 0] - x) * s + (circ_c[:, 1] - y) * c
        d = np.maximum(_point_rect_dist(px, py, half_l, half_w) - circ_r, 0.0)
        i = int(np.argmin(d))
        if d[i] < best:
            best, which = float(d[i]), len(seg_a) + i
    return best, which


def circle_clearance(x: float, y: float, r: float, seg_a: np.ndarray, seg_e: np.ndarray,
                     circ_c: np.ndarray, circ_r: np.ndarray) -> tuple[float, int]:
    best, which = math.inf, -1
    if len(seg_a):
        d = np.maximum(_point_seg_dist(x, y, seg_a[:, 0], seg_a[:, 1], seg_e[:, 0], seg_e[:, 1]) - r, 0.0)
        i = int(np.argmin(d))
        best, which = float(d[i]), i
    if len(circ_c):
        d = np.maximum(np.hypot(circ_c[:, 0] - x, circ_c[:, 1] - y) - circ_r - r, 0.0)
        i = int(np.argmin(d))
        if d[i] < best:
            best, which = float(d[i]), len(seg_a) + i
    return best, which


def ray_distance(x: float, y: float, yaw: float, seg_a: np.ndarray, seg_e: np.ndarray,
                 circ_c: np.ndarray, circ_r: np.ndarray) -> float:
    """Distance from (x, y) along heading yaw to the first segment or circle the ray meets
    (math.inf when it meets none; 0 from inside a circle)."""
    dx, dy = math.cos(yaw), math.sin(yaw)
    best = math.inf
    if len(seg_a):
        # x + t d = a + w e: Cramer's rule on [d, -e] (t, w) = a - x
        ax, ay = seg_a[:, 0] - x, seg_a[:, 1] - y
        ex, ey = seg_e[:, 0], seg_e[:, 1]
        det = ex * dy - ey * dx
        ok = np.abs(det) > 1e-12
        det = np.where(ok, det, 1.0)
        t = (ex * ay - ey * ax) / det
        w = (dx * ay - dy * ax) / det
        hit = ok & (t >= 0) & (w >= 0) & (w <= 1)
        if hit.any():
            best = float(t[hit].min())
    if len(circ_c):
        # |x + t d - c| = r: t = b -+ sqrt(b^2 - (|x - c|^2 - r^2)), b = d . (c - x)
        cx, cy = circ_c[:, 0] - x, circ_c[:, 1] - y
        b = cx * dx + cy * dy
        q = cx * cx + cy * cy - circ_r * circ_r
        disc = b * b - q
        hit = disc >= 0
        if hit.any():
            root = np.sqrt(np.where(hit, disc, 0.0))
            t = np.where(q <= 0, 0.0, b - root)
            hit &= (q <= 0) | (t >= 0)
            if hit.any():
                best = min(best, float(t[hit].min()))
    return best
