"""Small numpy helpers for hot paths and grids.

numpy's axis-0 reductions of a tall, narrow (N, k) array (``a.min(0)``) run as strided loops
without SIMD: for N = 20k, k = 2 they take ~1 ms, 15-40x longer than k reductions of the
columns. Every per-frame and per-decision bounding box goes through :func:`column_min` /
:func:`column_max` instead.
"""

import numpy as np


def column_min(a: np.ndarray) -> np.ndarray:
    """``a.min(axis=0)`` of a non-empty (N, k) array, one contiguous-speed reduction per column."""
    a = np.asarray(a)
    return np.array([a[:, j].min() for j in range(a.shape[1])], dtype=a.dtype)


def column_max(a: np.ndarray) -> np.ndarray:
    """``a.max(axis=0)`` of a non-empty (N, k) array (see :func:`column_min`)."""
    a = np.asarray(a)
    return np.array([a[:, j].max() for j in range(a.shape[1])], dtype=a.dtype)


def has_4_neighbour(mask: np.ndarray) -> np.ndarray:
    """Cells with a 4-neighbour in ``mask`` (the grid edge has none beyond it)."""
    out = np.zeros_like(mask, dtype=bool)
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out
