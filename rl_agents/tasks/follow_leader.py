"""`follow_leader` (thesis follow-the-leader with obstacles): followers trail a scripted leader through pillars.

* The leader is a real simulated vehicle (an NPC, not an agent) flying a smooth west-to-east path (x -4 -> 4 m,
  a random sinusoidal weave in y) at ``leader_speed_m_s`` (0.5), at fixed altitude ``altitude_m`` (1.5 m).
* ``n_obstacles`` (5) cylinders (r = 0.25 m) are placed each episode >= 0.3 m (surface) from the leader's path and
  >= 1 m apart, so the leader never touches one but the followers' slots may pass through them.
* Follower k's goal: the leader's actual position + its slot in a V behind the leader (0.6 m back, 0.5 m to the
  side per rank), rotated with the path heading; its velocity: the leader's planned velocity.
* Actions: 2-D velocity. Observation: goal - pos, goal velocity, velocity, k nearest vehicles (the leader
  included), the 2 nearest obstacle points within 2 m.
* Reward: tracking (`rl_agents.tasks.base.TrackingTask`) plus the common terms; contact with the leader counts.
* Termination: all out; otherwise the episode runs ``episode_s`` (22 s; the leader's path takes 16-19 s).
* Success: mean tracking error after ``warmup_s`` (2 s) <= ``error_threshold_m`` (0.4 m), zero collisions,
  closest approach (leader included) >= ``min_separation_m``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rl_agents.runtime.observations import ObservationConfig
from rl_agents.tasks.base import (
    FieldGains,
    SlotInit,
    StepContext,
    TrackingOptions,
    TrackingTask,
    cylinders,
    resolved_policy_hz,
)

if TYPE_CHECKING:
    from sitl.scenario import Obstacle

PATH_X = (-4.0, 4.0)


@dataclass
class FollowLeaderOptions(TrackingOptions):
    n_agents: int = 2
    safety_guard: bool = True             # fly through the planner's safety guard (runtime.safety)
    episode_s: float = 22.0
    altitude_m: float = 1.5
    leader_speed_m_s: float = 0.5
    n_obstacles: int = 5
    obstacle_radius_m: float = 0.25
    warmup_s: float = 2.0
    error_threshold_m: float = 0.4


def v_slots(n: int) -> np.ndarray:
    """(n, 2) follower slots (back, left) behind the leader: a V, alternating sides."""
    k = np.arange(n)
    rank = k // 2 + 1
    side = np.where(k % 2 == 0, 1.0, -1.0)
    return np.stack([-0.6 * rank, 0.5 * rank * side], axis=1)


class FollowLeader(TrackingTask[FollowLeaderOptions]):
    name = "follow_leader"
    Options = FollowLeaderOptions
    baseline_gains = FieldGains(r_agent=0.45, k_agent=1.0)   # the slots sit close together: push at short range
    fixed_altitude_m = 1.5
    n_npcs = 1

    def __init__(self, options: FollowLeaderOptions, n_slots: int) -> None:
        super().__init__(options, n_slots)
        self.fixed_altitude_m = float(options.altitude_m)
        self.slots = v_slots(self.A)
        self.dt = 1.0 / resolved_policy_hz(options)
        self.T = int(round(options.episode_s / self.dt))
        self.plan = np.zeros((self.E, self.T + 1, 3))
        self.plan_vel = np.zeros((self.E, self.T + 1, 3))
        self.heading = np.zeros(self.E)
        self.k = np.zeros(self.E, dtype=np.int64)

    def obstacles(self) -> tuple[Obstacle, ...]:
        return cylinders(self.o.n_obstacles, self.o.obstacle_radius_m)

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-6.5, -4.5, 0.3]), np.array([6.5, 4.5, 3.0])

    def obs_config(self) -> ObservationConfig:
        return dataclasses.replace(super().obs_config(), goal_vel=True, k_obstacles=2, obstacle_range_m=2.0)

    def state_extra_dim(self) -> int:
        return 2 * len(self.obstacles())

    def _plan(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        o = self.o
        x = np.linspace(*PATH_X, 400)
        y0, amp, waves, ph = rng.uniform(-1, 1), rng.uniform(0.3, 0.8), rng.uniform(0.5, 1.2), rng.uniform(0, 2 * np.pi)
        y = y0 + amp * np.sin(2 * np.pi * waves * (x - PATH_X[0]) / (PATH_X[1] - PATH_X[0]) + ph) - amp * np.sin(ph)
        seg = np.hypot(np.diff(x), np.diff(y))
        s = np.concatenate([[0.0], np.cumsum(seg)])
        t = np.arange(self.T + 1) * self.dt
        dist = np.minimum(t * o.leader_speed_m_s, s[-1])
        px, py = np.interp(dist, s, x), np.interp(dist, s, y)
        z = np.full_like(px, o.altitude_m)
        plan = np.stack([px, py, z], axis=1)
        vel = np.gradient(plan, self.dt, axis=0)
        vel[dist >= s[-1]] = 0.0
        return plan, vel

    def _obstacle_centres(self, rng: np.random.Generator, plan: np.ndarray) -> np.ndarray:
        o = self.o
        m = len(self.obstacles())
        r = o.obstacle_radius_m
        out: list[np.ndarray] = []
        for _ in range(5000):
            if len(out) == m:
                break
            q = rng.uniform([-2.5, -2.5], [2.5, 2.5])
            if np.min(np.linalg.norm(plan[:, :2] - q, axis=1)) < r + 0.3:
                continue
            if out and np.min(np.linalg.norm(np.array(out) - q, axis=1)) < 1.0:
                continue
            out.append(q)
        while len(out) < m:                       # no room: park the rest far off the course
            out.append(np.array([0.0, 4.0 + 0.8 * len(out)]))
        return np.array(out)

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        plan, vel = self._plan(rng)
        self.plan[e], self.plan_vel[e] = plan, vel
        centres = self._obstacle_centres(rng, plan)
        m = len(centres)
        c3 = np.concatenate([centres, np.full((m, 1), 1.5)], axis=1)
        self.obstacle_rows[e, :, 1:4] = c3
        self.k[e] = 0
        self.heading[e] = math.atan2(vel[0, 1], vel[0, 0])
        self._reset_metrics(e)
        goals = self._slot_goals(plan[0][None], np.array([self.heading[e]]))[0]
        self.goal[e], self.goal_vel[e] = goals, vel[0]
        start = goals + np.concatenate([rng.uniform(-0.2, 0.2, (self.A, 2)), np.zeros((self.A, 1))], axis=1)
        start[:, 0] = np.minimum(start[:, 0], plan[0, 0] - 0.35)
        return SlotInit(pos=np.concatenate([start, plan[:1]], axis=0), obstacle_centres=c3)

    def _slot_goals(self, leader: np.ndarray, heading: np.ndarray) -> np.ndarray:
        c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
        bx, ly = self.slots[:, 0][None], self.slots[:, 1][None]
        rel = np.stack([c * bx - s * ly, s * bx + c * ly, np.zeros_like(c * bx)], axis=-1)
        return leader[:, None, :] + rel

    def advance(self, t: np.ndarray) -> None:
        self.k = np.minimum(np.round(t / self.dt).astype(np.int64), self.T)
        v = self.plan_vel[np.arange(self.E), self.k]
        moving = np.linalg.norm(v[:, :2], axis=1) > 1e-6
        self.heading = np.where(moving, np.arctan2(v[:, 1], v[:, 0]), self.heading)
        self.goal_vel = np.repeat(v[:, None], self.A, axis=1)

    def npc_velocity(self, ctx: StepContext) -> np.ndarray:
        idx = np.arange(self.E)
        k = np.minimum(self.k + 1, self.T)
        target, v = self.plan[idx, k], self.plan_vel[idx, k]
        cmd = v + 1.0 * (target - ctx.pos[:, self.A])
        cmd[:, 2] = 0.0
        return cmd[:, None, :]

    def reward(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        self.goal = self._slot_goals(ctx.pos[:, self.A], self.heading)
        return super().reward(ctx)

    def state_extra(self, ctx: StepContext) -> np.ndarray:
        return self.obstacle_rows[:, :, 1:3].reshape(self.E, -1) / 4.0
