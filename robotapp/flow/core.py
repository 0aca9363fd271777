"""FlowCore: the fixed-point optical-flow core of seed 000, section 2 (see README.md)."""
from __future__ import annotations

import dataclasses
import importlib
import logging
from dataclasses import dataclass

import numpy as np

from . import reference

log = logging.getLogger(__name__)

BACKENDS = ("auto", "c", "reference")
MAX_SIDE_PX = 32767     # the C kernel keeps row offsets in 16 bits
_OUTPUTS = ("x", "y", "u_q8", "v_q8", "quality", "candidates", "evaluations")


@dataclass(frozen=True)
class FlowParams:
    """Tunables of the core; the defaults are the robot's setting.

    search_radius  N: candidates lie in [-N, N]^2 around the prediction, px at each level
    patch_radius   n: eq. 4 cost over a (2n+1)^2 patch of gradient features
    levels         pyramid levels, finest included (a level needs both sides >= 8 px)
    min_gradient   least |Ex| + |Ey| of a selected pixel, 2 x grey/px (range 0..510)
    max_points     most pixels selected per frame (bounds the cost of a frame)
    cell_px        grid cell of the selection, px; 0 = sized so there are ~max_points cells
    refine_radius  Gauss-Newton window (2r+1)^2 after the candidate search
    refine_iters   Gauss-Newton steps at the finest level (0: candidates and parabola only)
    min_quality    vectors with quality below this are dropped (0 keeps all)
    grid_cell_px   coarse levels track one pixel per cell of this size (their own px);
                   0 = sized for about max_points / 4 cells at level 1
    coarse_refine_iters  Gauss-Newton steps at coarse levels (at most refine_iters)
    """

    search_radius: int = 3
    patch_radius: int = 1
    levels: int = 3
    min_gradient: int = 12
    max_points: int = 600
    cell_px: int = 0
    refine_radius: int = 4
    refine_iters: int = 2
    min_quality: int = 0
    grid_cell_px: int = 0
    coarse_refine_iters: int = 1

    # Inclusive bounds (a class constant: no annotation, so not a field). The C kernel's
    # fixed buffers and the int32/int64 ranges of README.md's scale table rely on them.
    _RANGES = {
        "search_radius": (1, 15),
        "patch_radius": (0, 7),
        "levels": (1, 8),
        "min_gradient": (0, 510),
        "max_points": (1, 1 << 22),
        "cell_px": (0, 1 << 16),
        "refine_radius": (1, 7),
        "refine_iters": (0, 16),
        "min_quality": (0, (1 << 31) - 1),
        "grid_cell_px": (0, 1 << 16),
        "coarse_refine_iters": (0, 16),
    }

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"FlowParams.{f.name} must be an int, got {value!r}")
            lo, hi = self._RANGES[f.name]
            if not lo <= value <= hi:
                raise ValueError(f"FlowParams.{f.name}={value} is outside [{lo}, {hi}]")
            object.__setattr__(self, f.name, int(value))

    def as_c_tuple(self) -> tuple[int, ...]:
        return (self.search_radius, self.patch_radius, self.levels, self.min_gradient,
                self.max_points, self.cell_px, self.refine_radius, self.refine_iters,
                self.grid_cell_px, self.coarse_refine_iters)


@dataclass(frozen=True)
class FlowResult:
    """Flow at pixels of prev. u_q8, v_q8 in 1/256 px per frame (x right, y down)."""

    x: np.ndarray
    y: np.ndarray
    u_q8: np.ndarray
    v_q8: np.ndarray
    quality: np.ndarray
    candidates: np.ndarray      # eq. 4 candidate-set size per vector, finest level
    candidates_mean: float      # mean candidates per tracked pixel, finest level
    evaluations_mean: float     # mean cost evaluations (candidates + parabola neighbours)
    n_tracked: int              # pixels tracked before the min_quality cut
    backend: str

    @property
    def u(self) -> np.ndarray:
        return (self.u_q8 / 256.0).astype(np.float32)

    @property
    def v(self) -> np.ndarray:
        return (self.v_q8 / 256.0).astype(np.float32)

    def __len__(self) -> int:
        return int(self.x.size)


def _load_c():
    return importlib.import_module("robotapp.flow._flowcore")


class FlowCore:
    """compute(prev_u8, curr_u8, points=None) -> FlowResult, by the C kernel or the reference."""

    def __init__(self, params: FlowParams | None = None, backend: str = "auto") -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.params = params if params is not None else FlowParams()
        self._c = None
        if backend in ("auto", "c"):
            try:
                self._c = _load_c()
            except ImportError as exc:
                if backend == "c":
                    raise
                log.warning("flow: C kernel robotapp.flow._flowcore unavailable (%s); "
                            "using the NumPy reference (slow)", exc)
        self.backend = "c" if self._c is not None else "reference"
        self._c_params = self.params.as_c_tuple()
        # API_VERSION 2 returns the sums of candidates and evaluations with the count; a
        # kernel built from older source returns the count only (still correct, a bit slower)
        self._c_sums = getattr(self._c, "API_VERSION", 1) >= 2
        if self._c is not None and not self._c_sums:
            log.warning("flow: robotapp.flow._flowcore was built from older source; rebuild it "
                        "(pip install -e .) for its faster interface")

    def compute(self, prev_u8: np.ndarray, curr_u8: np.ndarray, points=None) -> FlowResult:
        prev = np.asarray(prev_u8)
        curr = np.asarray(curr_u8)
        if prev.dtype != np.uint8 or curr.dtype != np.uint8:
            raise ValueError(f"frames must be uint8, got {prev.dtype} and {curr.dtype}")
        if prev.ndim != 2 or prev.shape != curr.shape or prev.size == 0:
            raise ValueError(f"frames must be 2-D of one non-empty size, got {prev.shape} "
                             f"and {curr.shape}")
        if max(prev.shape) > MAX_SIDE_PX:
            raise ValueError(f"frames must be at most {MAX_SIDE_PX} px a side, got {prev.shape}")
        prev = np.ascontiguousarray(prev)
        curr = np.ascontiguousarray(curr)
        pts = None
        if points is not None:
            pts = np.asarray(points)
            if pts.ndim != 2 or pts.shape[1] != 2 or not np.issubdtype(pts.dtype, np.integer):
                raise ValueError(f"points must be an integer (P, 2) array of x, y; got "
                                 f"{pts.dtype} {pts.shape}")
            h, w = prev.shape
            if pts.size and (pts[:, 0].min() < 0 or pts[:, 0].max() >= w
                             or pts[:, 1].min() < 0 or pts[:, 1].max() >= h):
                raise ValueError(f"points must lie inside the {w}x{h} frame")
            pts = np.ascontiguousarray(pts, np.int32)
        outs, cand_sum, eval_sum = self._run(prev, curr, pts)
        n = outs[0].size
        # exact integer sums: the same floats as the arrays' .mean()
        cand_mean = cand_sum / n if n else 0.0
        eval_mean = eval_sum / n if n else 0.0
        if self.params.min_quality > 0:
            keep = outs[4] >= self.params.min_quality
            outs = [a[keep] for a in outs]
        x, y, u_q8, v_q8, quality, candidates, _ = outs
        return FlowResult(
            x=x, y=y, u_q8=u_q8, v_q8=v_q8, quality=quality, candidates=candidates,
            candidates_mean=cand_mean, evaluations_mean=eval_mean, n_tracked=n,
            backend=self.backend,
        )

    def _run(self, prev: np.ndarray, curr: np.ndarray, pts):
        """The outputs in _OUTPUTS' order and the sums of candidates and evaluations. The C
        path does little per frame in Python: after a kernel run the interpreter's data are
        out of cache, so each NumPy call costs several microseconds (a VGA frame is ~1 ms)."""
        if self._c is None:
            raw = reference.compute(prev, curr, pts, self.params)
            return ([raw[k] for k in _OUTPUTS], int(raw["candidates"].sum()),
                    int(raw["evaluations"].sum()))
        cap = len(pts) if pts is not None else self.params.max_points
        block = np.empty((len(_OUTPUTS), cap), np.int32)   # one allocation for the seven outputs
        res = self._c.compute(prev, curr, prev.shape[0], prev.shape[1], self._c_params, pts, *block)
        if not self._c_sums:
            out = block[:, :res]
            return out, int(out[5].sum()), int(out[6].sum())
        n, cand_sum, eval_sum = res
        return (block if n == cap else block[:, :n]), cand_sum, eval_sum
