"""`obstacle_pair` (thesis two-drone obstacles): two vehicles cross a random pillar field to goals on the far side.

* Fixed altitude ``altitude_m`` (1.5 m), 2-D velocity actions. ``n_obstacles`` (6) cylinders of radius
  ``obstacle_radius_m`` (0.3 m), centres uniform in a ``field_m`` (5 m) square, >= 2 r + ``min_gap_m`` (0.6 m)
  apart, re-drawn every episode.
* Starts at x = -4 m, goals at x = +4 m, y uniform in [-2, 2] (>= 0.8 m apart); the goals' order in y is the
  reverse of the starts', so the paths cross inside the field.
* Observation: goal - pos (2), velocity (2), k nearest neighbours, the 3 nearest obstacle surface points within
  2 m (rel pos, mask). Global state adds the obstacle centres.
* Reward per agent: progress toward the goal (0.1 per step at full speed), +0.1 per step within 0.2 m, the common
  proximity/collision terms, +5 to all on success.
* Termination: both within 0.2 m of their goals for 0.5 s, or all out; truncation at 25 s.
* Success: that, with zero collisions (pillars included), nobody out, closest approach >= ``min_separation_m``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rl_agents.runtime.observations import ObservationConfig
from rl_agents.tasks.base import ReachTask, SlotInit, StepContext, TaskOptions, cylinders, sample_separated

if TYPE_CHECKING:
    from sitl.scenario import Obstacle


@dataclass
class ObstaclePairOptions(TaskOptions):
    n_agents: int = 2
    safety_guard: bool = True             # fly through the planner's safety guard (runtime.safety)
    episode_s: float = 25.0
    altitude_m: float = 1.5
    n_obstacles: int = 6
    obstacle_radius_m: float = 0.3
    field_m: float = 5.0
    min_gap_m: float = 0.6
    k_obstacles: int = 3


class ObstaclePair(ReachTask[ObstaclePairOptions]):
    name = "obstacle_pair"
    Options = ObstaclePairOptions
    multi_agent = True
    fixed_altitude_m = 1.5
    hold_s = 0.5
    goal_radius_m = 0.2

    def __init__(self, options: ObstaclePairOptions, n_slots: int) -> None:
        super().__init__(options, n_slots)
        self.fixed_altitude_m = float(options.altitude_m)

    def obstacles(self) -> tuple[Obstacle, ...]:
        return cylinders(self.o.n_obstacles, self.o.obstacle_radius_m)

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-6.0, -4.0, 0.3]), np.array([6.0, 4.0, 3.0])

    def obs_config(self) -> ObservationConfig:
        return dataclasses.replace(super().obs_config(), k_obstacles=self.o.k_obstacles, obstacle_range_m=2.0)

    def state_extra_dim(self) -> int:
        return 2 * len(self.obstacles())

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        o = self.o
        z = o.altitude_m
        h = o.field_m / 2
        m = len(self.obstacles())
        r = o.obstacle_radius_m
        centres = sample_separated(rng, m, np.array([-h, -h]), np.array([h, h]), 2 * r + o.min_gap_m)
        ys = np.sort(sample_separated(rng, self.A, np.array([-2.0]), np.array([2.0]), 0.8)[:, 0])
        yg = np.sort(sample_separated(rng, self.A, np.array([-2.0]), np.array([2.0]), 0.8)[:, 0])[::-1]
        perm = rng.permutation(self.A)
        start = np.stack([np.full(self.A, -4.0), ys[perm], np.full(self.A, z)], axis=1)
        self.goal[e] = np.stack([np.full(self.A, 4.0), yg[perm], np.full(self.A, z)], axis=1)
        self.start_distances(e, start)
        c3 = np.concatenate([centres, np.full((m, 1), 1.5)], axis=1)
        self.obstacle_rows[e, :, 1:4] = c3
        return SlotInit(pos=start, obstacle_centres=c3)

    def state_extra(self, ctx: StepContext) -> np.ndarray:
        return self.obstacle_rows[:, :, 1:3].reshape(self.E, -1) / 4.0
