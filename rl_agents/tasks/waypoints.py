"""`waypoints` (thesis waypoint tracking): each vehicle flies through its own fixed sequence of points.

* Per vehicle ``n_waypoints`` (3) points, uniform in a ``area_m`` (4 m) square at 1-2 m height, consecutive points
  >= ``min_leg_m`` (1 m) apart; final points >= 0.6 m apart between vehicles. Starts random, >= 0.6 m apart.
* A waypoint counts as passed within ``waypoint_radius_m`` (0.2 m); the goal then moves to the next one.
* Actions: 3-D velocity. Observation: current waypoint - pos, velocity, k nearest neighbours, and extras: next
  waypoint - pos (3, zeros at the last) and the fraction of waypoints still ahead (1).
* Reward per agent: progress toward its current waypoint (0.1 per step at full speed), +1 per waypoint passed,
  +0.1 per step within 0.15 m of the last one, the common proximity/collision terms, +5 to all on success.
* Termination: every vehicle within 0.15 m of its last waypoint for 0.5 s, or all out; truncation at 25 s.
* Success: that, with zero collisions, nobody out, closest approach >= ``min_separation_m``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from rl_agents.errors import OptionError
from rl_agents.runtime.observations import ObservationConfig
from rl_agents.tasks.base import (
    REFERENCE_DT,
    ReachTask,
    SlotInit,
    StepContext,
    TaskOptions,
    TrainingPreset,
    sample_separated,
)


@dataclass
class WaypointsOptions(TaskOptions):
    n_agents: int = 2
    safety_guard: bool = True             # fly through the planner's safety guard (runtime.safety)
    episode_s: float = 25.0
    n_waypoints: int = 3
    area_m: float = 4.0
    min_leg_m: float = 1.0
    waypoint_radius_m: float = 0.2


class Waypoints(ReachTask[WaypointsOptions]):
    """The extras (next waypoint, progress) are episode state: the planner cannot compute them from telemetry."""

    name = "waypoints"
    Options = WaypointsOptions
    preset = TrainingPreset(task={"physics_hz": 120.0},
                            config={"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                                    "lr_critic": 5e-4, "ent_coef_start": 0.003, "hidden_sizes": (128, 128)})
    multi_agent = True
    hold_s = 0.5
    goal_radius_m = 0.15

    def __init__(self, options: WaypointsOptions, n_slots: int) -> None:
        super().__init__(options, n_slots)
        self.W = int(options.n_waypoints)
        if self.W < 1:
            raise OptionError("n_waypoints must be >= 1")
        self.wps = np.zeros((self.E, self.A, self.W, 3))
        self.idx = np.zeros((self.E, self.A), dtype=np.int64)

    def _box(self) -> tuple[np.ndarray, np.ndarray]:
        h = self.o.area_m / 2
        return np.array([-h, -h, 1.0]), np.array([h, h, 2.0])

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self._box()
        return lo - np.array([1.5, 1.5, 0.7]), hi + np.array([1.5, 1.5, 1.5])

    def obs_config(self) -> ObservationConfig:
        return dataclasses.replace(super().obs_config(), extra_dim=4,
                                   extra_names=("next_dx", "next_dy", "next_dz", "remaining"))

    def state_extra_dim(self) -> int:
        return self.A

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        lo, hi = self._box()
        start = sample_separated(rng, self.A, lo, hi, 0.6)
        finals = sample_separated(rng, self.A, lo, hi, 0.6)
        leg = self.o.min_leg_m
        for a in range(self.A):
            prev = start[a]
            for w in range(self.W - 1):
                for _ in range(1000):
                    q = rng.uniform(lo, hi)
                    if np.linalg.norm(q - prev) >= leg:
                        break
                self.wps[e, a, w] = prev = q
            self.wps[e, a, -1] = finals[a]
        self.idx[e] = 0
        self.goal[e] = self.wps[e, :, 0]
        self.start_distances(e, start)
        return SlotInit(pos=start)

    def reward(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        r, _ = super().reward(ctx)
        d = self.d_prev
        passed = (d < self.o.waypoint_radius_m) & (self.idx < self.W - 1) & ctx.alive
        if passed.any():
            self.idx += passed
            e_idx = np.arange(self.E)[:, None]
            self.goal = self.wps[e_idx, np.arange(self.A)[None], self.idx]
            self.d_prev = self._dist(ctx.pos)
            r = r + 1.0 * passed
        at_last = (self.idx == self.W - 1) & (self.d_prev < self.goal_radius_m)
        near_prev = self.near_bonus * (d < self.goal_radius_m) * (ctx.dt / REFERENCE_DT)
        r = np.where(self.idx == self.W - 1, r, r - near_prev)
        return r, at_last

    def extra_obs(self, ctx: StepContext) -> np.ndarray:
        nxt = np.minimum(self.idx + 1, self.W - 1)
        e_idx = np.arange(self.E)[:, None]
        rel = self.wps[e_idx, np.arange(self.A)[None], nxt] - ctx.pos[:, :self.A]
        rel = rel * (self.idx < self.W - 1)[..., None]
        remaining = (self.W - 1 - self.idx) / max(self.W - 1, 1)
        return np.concatenate([rel, remaining[..., None]], axis=-1)

    def state_extra(self, ctx: StepContext) -> np.ndarray:
        return self.idx / max(self.W - 1, 1)

    def episode_metrics(self, e: int) -> dict[str, float]:
        return {"waypoints_passed_frac": float(np.mean(self.idx[e] / max(self.W - 1, 1)))}
