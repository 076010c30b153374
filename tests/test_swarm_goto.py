"""The general cooperative task `swarm_goto`: layouts, arena, mixed swarm sizes, moving goals, the size-independent
critic, eval options and the setpoint-jerk metric."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rl_agents.baselines import evaluate
from rl_agents.errors import OptionError
from rl_agents.mappo.config import MAPPOConfig
from rl_agents.mappo.networks import PooledCritic
from rl_agents.registry import make_vec_env
from rl_agents.runtime.observations import nearest_obstacle_points, obstacle_array
from rl_agents.tasks.swarm_goto import LAYOUTS, arena_half_m, sample_layout, scenario_obstacles


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("n", [2, 8, 32])
def test_every_layout_keeps_spacing_box_and_obstacle_clearance(layout: str, n: int) -> None:
    shapes, lo_a, hi_a = scenario_obstacles("obstacle_course")
    rows = obstacle_array(shapes)
    lo, hi = np.array([lo_a[0] + 0.7, lo_a[1] + 0.7, 1.0]), np.array([hi_a[0] - 0.7, hi_a[1] - 0.7, 2.0])
    for seed in range(5):
        starts, goals = sample_layout(np.random.default_rng(seed), layout, n, lo, hi, 0.8, rows, 0.5)
        for pts in (starts, goals):
            assert pts.shape == (n, 3)
            assert (pts >= lo - 1e-9).all() and (pts <= hi + 1e-9).all()
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n) * 99
            assert d.min() >= 0.8 - 1e-9
            _, dist = nearest_obstacle_points(pts, rows)
            assert dist.min() >= 0.5 - 1e-9


def test_ring_layout_swaps_through_the_centre() -> None:
    lo, hi = np.array([-4.0, -4.0, 1.0]), np.array([4.0, 4.0, 2.0])
    starts, goals = sample_layout(np.random.default_rng(3), "ring", 8, lo, hi, 0.8, np.zeros((0, 7)), 0.5)
    centre = starts[:, :2].mean(0)
    # every goal is (about) the start reflected through the ring's centre
    assert np.allclose(goals[:, :2], 2 * centre - starts[:, :2], atol=0.25)


def test_arena_and_episode_length_grow_with_the_swarm() -> None:
    small, big = make_vec_env("swarm_goto", num_envs=1, n_agents=4), make_vec_env("swarm_goto", num_envs=1, n_agents=32)
    try:
        assert big.core.arena_hi[0] > small.core.arena_hi[0]
        assert big.core.arena_hi[0] == pytest.approx(arena_half_m(32))
        assert big.core.o.episode_s > small.core.o.episode_s
        # the observation does not depend on the swarm size: one policy flies both
        assert big.obs_spec.to_dict() == small.obs_spec.to_dict()
    finally:
        small.close()
        big.close()


def test_mixed_sizes_park_the_unused_agents_and_can_still_succeed() -> None:
    env = make_vec_env("swarm_goto", num_envs=4, seed=1, n_agents=8, min_agents=2)
    try:
        obs, state, alive = env.reset(seed=1)
        counts = alive.sum(1)
        assert counts.min() >= 2 and counts.max() <= 8
        assert (obs[~alive] == 0).all()                       # parked agents see nothing and are nobody's neighbour
        core = env.core
        assert (core.active == alive).all()
    finally:
        env.close()
    r = evaluate("swarm_goto", "baseline", episodes=12, seed=4, num_envs=4, n_agents=8, min_agents=2, layout="uniform")
    eps = r["episode_list"]
    assert any(e["agents"] < 8 for e in eps)
    assert any(e["success"] and e["agents"] < 8 for e in eps)
    assert all(e["deaths"] <= e["agents"] for e in eps)


def test_moving_goals_drift_at_their_speed_and_are_observed() -> None:
    env = make_vec_env("swarm_goto", num_envs=2, seed=0, n_agents=4, goal_speed_m_s=0.5)
    try:
        obs, _, _ = env.reset(seed=0)
        task = env.core.task
        g0, v = task.goal.copy(), task.goal_vel.copy()
        speed = np.linalg.norm(v[..., :2], axis=-1)
        assert (speed > 0.1).all() and (speed <= 0.5 + 1e-9).all()
        sl = env.obs_spec.slices()["goal_vel"]
        assert np.allclose(obs[..., sl], v / env.obs_spec.config.vel_scale_m_s, atol=1e-6)
        for _ in range(5):
            env.step(np.zeros((2, 4, 3)))
        moved = np.linalg.norm(task.goal - g0, axis=-1)
        assert np.allclose(moved, speed * 0.5, atol=0.02)     # 5 steps of 0.1 s
    finally:
        env.close()


def test_pooled_critic_is_size_independent_and_permutation_equivariant() -> None:
    torch.manual_seed(0)
    row = 9
    critic = PooledCritic(row, (32, 32))
    for a in (2, 4, 32):
        rows = torch.randn(5, a, row)
        rows[..., -1] = 1.0
        state = torch.cat([rows.reshape(5, -1), torch.rand(5, 1)], dim=-1)
        v = critic(state)
        assert v.shape == (5, a)
        perm = torch.randperm(a)
        state_p = torch.cat([rows[:, perm].reshape(5, -1), state[:, -1:]], dim=-1)
        assert torch.allclose(critic(state_p), v[:, perm], atol=1e-5)
    with pytest.raises(ValueError, match="state size"):
        critic(torch.zeros(1, 2 * row + 3))


def test_pooled_critic_needs_the_per_agent_state() -> None:
    from rl_agents.mappo.trainer import MAPPOTrainer
    env = make_vec_env("swap", num_envs=1, n_agents=2)
    try:
        with pytest.raises(ValueError, match="critic_state"):
            MAPPOTrainer(env, MAPPOConfig(critic="pooled"))
    finally:
        env.close()
    with pytest.raises(OptionError, match="critic"):
        MAPPOConfig(critic="attention")


def test_a_policy_trained_on_mixed_sizes_evaluates_at_another_size_without_the_training_mix(tmp_path) -> None:
    from rl_agents.evaluation import evaluate_checkpoint
    from rl_agents.training import train_task
    result = train_task("swarm_goto", steps=100_000, seed=0, envs=4, out=tmp_path / "run", log=None,
                        max_wall_s=0.01, options={"n_agents": 4, "min_agents": 2, "imitation_steps": 0,
                                                  "rollout_steps": 16, "critic_warmup_iterations": 0})
    assert result.agent_steps == 16 * 4 * 4     # --max-wall-s: one iteration, then final.pt
    report = evaluate_checkpoint("swarm_goto", result.checkpoint, episodes=2, seed=99, agents=6, num_envs=2)
    assert report["n_agents"] == 6
    # the training mix (random obstacles, moving goals, mixed sizes) is not what eval flies by default
    assert report["options"].get("scenario", "empty") == "empty"
    assert report["options"].get("min_agents", 0) == 0
    assert report["policy"]["episodes"] == 2
    assert math.isfinite(report["policy"]["setpoint_jerk"])


def test_setpoint_jerk_is_the_mean_setpoint_change_per_tick() -> None:
    flip = {"sign": 1.0}

    def bang_bang(obs: np.ndarray) -> np.ndarray:
        flip["sign"] *= -1.0
        a = np.zeros(obs.shape[:-1] + (3,))
        a[..., 2] = 0.5 * flip["sign"]          # climb rate +-0.5 m/s: a change of 1 m/s every tick
        return a

    r = evaluate("swarm_goto", bang_bang, episodes=1, seed=0, num_envs=1, n_agents=2, episode_s=2.0)
    assert r["setpoint_jerk"] == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize(("option", "value", "match"), [
    ("layout", "zigzag", "layout"), ("scenario", "moon", "scenario"), ("min_agents", 9, "min_agents"),
    ("moving_share", 1.5, "moving_share"), ("goal_speed_m_s", -1, "goal_speed")])
def test_bad_options_name_the_option(option: str, value: object, match: str) -> None:
    with pytest.raises(OptionError, match=match):
        make_vec_env("swarm_goto", num_envs=1, n_agents=8, **{option: value})
