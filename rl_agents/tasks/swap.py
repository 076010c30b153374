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

from rl_agents.tasks.base import ReachTask, SlotInit, StartLayout, TaskOptions, TrainingPreset


@dataclass
class SwapOptions(TaskOptions):
    n_agents: int = 4
    episode_s: float = 15.0
    radius_m: float | None = None
    altitude_m: float = 1.5
    jitter_m: float = 0.1


def ring_radius(o: SwapOptions) -> float:
    """The start circle's radius (m): ``radius_m``, or max(1.2, 0.3 N) for N vehicles."""
    return float(o.radius_m) if o.radius_m is not None else max(1.2, 0.3 * o.n_agents)


def ring(o: SwapOptions, rotation_rad: float) -> np.ndarray:
    """(N, 3) evenly spaced points on the start circle at ``altitude_m``, the first at `rotation_rad`."""
    n, r = o.n_agents, ring_radius(o)
    ang = rotation_rad + 2 * math.pi * np.arange(n) / n
    return np.stack([r * np.cos(ang), r * np.sin(ang), np.full(n, o.altitude_m)], axis=1)


class Swap(ReachTask[SwapOptions]):
    name = "swap"
    Options = SwapOptions
    # a stronger safety-distance penalty (reward only; success still needs 0.25 m) and a narrower initial policy;
    # without them the agents learn to pass within 0.1 m and success stays near 0 (runs/swap_4_try1)
    preset = TrainingPreset(task={"physics_hz": 120.0, "proximity_penalty": 1.0, "safe_distance_m": 0.5},
                            config={"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                                    "lr_critic": 5e-4, "ent_coef_start": 0.001, "gamma": 0.99,
                                    "hidden_sizes": (128, 128), "log_std_init": -1.0})
    multi_agent = True
    hold_s = 0.5
    goal_radius_m = 0.15

    @property
    def radius(self) -> float:
        return ring_radius(self.o)

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        half = self.radius + 1.5
        return np.array([-half, -half, 0.3]), np.array([half, half, self.o.altitude_m + 2.0])

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        o, n = self.o, self.A
        points = ring(o, rng.uniform(-math.pi, math.pi))
        jit = o.jitter_m
        start = points + rng.uniform(-jit, jit, (n, 3))
        goal = np.stack([-points[:, 0], -points[:, 1], points[:, 2]], axis=1) + rng.uniform(-jit, jit, (n, 3))
        self.goal[e] = goal
        self.start_distances(e, start)
        return SlotInit(pos=start)

    @classmethod
    def start_layout(cls, options: SwapOptions, seed: int) -> StartLayout:
        """The start circle at a rotation drawn from `seed` and, as goals, the opposite points (no jitter)."""
        points = ring(options, np.random.default_rng(seed).uniform(-math.pi, math.pi))
        opposite = points.copy()
        opposite[:, :2] *= -1
        return StartLayout(points, opposite)
