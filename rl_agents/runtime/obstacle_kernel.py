"""Nearest surface point of an obstacle row, compiled (numba): the geometry behind
`rl_agents.runtime.observations.nearest_obstacle_points` and the safety guard's obstacle rule.

An obstacle row is (kind, cx, cy, cz, a, b, h) as `obstacle_array` builds it: a box of half-sizes (a, b, h), a
vertical cylinder of radius a and half-height h, or a sphere of radius a. The arithmetic is the NumPy form's, in
its order (a 3-vector norm sums x^2 + y^2 first, then z^2), so the points and distances are the same bit for bit
(`tests/test_safety_guard.py` compares the two).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rl_agents.runtime.ranking_kernel import keep_nearest

BOX, CYLINDER = 0.0, 1.0           # the kind codes of `observations.OBSTACLE_BOX` / `OBSTACLE_CYLINDER`; else sphere


@njit(cache=True, inline="always")
def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@njit(cache=True)
def nearest_point(px: float, py: float, pz: float, row: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, distance) of the surface point of obstacle `row` nearest to (px, py, pz); the point itself and
    distance 0 inside."""
    kind, cx, cy, cz, a, b, h = row[0], row[1], row[2], row[3], row[4], row[5], row[6]
    if kind == BOX:
        x = _clip(px, cx - a, cx + a)
        y = _clip(py, cy - b, cy + b)
        z = _clip(pz, cz - h, cz + h)
    elif kind == CYLINDER:
        dx, dy = px - cx, py - cy
        rxy = math.sqrt(dx * dx + dy * dy)
        scale = a / max(rxy, 1e-12) if rxy > a else 1.0
        x = cx + dx * scale
        y = cy + dy * scale
        z = _clip(pz, cz - h, cz + h)
    else:
        dx, dy, dz = px - cx, py - cy, pz - cz
        r = math.sqrt((dx * dx + dy * dy) + dz * dz)
        if r > a:
            f = a / max(r, 1e-12)
            x, y, z = cx + dx * f, cy + dy * f, cz + dz * f
        else:
            x, y, z = px, py, pz
    ex, ey, ez = x - px, y - py, z - pz
    return x, y, z, math.sqrt((ex * ex + ey * ey) + ez * ez)


@njit(cache=True)
def nearest_points(pos: np.ndarray, rows: np.ndarray, points: np.ndarray, dist: np.ndarray) -> None:
    """points[b, i, m], dist[b, i, m] = nearest_point(pos[b, i], rows[b, m]) for pos (B, A, 3), rows (B, M, 7)."""
    for bi in range(pos.shape[0]):
        for i in range(pos.shape[1]):
            px, py, pz = pos[bi, i, 0], pos[bi, i, 1], pos[bi, i, 2]
            for m in range(rows.shape[1]):
                x, y, z, d = nearest_point(px, py, pz, rows[bi, m])
                points[bi, i, m, 0] = x
                points[bi, i, m, 1] = y
                points[bi, i, m, 2] = z
                dist[bi, i, m] = d


@njit(cache=True)
def nearest_obstacle_features(pos: np.ndarray, points: np.ndarray, dist: np.ndarray, k: int, dims: int,
                              range_m: float, pos_scale: float, out: np.ndarray) -> None:
    """out[b, i, s] = (the s-th nearest obstacle point - pos) / pos_scale (first `dims` axes) and 1.0, for the
    min(k, M) nearest (as a stable argsort of the distances ranks them; horizontal distances when dims == 2),
    multiplied by 0.0 beyond range_m; out (B, A, k, dims + 1) must start zeroed (slots past M stay 0)."""
    n_b, a, m_n = points.shape[0], points.shape[1], points.shape[2]
    kk = min(k, m_n)
    best_d = np.empty(max(kk, 1))
    best_m = np.empty(max(kk, 1), dtype=np.int64)
    for b in range(n_b):
        for i in range(a):
            count = 0
            for m in range(m_n if kk > 0 else 0):
                if dims == 2:
                    dx, dy = points[b, i, m, 0] - pos[b, i, 0], points[b, i, m, 1] - pos[b, i, 1]
                    d = math.sqrt(dx * dx + dy * dy)
                else:
                    d = dist[b, i, m]
                count = keep_nearest(d, m, best_d, best_m, count, kk)
            for s in range(kk):
                f = 1.0 if best_d[s] <= range_m else 0.0
                for r in range(dims):
                    out[b, i, s, r] = (points[b, i, best_m[s], r] - pos[b, i, r]) / pos_scale * f
                out[b, i, s, dims] = f
