"""Task names, registered ids and options -> environments; bad names and options list the valid ones.

Every task is reachable by its name (``"swap"``) or its id (``"swarm/Swap-v0"``). Options are the fields of the
task's options dataclass (`rl_agents.tasks.base.TaskOptions` plus the task's own).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

from rl_agents import ENV_IDS, MULTI_AGENT_TASKS, SINGLE_AGENT_TASKS, env_id
from rl_agents.errors import OptionError
from rl_agents.tasks.base import Task, TaskOptions
from rl_agents.tasks.follow_leader import FollowLeader
from rl_agents.tasks.formation import Formation
from rl_agents.tasks.goto import Goto
from rl_agents.tasks.hover import Hover
from rl_agents.tasks.moving_target import MovingTarget
from rl_agents.tasks.obstacle_pair import ObstaclePair
from rl_agents.tasks.source_seek import SourceSeek
from rl_agents.tasks.swap import Swap
from rl_agents.tasks.waypoints import Waypoints

TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (Hover, Goto, SourceSeek, Waypoints, FollowLeader, Swap,
                                                          ObstaclePair, MovingTarget, Formation)}
assert set(TASKS) == set(SINGLE_AGENT_TASKS + MULTI_AGENT_TASKS)


class UnknownTaskError(ValueError):
    """A task name or id that is not registered; the message lists the valid ones."""

    user_error = True      # swarm_cli prints it as one line, exit 2


def task_names() -> list[str]:
    return list(TASKS)


def resolve_task(task: str | type[Task]) -> type[Task]:
    """A task class from its name ('swap', 'Swap'), its id ('swarm/Swap-v0') or the class itself."""
    if isinstance(task, type) and issubclass(task, Task):
        return task
    key = str(task)
    if key in ENV_IDS:
        key = ENV_IDS[key]
    key = key.strip().lower().replace("-", "_")
    if key not in TASKS:
        valid = ", ".join(f"{n} ({env_id(n)})" for n in TASKS)
        raise UnknownTaskError(f"unknown task {task!r}; valid tasks: {valid}")
    return TASKS[key]


def option_names(task: str | type[Task]) -> list[str]:
    return [f.name for f in dataclasses.fields(resolve_task(task).Options)]


def make_options(task: str | type[Task], **options: Any) -> TaskOptions:
    """The task's options with `options` applied; an unknown option raises ValueError listing the valid ones."""
    cls = resolve_task(task)
    valid = option_names(cls)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise OptionError(f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} for task "
                         f"{cls.name!r}; valid options: {', '.join(valid)}")
    return cls.Options(**options)


def make_vec_env(task: str | type[Task], num_envs: int = 8, seed: int = 0, **options: Any):
    """A `SwarmVecEnv` (the MAPPO VecMAEnv protocol) of `num_envs` episodes in one world."""
    from rl_agents.envs.vec import SwarmVecEnv
    cls = resolve_task(task)
    return SwarmVecEnv(cls, make_options(cls, **options), num_envs=num_envs, seed=seed)


def vec_env_factory(task: str, num_envs: int = 8, seed: int = 0, **options: Any) -> functools.partial:
    """A picklable zero-argument factory of `make_vec_env` (for `SubprocVecMAEnv` workers). Options are checked now."""
    make_options(task, **options)
    return functools.partial(make_vec_env, task, num_envs, seed, **options)


def make_parallel_env(task: str | type[Task], seed: int = 0, **options: Any):
    """A PettingZoo ParallelEnv of any task (single-agent tasks give one agent)."""
    from rl_agents.envs.parallel import SwarmParallelEnv
    return SwarmParallelEnv(task, seed=seed, **options)


def make_gym_env(task: str | type[Task], seed: int = 0, **options: Any):
    """A gymnasium Env of a single-agent task."""
    from rl_agents.envs.single import SwarmGymEnv
    return SwarmGymEnv(task, seed=seed, **options)


def make(task: str | type[Task], seed: int = 0, **options: Any):
    """gymnasium Env for single-agent tasks, PettingZoo ParallelEnv for multi-agent ones."""
    cls = resolve_task(task)
    if cls.multi_agent:
        return make_parallel_env(cls, seed=seed, **options)
    return make_gym_env(cls, seed=seed, **options)
