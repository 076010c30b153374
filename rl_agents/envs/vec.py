"""`SwarmVecEnv`: the VecMAEnv protocol of `rl_agents.mappo` over any task, single- or multi-agent.

E episodes run as slots of one packed world (`rl_agents.envs.sim.PackedSim`), so a single process steps many
vehicles per physics tick. A finished slot resets at once and its infos carry ``final_obs``, ``final_state`` and
``episode`` (return, length, success, collisions, min_separation_m, time_to_goal_s, ...).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rl_agents.envs.core import SwarmCore
from rl_agents.tasks.base import TaskOptions
from rl_agents.tasks.catalog import TaskClass


class SwarmVecEnv:
    """num_envs episodes of num_agents agents; obs (E, A, obs_dim), state (E, state_dim), actions (E, A, act_dim)."""

    def __init__(self, task_cls: TaskClass, options: TaskOptions, num_envs: int = 8, seed: int = 0) -> None:
        self.core = SwarmCore(task_cls, options, n_slots=num_envs, seed=seed)
        self.task_name = task_cls.name
        self.options = options
        self.num_envs, self.num_agents = num_envs, self.core.A
        self.obs_dim, self.state_dim, self.act_dim = self.core.obs_dim, self.core.state_dim, self.core.act_dim
        self.obs_spec = self.core.obs_spec
        self.action_spec = self.core.action_spec()
        self.seed = seed

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.core.reset(self.seed if seed is None else seed)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, list[dict[str, Any]]]:
        obs, state, rewards, terminated, truncated, alive, infos = self.core.step(actions)
        dones = terminated | truncated
        if dones.any():
            slots = np.flatnonzero(dones)
            for e in slots:
                infos[e]["final_obs"], infos[e]["final_state"] = obs[e].copy(), state[e].copy()
            self.core.reset_slots(slots)
            obs, state, alive = self.core.observe()
        return obs, state, rewards, dones, truncated & ~terminated, alive, infos

    def close(self) -> None:
        self.core.close()
