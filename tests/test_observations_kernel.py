"""The compiled neighbour features against the NumPy form they replaced (tests/observation_reference.py), bit for
bit, on random scenes: swarms and slots of every size, fewer agents than neighbours asked for, dead agents, ties,
out-of-range neighbours, fixed-altitude (2-D) tasks, NaN and infinite estimates, non-contiguous inputs."""

from __future__ import annotations

import numpy as np
import pytest
from observation_reference import neighbor_features_numpy, obstacle_features_numpy

from rl_agents.runtime.observations import ObservationConfig, _neighbor_features, _obstacle_features


def _same_bits(got: np.ndarray, want: np.ndarray) -> bool:
    return got.shape == want.shape and got.dtype == want.dtype and got.tobytes() == want.tobytes()


def _scene(rng: np.random.Generator, lead: tuple[int, ...], a: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    spread = rng.choice([0.3, 3.0, 40.0])
    pos = rng.normal(0.0, spread, lead + (a, 3)) + [0.0, 0.0, 2.0]
    if a > 2 and rng.random() < 0.3:                  # exact ties: two agents at one point, or mirrored
        pos[..., 1, :] = pos[..., 0, :]
        pos[..., 2, :] = 2 * pos[..., 0, :] - pos[..., 1, :]
    if rng.random() < 0.2:                            # a quantised layout: many equal distances
        pos = np.round(pos)
    vel = rng.normal(0.0, 1.0, lead + (a, 3))
    alive = rng.random(lead + (a,)) < rng.choice([1.0, 0.7, 0.3])
    return pos, vel, alive


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")      # the NaN and inf estimates
@pytest.mark.parametrize("dims", [3, 2])
def test_the_compiled_neighbour_features_are_the_numpy_ones_bit_for_bit(dims: int) -> None:
    rng = np.random.default_rng(11 + dims)
    checked = 0
    for trial in range(400):
        lead = [(), (int(rng.integers(1, 9)),), (2, 3)][trial % 3]
        a = int(rng.choice([1, 2, 3, 5, 8, 16, 33]))
        cfg = ObservationConfig(dims=dims, k_neighbors=int(rng.integers(1, 9)),
                                neighbor_range_m=float(rng.choice([np.inf, 0.5, 3.0])),
                                pos_scale_m=float(rng.choice([1.0, 3.0, 0.7])),
                                vel_scale_m_s=float(rng.choice([1.0, 2.0])))
        pos, vel, alive = _scene(rng, lead, a)
        if trial % 5 == 0:
            alive = None
        if trial % 7 == 0 and a > 1:                  # a lost estimate
            pos[..., a - 1, rng.integers(0, 3)] = rng.choice([np.nan, np.inf])
        if trial % 4 == 0:                            # views into a wider array, as callers slice them
            wide = np.zeros(pos.shape[:-1] + (7,))
            wide[..., 2:5] = pos
            pos = wide[..., 2:5]
        got = _neighbor_features(cfg, pos, vel, alive)
        want = neighbor_features_numpy(cfg, pos, vel, alive)
        assert _same_bits(got, want), (trial, lead, a, cfg)
        checked += int(np.count_nonzero(got))
    assert checked > 10_000                           # the scenes had neighbours to report


def test_neighbours_at_the_same_distance_up_to_rounding_are_ranked_as_numpy_ranks_them() -> None:
    """Agent 0 at the origin, agent 1 at (x, y, z), agent 2 at (x, z, y): the same distance, but summed in
    floating point in different orders, so which is nearer depends on the order einsum adds the squares in."""
    rng = np.random.default_rng(5)
    xyz = rng.uniform(0.1, 3.0, (2000, 3))
    pos = np.zeros((2000, 3, 3))
    pos[:, 1] = xyz
    pos[:, 2] = xyz[:, [0, 2, 1]]
    vel = rng.normal(0.0, 1.0, pos.shape)
    cfg = ObservationConfig(k_neighbors=1)
    got = _neighbor_features(cfg, pos, vel, None)
    assert _same_bits(got, neighbor_features_numpy(cfg, pos, vel, None))
    second = np.isclose(got[:, 0, :3], pos[:, 2]).all(-1)      # agent 0's nearest is agent 2
    assert 0 < second.sum() < len(pos)                         # rounding decided both ways


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")      # the NaN and inf estimates
@pytest.mark.parametrize("dims", [3, 2])
def test_the_compiled_obstacle_features_are_the_numpy_ones_bit_for_bit(dims: int) -> None:
    rng = np.random.default_rng(23 + dims)
    checked = 0
    for trial in range(300):
        lead = [(), (int(rng.integers(1, 6)),), (2, 3)][trial % 3]
        a, m = int(rng.choice([1, 3, 16])), int(rng.choice([0, 1, 2, 5, 12]))
        cfg = ObservationConfig(dims=dims, k_obstacles=int(rng.integers(1, 6)),
                                obstacle_range_m=float(rng.choice([np.inf, 1.0, 4.0])),
                                pos_scale_m=float(rng.choice([1.0, 3.0])))
        pos = rng.normal(0.0, 3.0, lead + (a, 3)) + [0.0, 0.0, 2.0]
        rows = np.zeros(lead + (m, 7))
        rows[..., 0] = rng.integers(0, 3, lead + (m,))                  # box, cylinder, sphere
        rows[..., 1:4] = rng.normal(0.0, 3.0, lead + (m, 3))
        rows[..., 4:7] = rng.uniform(0.1, 1.0, lead + (m, 3))
        if m > 1 and trial % 3 == 0:
            rows[..., 1, :] = rows[..., 0, :]                             # two obstacles in one place: a tie
        if trial % 7 == 0:
            pos[..., 0, rng.integers(0, 3)] = rng.choice([np.nan, np.inf])
        got = _obstacle_features(cfg, pos, rows)
        want = obstacle_features_numpy(cfg, pos, rows)
        assert _same_bits(got, want), (trial, lead, a, m, cfg)
        checked += int(np.count_nonzero(got))
    assert checked > 5_000
