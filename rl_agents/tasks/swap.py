"""`swap` (thesis position swap): N vehicles on a circle fly to the antipodal point, through each other's paths.

* Starts: evenly spaced on a horizontal circle of radius ``radius_m`` (default max(1.2, 0.3 N) m) at
  ``altitude_m``, random rotation, +-``jitter_m`` per axis; goal of vehicle i: the start point opposite it.
* Actions: 3-D velocity (vehicles may use altitude to pass). Observation: goal - pos (3), velocity (3),
  the ``k_neighbors`` (3) nearest vehicles within 3 m (rel pos, rel vel, mask).
* Reward per agent: progress toward its goal, 0.1 per step at full speed, +0.1 per step within 0.15 m, the
  common proximity and collision terms (`rl_agents.tasks.base`), +5 to all on success.
* Termination: every vehicle within 0.15 m of its goal for 0.5 s, or all out; truncation at 15 s.
* Success: that, with zero collisions, nobody out, and a closest approach >= ``min_separation_m`` (0.25 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rl_agents.tasks.base import ReachTask, SlotInit, TaskOptions


@dataclass
class SwapOptions(TaskOptions):
    n_agents: int = 4
    episode_s: float = 15.0
    radius_m: float | None = None
    altitude_m: float = 1.5
    jitter_m: float = 0.1


class Swap(ReachTask):
    name = "swap"
    Options = SwapOptions
    multi_agent = True
    hold_s = 0.5
    goal_radius_m = 0.15

    @property
    def radius(self) -> float:
        r = self.o.radius_m  # type: ignore[attr-defined]
        return float(r) if r is not None else max(1.2, 0.3 * self.A)

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        half = self.radius + 1.5
        return np.array([-half, -half, 0.3]), np.array([half, half, self.o.altitude_m + 2.0])  # type: ignore[attr-defined]

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        o, n, r = self.o, self.A, self.radius
        ang = rng.uniform(-math.pi, math.pi) + 2 * math.pi * np.arange(n) / n
        ring = np.stack([r * np.cos(ang), r * np.sin(ang), np.full(n, o.altitude_m)], axis=1)  # type: ignore[attr-defined]
        jit = o.jitter_m  # type: ignore[attr-defined]
        start = ring + rng.uniform(-jit, jit, (n, 3))
        goal = np.stack([-ring[:, 0], -ring[:, 1], ring[:, 2]], axis=1) + rng.uniform(-jit, jit, (n, 3))
        self.goal[e] = goal
        self.start_distances(e, start)
        return SlotInit(pos=start)
