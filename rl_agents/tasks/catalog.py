"""Every task by name and id, and its typed options; bad names and options list the valid ones.

Adding a task: one new module in `rl_agents/tasks/` (its options, episodes, rewards, features, presets, baseline
gains) and one line in `TASKS` below. Task modules import no simulator at module level, so this catalog is what
the policy runtime (`rl_agents.runtime`) and the planner load too; the environments are made by
`rl_agents.registry`.
"""

from __future__ import annotations

from typing import Any

from frames.safe_input import did_you_mean
from rl_agents.runtime.options import OptionError, build, coerce_all, field_names
from rl_agents.tasks.base import Task, TaskOptions
from rl_agents.tasks.follow_leader import FollowLeader
from rl_agents.tasks.formation import Formation
from rl_agents.tasks.goto import Goto
from rl_agents.tasks.hover import Hover
from rl_agents.tasks.moving_target import MovingTarget
from rl_agents.tasks.obstacle_pair import ObstaclePair
from rl_agents.tasks.source_seek import SourceSeek
from rl_agents.tasks.swap import Swap
from rl_agents.tasks.swarm_goto import SwarmGoto
from rl_agents.tasks.waypoints import Waypoints

TaskClass = type[Task[Any]]
# the registry: one line per task
TASKS: dict[str, TaskClass] = {cls.name: cls for cls in (
    Hover, Goto, SourceSeek, Waypoints, FollowLeader, Swap, ObstaclePair, MovingTarget, Formation, SwarmGoto)}
ENV_VERSION = 0
SINGLE_AGENT_TASKS = tuple(name for name, cls in TASKS.items() if not cls.multi_agent)
MULTI_AGENT_TASKS = tuple(name for name, cls in TASKS.items() if cls.multi_agent)


def env_id(task: str) -> str:
    """'source_seek' -> 'swarm/SourceSeek-v0'."""
    return f"swarm/{''.join(part.capitalize() for part in task.split('_'))}-v{ENV_VERSION}"


ENV_IDS = {env_id(t): t for t in TASKS}


class UnknownTaskError(OptionError):
    """A task name or id that is not registered; the message lists the valid ones."""


def task_names() -> list[str]:
    return list(TASKS)


def resolve_task(task: str | TaskClass) -> TaskClass:
    """A task class from its name ('swap', 'Swap'), its id ('swarm/Swap-v0') or the class itself."""
    if isinstance(task, type) and issubclass(task, Task):
        return task
    key = str(task)
    if key in ENV_IDS:
        key = ENV_IDS[key]
    key = key.strip().lower().replace("-", "_")
    if key not in TASKS:
        valid = ", ".join(f"{n} ({env_id(n)})" for n in TASKS)
        raise UnknownTaskError(f"unknown task {task!r}{did_you_mean(key, TASKS)}; valid tasks: {valid}")
    return TASKS[key]


def option_names(task: str | TaskClass) -> list[str]:
    return field_names(resolve_task(task).Options)


def option_values(task: str | TaskClass, options: dict[str, Any]) -> dict[str, Any]:
    """`options` (text or Python values) as their fields' types; `OptionError` naming a bad or unknown one."""
    cls = resolve_task(task)
    return coerce_all(cls.Options, options, f"task {cls.name!r}")


def make_options(task: str | TaskClass, **options: Any) -> TaskOptions:
    """The task's typed options with `options` applied (text such as ``"120"`` or Python values); an unknown
    option or a value of the wrong type raises `OptionError` (a ValueError) naming it."""
    cls = resolve_task(task)
    return build(cls.Options, options, f"task {cls.name!r}")
