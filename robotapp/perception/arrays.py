"""Small array helpers for the per-frame stages, where NumPy's call overhead on ~100-point
arrays costs more than the arithmetic."""
from __future__ import annotations

import numpy as np


def stack_columns(*cols: np.ndarray) -> np.ndarray:
    """np.stack(cols, axis=1) for a few 1-d arrays: the same array, at a fraction of
    np.stack's cost on the arrays of one frame."""
    out = np.empty((cols[0].size, len(cols)), np.result_type(*cols))
    for j, col in enumerate(cols):
        out[:, j] = col
    return out
