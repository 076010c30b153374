"""The k smallest of a stream of distances, ranked as NumPy's stable argsort ranks them (nearer first, ties in
the order they came, NaN after everything), compiled (numba): shared by the neighbour and obstacle features."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def before(a: float, b: float) -> bool:
    """a sorts strictly before b in NumPy's order (NaN after everything)."""
    return a < b or (math.isnan(b) and not math.isnan(a))


@njit(cache=True, inline="always")
def keep_nearest(d: float, j: int, best_d: np.ndarray, best_j: np.ndarray, count: int, k: int) -> int:
    """Offer (d, j) to the sorted best_d / best_j[:count] (at most k kept, k >= 1); returns the new count.
    Strictly-before comparisons keep equal distances in the order they were offered, as a stable sort does."""
    if count == k and not before(d, best_d[k - 1]):
        return count
    p = count if count < k else k - 1                 # append, or replace the farthest kept
    while p > 0 and before(d, best_d[p - 1]):
        best_d[p], best_j[p] = best_d[p - 1], best_j[p - 1]
        p -= 1
    best_d[p], best_j[p] = d, j
    return min(count + 1, k)
