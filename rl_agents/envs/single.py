"""`SwarmGymEnv`: a single-agent task as a gymnasium Env (one slot, one agent).

``info`` always holds ``is_success`` (False until an episode ends successfully); on the last step of an episode
it also holds ``metrics``: success, collisions, time_to_goal_s, return, length, ...
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from rl_agents.envs.core import SwarmCore
from rl_agents.runtime.observations import OBS_BOUND
from rl_agents.tasks.catalog import TaskClass, make_options, resolve_task


class SwarmGymEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, task: str | TaskClass = "goto", seed: int = 0, render_mode: str | None = None,
                 **options: Any) -> None:
        cls = resolve_task(task)
        if cls.multi_agent:
            raise ValueError(f"task {cls.name!r} is multi-agent: use rl_agents.registry.make_parallel_env")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (headless), got {render_mode!r}")
        self.render_mode = render_mode
        self.core = SwarmCore(cls, make_options(cls, **options), n_slots=1, seed=seed)
        self.task_name = cls.name
        self.obs_spec = self.core.obs_spec
        self.observation_space = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (self.core.obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.core.act_dim,), np.float32)
        self._seed: int | None = seed

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None and self._seed is not None:
            seed, self._seed = self._seed, None       # the constructor's seed fixes the first episode
        obs, _, _ = self.core.reset(seed)
        return obs[0, 0], {"is_success": False}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, _, rewards, terminated, truncated, _, infos = self.core.step(np.asarray(action)[None, None])
        info: dict[str, Any] = {"is_success": False}
        if "episode" in infos[0]:
            info["metrics"] = infos[0]["episode"]
            info["is_success"] = bool(infos[0]["episode"]["success"])
        return obs[0, 0], float(rewards[0, 0]), bool(terminated[0]), bool(truncated[0]), info

    def close(self) -> None:
        self.core.close()
