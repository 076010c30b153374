"""What a task computes from one step's vehicle states, in training and over MAVLink alike.

`StepContext` holds the states (true states in the env, telemetry in the planner). `TaskFeatures` is the part of a
task that only needs a `StepContext` and the task options: extra observation features and the heading to fly
velocity setpoints with. A task names its features class (`rl_agents.tasks.base.Task.Features`); the env calls it
on the simulator's states, the planner on telemetry, so both compute the same features with the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

if TYPE_CHECKING:
    from rl_agents.tasks.base import TaskOptions


@dataclass
class StepContext:
    """What a task sees after a policy step: states (E, V, ...) local ENU, live agents (E, A), time (E,) s.

    pos m, vel m/s, rot (E, V, 3, 3) body->world, rates (E, V, 3) rad/s FLU, actions (E, A, act_dim), ranges
    (E, V, 6) m (front, back, left, right, up, down), dt s between policy steps.
    """

    pos: np.ndarray
    vel: np.ndarray
    rot: np.ndarray
    rates: np.ndarray
    alive: np.ndarray
    t: np.ndarray
    dt: float
    actions: np.ndarray
    ranges: np.ndarray


class TaskFeatures:
    """A task's per-step features from a `StepContext`: none by default. Subclasses override what they add.

    Built from the options alone (no simulator, no episode state), for ``n_agents`` agents; ``extra_names``
    names the features `extra_obs` returns (the observation's ``extra`` field).
    """

    extra_names: ClassVar[tuple[str, ...]] = ()

    def __init__(self, options: TaskOptions, n_agents: int) -> None:
        self.options, self.n_agents = options, n_agents

    def names(self) -> tuple[str, ...]:
        """The extra features `extra_obs` returns with these options (empty: none)."""
        return self.extra_names

    def extra_obs(self, ctx: StepContext) -> np.ndarray | None:
        """Extra observation features (E, A, len(names())), or None for none."""
        return None

    def velocity_yaw(self, ctx: StepContext | None, vel: np.ndarray) -> np.ndarray | None:
        """Heading (E, V) rad ENU to fly velocity setpoints `vel` (E, V, 3) with; None holds yaw 0."""
        return None



@dataclass
class StartLayout:
    """Where a cooperative flight starts and where each vehicle goes: (n, 3) ENU m each, vehicle i -> goal i."""

    starts: np.ndarray
    goals: np.ndarray
