"""The neighbour and obstacle features as they were written in NumPy, before the compiled kernels
(`rl_agents.runtime.neighbor_kernel`, `obstacle_kernel.nearest_obstacle_features`) replaced them: the oracle
they are compared with, bit for bit (tests/test_observations_kernel.py). Not used by the product."""

from __future__ import annotations

import numpy as np

from rl_agents.runtime.observations import ObservationConfig, nearest_neighbors, nearest_obstacle_points


def neighbor_features_numpy(c: ObservationConfig, pos: np.ndarray, vel: np.ndarray,
                            alive: np.ndarray | None) -> np.ndarray:
    d, k = c.dims, c.k_neighbors
    idx, mask = nearest_neighbors(pos, k, alive, c.neighbor_range_m, d)
    lead = pos.shape[:-2]
    a = pos.shape[-2]
    flat = idx.reshape(lead + (a * k,))
    other_pos = np.take_along_axis(pos[..., :d], flat[..., None], axis=-2).reshape(lead + (a, k, d))
    other_vel = np.take_along_axis(vel[..., :d], flat[..., None], axis=-2).reshape(lead + (a, k, d))
    m = mask[..., None]
    rel_p = (other_pos - pos[..., None, :d]) / c.pos_scale_m * m
    rel_v = (other_vel - vel[..., None, :d]) / c.vel_scale_m_s * m
    feats = np.concatenate([rel_p, rel_v, m.astype(float)], axis=-1)
    return feats.reshape(lead + (a, k * (2 * d + 1)))


def obstacle_features_numpy(c: ObservationConfig, pos: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    d, k = c.dims, c.k_obstacles
    lead, a = pos.shape[:-2], pos.shape[-2]
    m_count = obstacles.shape[-2]
    feats = np.zeros(lead + (a, k, d + 1))
    if m_count == 0:
        return feats.reshape(lead + (a, k * (d + 1)))
    points, dist = nearest_obstacle_points(pos, obstacles)
    if d == 2:   # fixed altitude: horizontal distance decides
        dist = np.linalg.norm(points[..., :2] - pos[..., None, :2], axis=-1)
    kk = min(k, m_count)
    order = np.argsort(dist, axis=-1, kind="stable")[..., :kk]
    near = np.take_along_axis(points, order[..., None], axis=-2)[..., :d]
    dsel = np.take_along_axis(dist, order, axis=-1)
    mask = (dsel <= c.obstacle_range_m)[..., None]
    feats[..., :kk, :d] = (near - pos[..., None, :d]) / c.pos_scale_m * mask
    feats[..., :kk, d] = mask[..., 0]
    return feats.reshape(lead + (a, k * (d + 1)))
