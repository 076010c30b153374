"""`hover` (TRPO hover paper): recover from a disturbed start and hold a point.

* Goal: uniform in the 2 m cube (as `goto`); start: the goal plus a uniform offset of up to
  ``start_offset_m`` per axis, an initial velocity of up to ``start_speed_m_s`` per axis, and (attitude/motor
  levels) a random roll/pitch of up to ``start_tilt_deg``.
* Actions and observation: as `goto`.
* Reward per 0.1 s: ``0.1 max(0, 1 - d / 0.5) + 0.1 [d < 0.1] - 0.005 |body rates|`` (rad/s), -5 on a crash.
* Termination: crash; otherwise the episode runs its full ``episode_s`` (5 s): hovering is the task.
* Success: at the end of the episode the vehicle has been within 0.1 m of the goal for at least the last 1 s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rl_agents.tasks.base import REFERENCE_DT, SlotInit, StepContext
from rl_agents.tasks.goto import GotoBase, GotoOptions


@dataclass
class HoverOptions(GotoOptions):
    episode_s: float = 5.0
    start_offset_m: float = 0.3
    start_speed_m_s: float = 0.3
    start_tilt_deg: float = 10.0


class Hover(GotoBase[HoverOptions]):
    name = "hover"
    Options = HoverOptions
    terminate_on_success = False
    hold_s = 1.0

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        o, c, h = self.o, self.centre(), self.o.cube_m / 2
        goal = rng.uniform(c - h, c + h)
        start = goal + rng.uniform(-o.start_offset_m, o.start_offset_m, 3)
        self.goal[e, 0] = goal
        init = self._start_pose(e, rng, start)
        init.vel = rng.uniform(-o.start_speed_m_s, o.start_speed_m_s, (1, 3))
        return init

    def reward(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        d = np.linalg.norm(self.goal - ctx.pos[:, :1], axis=-1)
        near = d < self.goal_radius_m
        rates = np.linalg.norm(ctx.rates[:, :1], axis=-1)
        r = (0.1 * np.maximum(0.0, 1.0 - d / 0.5) + 0.1 * near - 0.005 * rates) * (ctx.dt / REFERENCE_DT)
        return r, near

