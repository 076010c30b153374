"""Each agent's k nearest live neighbours as observation features, compiled (numba): the work behind
`rl_agents.runtime.observations`'s "neighbors" field, which NumPy did in a dozen calls on (E, A, A) arrays (half
of a `swarm_goto` observation).

The arithmetic and the order are the NumPy form's, so the features are the same bit for bit
(`tests/test_observations_kernel.py` compares the two): squared distances summed as `np.einsum` sums a 3-vector,
(x^2 + z^2) + y^2; neighbours ranked as a stable argsort ranks them (`ranking_kernel`: nearer first, ties by
index, NaN last); padding and masked slots computed from agent 0 and multiplied by 0.0, as the NumPy form does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rl_agents.runtime.ranking_kernel import keep_nearest


@njit(cache=True)
def neighbor_features(pos: np.ndarray, vel: np.ndarray, alive: np.ndarray, k: int, dims: int, range2: float,
                      pos_scale: float, vel_scale: float, out: np.ndarray) -> None:
    """out[b, i] = the features of agent i's k nearest live others: per neighbour (pos_j - pos_i) / pos_scale,
    (vel_j - vel_i) / vel_scale (first `dims` axes each) and 1.0, zeros where there is none within
    sqrt(range2). pos, vel (B, A, 3); alive (B, A) bool; out (B, A, k (2 dims + 1))."""
    n_b, a = pos.shape[0], pos.shape[1]
    kk = min(k, max(a - 1, 0))
    best_d = np.empty(max(kk, 1))
    best_j = np.empty(max(kk, 1), dtype=np.int64)
    width = 2 * dims + 1
    for b in range(n_b):
        for i in range(a):
            count = 0
            for j in range(a if kk > 0 else 0):
                if not alive[b, j]:
                    d2 = math.inf
                elif j == i:
                    d2 = math.inf + _dist2(pos, b, i, j, dims)      # NumPy's d2 + inf on the diagonal: NaN stays
                else:
                    d2 = _dist2(pos, b, i, j, dims)
                count = keep_nearest(d2, j, best_d, best_j, count, kk)
            for s in range(k):
                near = s < kk and best_d[s] <= range2
                j = best_j[s] if near else 0
                m = 1.0 if near else 0.0
                o = s * width
                for r in range(dims):
                    out[b, i, o + r] = (pos[b, j, r] - pos[b, i, r]) / pos_scale * m
                    out[b, i, o + dims + r] = (vel[b, j, r] - vel[b, i, r]) / vel_scale * m
                out[b, i, o + 2 * dims] = m


@njit(cache=True, inline="always")
def _dist2(pos: np.ndarray, b: int, i: int, j: int, dims: int) -> float:
    dx, dy = pos[b, j, 0] - pos[b, i, 0], pos[b, j, 1] - pos[b, i, 1]
    if dims == 2:
        return dx * dx + dy * dy
    dz = pos[b, j, 2] - pos[b, i, 2]
    return (dx * dx + dz * dz) + dy * dy
