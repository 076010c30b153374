"""`SwarmParallelEnv`: any task as a PettingZoo ParallelEnv (one slot).

Agents are ``drone_0 .. drone_{N-1}``; an agent that crashes or leaves the arena is terminated and leaves
``agents`` while the others fly on. ``state()`` is the global state of the centralised critic. On the last step
every agent's info holds ``metrics`` (success, collisions, min_separation_m, time_to_goal_s, ...).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

from rl_agents.envs.core import SwarmCore
from rl_agents.runtime.observations import OBS_BOUND
from rl_agents.tasks.catalog import TaskClass, env_id, make_options, resolve_task


class SwarmParallelEnv(ParallelEnv):
    metadata = {"render_modes": [], "name": "swarm", "is_parallelizable": True}

    def __init__(self, task: str | TaskClass = "swap", seed: int = 0, render_mode: str | None = None,
                 **options: Any) -> None:
        cls = resolve_task(task)
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (headless), got {render_mode!r}")
        self.render_mode = render_mode
        self.core = SwarmCore(cls, make_options(cls, **options), n_slots=1, seed=seed)
        self.metadata = {**self.metadata, "name": env_id(cls.name)}
        self.task_name = cls.name
        self.obs_spec = self.core.obs_spec
        self.possible_agents = [f"drone_{i}" for i in range(self.core.A)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_spaces = {a: gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (self.core.obs_dim,), np.float32)
                            for a in self.possible_agents}
        self._act_spaces = {a: gym.spaces.Box(-1.0, 1.0, (self.core.act_dim,), np.float32)
                            for a in self.possible_agents}
        self.state_space = gym.spaces.Box(-np.inf, np.inf, (self.core.state_dim,), np.float32)
        self._state = np.zeros(self.core.state_dim, np.float32)
        self._seed: int | None = seed

    def observation_space(self, agent: str) -> gym.spaces.Box:
        """The same space object for an agent on every call, as PettingZoo requires."""
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gym.spaces.Box:
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is None and self._seed is not None:
            seed = self._seed
        self._seed = None
        obs, state, _ = self.core.reset(seed)
        self._state = state[0]
        self.agents = list(self.possible_agents)
        return {a: obs[0, i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        act = np.zeros((1, self.core.A, self.core.act_dim))
        for agent, agent_action in actions.items():
            act[0, self._index[agent]] = agent_action
        obs, state, rewards, terminated, truncated, alive, infos = self.core.step(act)
        self._state = state[0]
        acting = self.agents
        term = {a: bool(terminated[0] or not alive[0, self._index[a]]) for a in acting}
        trunc = {a: bool(truncated[0]) and not term[a] for a in acting}
        info: dict[str, dict] = {a: {} for a in acting}
        if "episode" in infos[0]:
            for a in acting:
                info[a] = {"metrics": infos[0]["episode"]}
        observations = {a: obs[0, self._index[a]] for a in acting}
        reward = {a: float(rewards[0, self._index[a]]) for a in acting}
        self.agents = [a for a in acting if not (term[a] or trunc[a])]
        return observations, reward, term, trunc, info

    def state(self) -> np.ndarray:
        return self._state.copy()

    def close(self) -> None:
        self.core.close()
