"""Which vehicle takes which slot: the assignment with the least total straight-line distance.

The Hungarian method (Kuhn-Munkres with potentials, O(n^3)), written here because the project does not depend on
SciPy (`scipy.optimize.linear_sum_assignment` solves the same problem). In the plane, the assignment with the
least total distance never has two straight paths crossing, so vehicles flying straight to their slots do not
meet on the way.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def min_cost_assignment(cost: np.ndarray) -> list[int]:
    """For each row i of a square cost matrix, its column, minimising the sum of the chosen costs."""
    c = np.asarray(cost, dtype=float)
    n = c.shape[0]
    if c.shape != (n, n):
        raise ValueError(f"cost must be square, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("cost must be finite")
    inf = np.inf
    u, v = np.zeros(n + 1), np.zeros(n + 1)        # row and column potentials (index 0 is the sentinel)
    match = np.zeros(n + 1, dtype=int)             # match[j]: the row (1-based) holding column j, 0 free
    way = np.zeros(n + 1, dtype=int)
    for i in range(1, n + 1):
        match[0] = i
        j0 = 0
        minv = np.full(n + 1, inf)
        used = np.zeros(n + 1, dtype=bool)
        while True:                                # grow an alternating tree from row i to a free column
            used[j0] = True
            i0 = match[j0]
            free = ~used[1:]
            cur = c[i0 - 1] - u[i0] - v[1:]
            better = free & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            cand = np.where(free, minv[1:], inf)
            j1 = int(np.argmin(cand)) + 1
            delta = cand[j1 - 1]
            u[match[used]] += delta
            v[used] -= delta
            minv[1:][free] -= delta
            j0 = j1
            if match[j0] == 0:
                break
        while j0:                                  # flip the path
            j1 = way[j0]
            match[j0] = match[j1]
            j0 = j1
    out = [0] * n
    for j in range(1, n + 1):
        out[match[j] - 1] = j - 1
    return out


def assign_slots(starts: Sequence[Sequence[float]], slots: Sequence[Sequence[float]]) -> list[int]:
    """For each start position, the index of its slot, with the least total distance (`min_cost_assignment`)."""
    a, b = np.asarray(starts, dtype=float), np.asarray(slots, dtype=float)
    if len(a) != len(b):
        raise ValueError(f"{len(a)} starts but {len(b)} slots")
    if len(a) == 0:
        return []
    return min_cost_assignment(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1))
