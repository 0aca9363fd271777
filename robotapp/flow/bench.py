"""`robotapp bench flow`: accuracy and speed of the flow core against its baselines.

Synthetic sequences with exact ground truth (robotapp.flow.synth), QVGA and VGA. Every
method is evaluated at the same pixels: the ones the core selects in frame 0.

  python -m robotapp.flow.bench [--json FILE] [--quick] [--repeats N] [--sizes qvga,vga]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from . import synth
from .core import FlowCore, FlowParams
from .fullsearch import fullsearch

SIZES = {"qvga": (240, 320), "vga": (480, 640)}
NOISE_GREY = 2.0
# The full search of eq. 2 must reach the benchmark's largest motion (|t| = 7.3 px, 7 px
# per axis at most) to be a fair competitor: radius 8.
FULL_RADIUS_PX = 8


@dataclass
class Sequence:
    name: str
    size: str
    prev: np.ndarray
    curr: np.ndarray
    truth: object  # (x, y) float arrays -> (u, v) float arrays, px per frame
    note: str


@dataclass
class Row:
    sequence: str
    size: str
    method: str
    ae_deg: float
    epe_px: float
    density: float
    ms: float  # median ms used in the ratios: thread CPU (1 OpenCV thread) or wall
    candidates_mean: float | None = None
    wall_ms: float = float("nan")
    ratios: dict = field(default_factory=dict)


def make_sequences(sizes: list[str], seed: int = 7, noise_grey: float = NOISE_GREY,
                   size_table: dict | None = None) -> list[Sequence]:
    """The benchmark's image pairs with their exact flow, for each named size."""
    seqs = []
    for size in sizes:
        h, w = (size_table or SIZES)[size]
        base = synth.texture(h, w, seed=seed + h)
        rng = np.random.default_rng(seed)
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0

        def frames(frame1, base=base, rng=rng):
            return synth.to_u8(base, noise_grey, rng), synth.to_u8(frame1, noise_grey, rng)

        for name, (tx, ty) in (("translate-0.4", (0.35, -0.2)), ("translate-2.1", (1.8, -1.1)),
                               ("large-7.3", (6.2, -3.9))):
            p0, p1 = frames(synth.translate(base, tx, ty))
            seqs.append(Sequence(name, size, p0, p1,
                                 lambda x, y, tx=tx, ty=ty: (np.full(x.shape, tx), np.full(x.shape, ty)),
                                 f"translation ({tx}, {ty}) px"))
        # Diverging zoom about the centre: 1.9 px/frame at the left/right edges
        # (1.9 * h / w = 1.43 at top and bottom), like Barron's Diverging Tree.
        s = 1.0 + 1.9 / (w / 2.0)
        p0, p1 = frames(synth.warp(base, lambda qx, qy, s=s: (cx + (qx - cx) / s, cy + (qy - cy) / s)))
        seqs.append(Sequence("zoom", size, p0, p1,
                             lambda x, y, s=s, cx=cx, cy=cy: ((s - 1) * (x - cx), (s - 1) * (y - cy)),
                             f"zoom x{s:.4f} about the centre"))
        # Rotation about the centre: 2 px/frame at the corners.
        th = 2.0 / math.hypot(cx, cy)
        c, sn = math.cos(th), math.sin(th)
        p0, p1 = frames(synth.warp(base, lambda qx, qy: (cx + c * (qx - cx) + sn * (qy - cy),
                                                         cy - sn * (qx - cx) + c * (qy - cy))))
        seqs.append(Sequence("rotate", size, p0, p1,
                             lambda x, y, c=c, sn=sn, cx=cx, cy=cy: (
                                 cx + c * (x - cx) - sn * (y - cy) - x,
                                 cy + sn * (x - cx) + c * (y - cy) - y),
                             f"rotation {math.degrees(th):.3f} deg about the centre"))
    return seqs


def barron_ae_deg(u, v, ut, vt) -> np.ndarray:
    """Barron, Fleet & Beauchemin's angular error between (u, v, 1) and (ut, vt, 1)."""
    num = u * ut + v * vt + 1.0
    den = np.sqrt((u * u + v * v + 1.0) * (ut * ut + vt * vt + 1.0))
    return np.degrees(np.arccos(np.clip(num / den, -1.0, 1.0)))


def time_round_robin(methods: dict, repeats: int) -> dict:
    """Median wall and thread-CPU ms of each method. Each repeat runs every method once, in
    turn, so load from other processes on a shared machine hits all methods alike."""
    wall = {k: [] for k in methods}
    cpu = {k: [] for k in methods}
    for fn in methods.values():
        fn()  # warm-up
    for _ in range(repeats):
        for k, fn in methods.items():
            w0, c0 = time.perf_counter(), time.thread_time()
            fn()
            cpu[k].append((time.thread_time() - c0) * 1e3)
            wall[k].append((time.perf_counter() - w0) * 1e3)
    return {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in methods}


def _dense_at(flow, xs, ys):
    return flow[ys, xs, 0].astype(np.float64), flow[ys, xs, 1].astype(np.float64)


def run(sizes: list[str], repeats: int, params: FlowParams, cv_threads: int,
        include_reference: bool = True, log=print) -> dict:
    import cv2

    cv2.setNumThreads(cv_threads)
    core_c = FlowCore(params, backend="c")
    # For comparison, at the core's pixels: the architecture note's 7x7 refinement window,
    # and the paper's method alone (one level, candidates + parabola, no Gauss-Newton).
    variants = {
        "core C 7x7 GN": dataclasses.replace(params, refine_radius=3),
        "paper (eq.4+5)": dataclasses.replace(params, levels=1, refine_iters=0),
    }
    core_ref = FlowCore(params, backend="reference")
    rows: list[Row] = []
    identical_all = True
    for seq in make_sequences(sizes):
        f = core_c.compute(seq.prev, seq.curr)
        xs, ys = f.x.astype(np.int64), f.y.astype(np.int64)
        ut, vt = seq.truth(xs.astype(np.float64), ys.astype(np.float64))
        n = xs.size
        results = {}

        def score(method, u, v, valid, t, cand=None):
            ae = barron_ae_deg(u[valid], v[valid], ut[valid], vt[valid])
            epe = np.hypot(u[valid] - ut[valid], v[valid] - vt[valid])
            results[method] = Row(seq.name, seq.size, method, float(ae.mean()), float(epe.mean()),
                                  float(valid.sum() / max(n, 1)), t[1] if cv_threads == 1 else t[0],
                                  cand, wall_ms=t[0])

        all_valid = np.ones(n, bool)
        pts = np.stack([xs, ys], axis=1)
        p0 = pts.astype(np.float32).reshape(-1, 1, 2)
        dis = {name: cv2.DISOpticalFlow_create(preset) for name, preset in (
            ("DIS ultrafast", cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST),
            ("DIS fast", cv2.DISOPTICAL_FLOW_PRESET_FAST))}
        methods = {"core C": lambda: core_c.compute(seq.prev, seq.curr)}
        for label, variant in variants.items():
            methods[label] = lambda c=FlowCore(variant, backend="c"): c.compute(seq.prev, seq.curr, pts)
        for radius in (params.search_radius, FULL_RADIUS_PX):
            methods[f"full search R={radius}"] = lambda r=radius: fullsearch(
                seq.prev, seq.curr, xs, ys, r, params.patch_radius)
        for name, d in dis.items():
            methods[name] = lambda d=d: d.calc(seq.prev, seq.curr, None)
        methods["pyramidal LK"] = lambda: cv2.calcOpticalFlowPyrLK(
            seq.prev, seq.curr, p0, None, winSize=(15, 15), maxLevel=3)
        times = time_round_robin(methods, repeats)
        # slow ones, timed alone with fewer repeats
        times["Farneback"] = time_round_robin({"f": lambda: cv2.calcOpticalFlowFarneback(
            seq.prev, seq.curr, None, 0.5, 3, 15, 3, 5, 1.2, 0)}, max(1, repeats // 4))["f"]
        outs = {k: fn() for k, fn in methods.items()}
        outs["Farneback"] = cv2.calcOpticalFlowFarneback(seq.prev, seq.curr, None, 0.5, 3, 15, 3, 5, 1.2, 0)
        for k in ["core C", *variants]:
            fk = outs[k]
            valid = fk.quality >= fk_min_quality(k, params, variants)
            score(k, fk.u.astype(np.float64), fk.v.astype(np.float64), valid, times[k], fk.candidates_mean)
        if include_reference:
            t_ref = time_round_robin({"r": lambda: core_ref.compute(seq.prev, seq.curr)},
                                     max(1, repeats // 10))["r"]
            fr = core_ref.compute(seq.prev, seq.curr)
            fc = outs["core C"]
            identical_all &= all(np.array_equal(getattr(fc, k), getattr(fr, k))
                                 for k in ("x", "y", "u_q8", "v_q8", "quality", "candidates"))
            score("core reference", fr.u.astype(np.float64), fr.v.astype(np.float64),
                  fr.quality >= params.min_quality, t_ref, fr.candidates_mean)
        for radius in (params.search_radius, FULL_RADIUS_PX):
            u, v = outs[f"full search R={radius}"]
            score(f"full search R={radius}", u / 256.0, v / 256.0, all_valid,
                  times[f"full search R={radius}"], float((2 * radius + 1) ** 2))
        for name in dis:
            score(name, *_dense_at(outs[name], xs, ys), all_valid, times[name])
        score("Farneback", *_dense_at(outs["Farneback"], xs, ys), all_valid, times["Farneback"])
        p1, status, _ = outs["pyramidal LK"]
        d = (p1 - p0).reshape(-1, 2).astype(np.float64)
        score("pyramidal LK", d[:, 0], d[:, 1], status.reshape(-1) == 1, times["pyramidal LK"])

        full = results[f"full search R={FULL_RADIUS_PX}"].ms
        full_n = results[f"full search R={params.search_radius}"].ms
        uf, fast = results["DIS ultrafast"], results["DIS fast"]
        for r in results.values():
            r.ratios = {f"t/full R={FULL_RADIUS_PX}": r.ms / full, f"t/full R={params.search_radius}": r.ms / full_n,
                        "t/DIS uf": r.ms / uf.ms, "t/DIS fast": r.ms / fast.ms,
                        "AE/DIS uf": r.ae_deg / uf.ae_deg if uf.ae_deg > 0 else float("nan")}
            rows.append(r)
        log(_table([r for r in results.values()], header=f"{seq.name} {seq.size} "
                   f"{seq.prev.shape[1]}x{seq.prev.shape[0]}: {seq.note}, {n} pixels"))
    targets = _targets(rows, params)
    return {"rows": [asdict(r) for r in rows], "targets": targets,
            "bit_identical": identical_all if include_reference else None}


def fk_min_quality(label: str, params: FlowParams, variants: dict) -> int:
    return variants[label].min_quality if label in variants else params.min_quality


def _table(rows: list[Row], header: str) -> str:
    out = [header,
           f"  {'method':<18}{'AE deg':>8}{'EPE px':>8}{'dens':>6}{'cpu ms':>9}{'wall':>8}{'cand':>6}"
           f"{'t/fullR8':>9}{'t/fullR3':>9}{'t/DISuf':>8}{'t/DISf':>8}{'AE/DISuf':>9}"]
    for r in rows:
        q = r.ratios
        cand = f"{r.candidates_mean:6.1f}" if r.candidates_mean is not None else " " * 6
        vals = list(q.values())
        out.append(f"  {r.method:<18}{r.ae_deg:8.2f}{r.epe_px:8.3f}{r.density:6.2f}{r.ms:9.2f}{r.wall_ms:8.2f}{cand}"
                   f"{vals[0]:9.2f}{vals[1]:9.2f}{vals[2]:8.2f}{vals[3]:8.2f}{vals[4]:9.2f}")
    return "\n".join(out)


def _targets(rows: list[Row], params: FlowParams) -> dict:
    """Issue 3's targets for the default core ("core C"), each with its worst case."""
    core = [r for r in rows if r.method == "core C"]
    by = {(r.sequence, r.size, r.method): r for r in rows}

    def target(values, limit):
        if not values:
            return {"met": None, "worst": None, "limit": limit}
        worst = max(values)
        return {"met": worst <= limit, "worst": worst, "limit": limit}

    out = {}
    if params.search_radius == 3:
        out["mean candidates per pixel at N=3 <= 14"] = target([r.candidates_mean for r in core], 14)
    for radius in (FULL_RADIUS_PX, params.search_radius):
        out[f"time <= 0.25 x full search R={radius}"] = target(
            [r.ratios[f"t/full R={radius}"] for r in core], 0.25)
    out["AE <= DIS ultrafast AE (ratio)"] = target(
        [r.ae_deg / by[(r.sequence, r.size, "DIS ultrafast")].ae_deg for r in core], 1.0)
    out["time <= DIS fast at QVGA (ratio)"] = target(
        [r.ms / by[(r.sequence, r.size, "DIS fast")].ms for r in core if r.size == "qvga"], 1.0)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="robotapp bench flow", description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    ap.add_argument("--sizes", default="qvga,vga", help="comma list of: " + ",".join(SIZES))
    ap.add_argument("--repeats", type=int, default=21, help="timed runs per method (median)")
    ap.add_argument("--quick", action="store_true", help="QVGA only, 5 repeats")
    ap.add_argument("--no-reference", action="store_true", help="skip the slow NumPy reference")
    ap.add_argument("--cv-threads", type=int, default=1,
                    help="OpenCV threads (default 1: like for like with the single-threaded core)")
    args = ap.parse_args(argv if argv is not None else sys.argv[1:])
    sizes = ["qvga"] if args.quick else [s for s in args.sizes.split(",") if s]
    for s in sizes:
        if s not in SIZES:
            ap.error(f"unknown size {s!r}; choose from {', '.join(SIZES)}")
    repeats = 5 if args.quick else max(1, args.repeats)
    params = FlowParams()
    try:
        FlowCore(params, backend="c")
    except ImportError as exc:
        print(f"bench flow: the C kernel is not built ({exc}); run "
              "`python setup.py build_ext --inplace` or `pip install -e .`", file=sys.stderr)
        return 1
    import cv2

    print(f"robotapp bench flow: python {platform.python_version()}, numpy {np.__version__}, "
          f"opencv {cv2.__version__} ({args.cv_threads} thread(s)), {platform.machine()}, "
          f"median of {repeats} runs, noise sigma {NOISE_GREY} grey, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    if args.cv_threads == 1:
        print("times: 'cpu ms' (used in the ratios) = median CPU time of the calling thread, "
              "'wall' = median wall time; methods take turns within each repeat")
    else:
        print("times: OpenCV runs threads, so the ratios use wall time (column 'cpu ms' holds "
              "wall ms too); methods take turns within each repeat")
    print(f"core params: {params}")
    res = run(sizes, repeats, params, args.cv_threads, include_reference=not args.no_reference)
    print("targets (default core, worst sequence):")
    for k, v in res["targets"].items():
        verdict = {True: "met", False: "NOT met", None: "n/a"}[v["met"]]
        worst = "" if v["worst"] is None else f" (worst {v['worst']:.2f}, limit {v['limit']})"
        print(f"  {k}: {verdict}{worst}")
    if res["bit_identical"] is not None:
        print(f"C kernel and reference bit-identical on every sequence: {res['bit_identical']}")
    if args.json:
        res["params"] = asdict(params)
        res["command"] = "robotapp bench flow " + " ".join(argv if argv is not None else sys.argv[1:])
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0 if res["bit_identical"] in (True, None) else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
