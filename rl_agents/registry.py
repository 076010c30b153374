"""Task names, registered ids and options -> environments; bad names and options list the valid ones.

Every task is reachable by its name (``"swap"``) or its id (``"swarm/Swap-v0"``). Options are the fields of the
task's options dataclass (`rl_agents.tasks.base.TaskOptions` plus the task's own). The names themselves are
looked up in `rl_agents.tasks.catalog` (re-exported here); this module makes the environments.
"""

from __future__ import annotations

import functools
from typing import Any

from rl_agents.envs.parallel import SwarmParallelEnv
from rl_agents.envs.single import SwarmGymEnv
from rl_agents.envs.vec import SwarmVecEnv
from rl_agents.tasks.catalog import (
    ENV_IDS,
    MULTI_AGENT_TASKS,
    SINGLE_AGENT_TASKS,
    TASKS,
    TaskClass,
    UnknownTaskError,
    env_id,
    make_options,
    option_names,
    option_values,
    resolve_task,
    task_names,
)

__all__ = ["ENV_IDS", "MULTI_AGENT_TASKS", "SINGLE_AGENT_TASKS", "TASKS", "UnknownTaskError", "env_id", "make",
           "make_gym_env", "make_options", "make_parallel_env", "make_vec_env", "option_names", "option_values",
           "resolve_task", "task_names", "vec_env_factory"]


def make_vec_env(task: str | TaskClass, num_envs: int = 8, seed: int = 0, **options: Any) -> SwarmVecEnv:
    """A `SwarmVecEnv` (the MAPPO VecMAEnv protocol) of `num_envs` episodes in one world."""
    cls = resolve_task(task)
    return SwarmVecEnv(cls, make_options(cls, **options), num_envs=num_envs, seed=seed)


def vec_env_factory(task: str, num_envs: int = 8, seed: int = 0, **options: Any) -> functools.partial:
    """A picklable zero-argument factory of `make_vec_env` (for `SubprocVecMAEnv` workers). Options are checked now."""
    make_options(task, **options)
    return functools.partial(make_vec_env, task, num_envs, seed, **options)


def make_parallel_env(task: str | TaskClass, seed: int = 0, **options: Any) -> SwarmParallelEnv:
    """A PettingZoo ParallelEnv of any task (single-agent tasks give one agent)."""
    return SwarmParallelEnv(task, seed=seed, **options)


def make_gym_env(task: str | TaskClass, seed: int = 0, **options: Any) -> SwarmGymEnv:
    """A gymnasium Env of a single-agent task."""
    return SwarmGymEnv(task, seed=seed, **options)


def make(task: str | TaskClass, seed: int = 0, **options: Any) -> SwarmGymEnv | SwarmParallelEnv:
    """gymnasium Env for single-agent tasks, PettingZoo ParallelEnv for multi-agent ones."""
    cls = resolve_task(task)
    if cls.multi_agent:
        return make_parallel_env(cls, seed=seed, **options)
    return make_gym_env(cls, seed=seed, **options)
