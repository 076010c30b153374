"""The planner's view of a policy's task: its features on telemetry and its start layout, from `PolicyMeta`.

Both come from the task's own definition (`rl_agents.tasks`, whose modules import no simulator), built with the
options the policy was trained with and sized for the vehicles that fly it. The training task itself (its rewards,
episodes and obstacles) is never built here.
"""

from __future__ import annotations

from rl_agents.runtime.features import StartLayout, TaskFeatures
from rl_agents.runtime.meta import PolicyError, PolicyMeta


def task_features(meta: PolicyMeta, n_agents: int) -> TaskFeatures:
    """The policy's task features (extra observations, setpoint headings) for `n_agents` vehicles."""
    from rl_agents.tasks.catalog import resolve_task
    cls = resolve_task(meta.task)
    return cls.Features(meta.options(n_agents), n_agents)


def start_layout(meta: PolicyMeta, n_agents: int, seed: int) -> StartLayout:
    """Starts and goals of the policy's task for `n_agents` vehicles, laid out as the training env does it."""
    from rl_agents.tasks.catalog import resolve_task
    cls = resolve_task(meta.task)
    layout = cls.start_layout(meta.options(n_agents), seed)
    if layout is None:
        raise PolicyError(f"task {meta.task!r} has no start layout to fly a cooperative flight from")
    return layout
