"""`source_seek` (DQN nano-drone report): find a source in the 20 x 20 m room with five pillars.

* World: `sitl/scenarios/room.yaml` (five 0.5 m-radius cylinders, walls); fixed altitude ``altitude_m`` (1 m);
  2-D velocity actions, the autopilot holds the altitude.
* Start and source: uniform in the free space, ``clearance_m`` from pillars and walls, at least
  ``min_start_source_m`` apart.
* Observation: four horizontal range finders (front, back, left, right; / 4 m, 1 = nothing in range), the
  distance (/ 5 m, clipped at 3) and bearing (sin, cos) to the source, and the own velocity (2).
* ``yaw_to_travel``: the vehicle turns to face its velocity setpoint, so the front ray looks where it flies
  (with a fixed heading the four rays leave the diagonals blind: a pillar at 45 degrees first enters a ray
  0.21 m away); the heading (sin, cos) and each ray's hit point in the world frame (/ 4 m, x and y) are then
  appended to the observation, so the policy need not learn the rotation between body rays and world bearing.
* Reward: progress toward the source, 0.1 per step at full speed;
  ``-obstacle_penalty clip((obstacle_safe_m - nearest range) / (obstacle_safe_m - 0.15), 0, 1)`` per step near
  obstacles (defaults 0.05 and 0.5 m); -5 on any contact (the episode ends); +5 on success.
* Termination: success, any contact, leaving the room; truncation at ``episode_s`` (60 s).
* Success: within ``success_radius_m`` (1 m) of the source, horizontally, without any contact.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from frames import RANGE_DIRECTIONS_FLU, rotate_xy, yaw_from_matrix
from rl_agents.runtime.observations import ObservationConfig
from rl_agents.tasks.base import (
    REFERENCE_DT,
    ReachTask,
    SlotInit,
    StepContext,
    TaskFeatures,
    TaskOptions,
    TrainingPreset,
)

if TYPE_CHECKING:
    from sitl.scenario import Obstacle

HEADING_FEATURES = ("heading_sin", "heading_cos", *(f"ray_{r}_{a}" for r in ("front", "back", "left", "right")
                                                    for a in ("x", "y")))


@dataclass
class SourceSeekOptions(TaskOptions):
    episode_s: float = 60.0
    altitude_m: float = 1.0
    clearance_m: float = 0.6
    min_start_source_m: float = 3.0
    success_radius_m: float = 1.0
    obstacle_penalty: float = 0.05
    obstacle_safe_m: float = 0.5
    yaw_to_travel: bool = False   # head where the velocity setpoint points (the front ray looks ahead)


class SourceSeekFeatures(TaskFeatures):
    """With ``yaw_to_travel``: the heading and the four horizontal rays' hit points in the world frame as extra
    observations, and setpoint headings along the velocity. Without it: nothing."""

    def __init__(self, options: TaskOptions, n_agents: int) -> None:
        super().__init__(options, n_agents)
        self.yaw_to_travel = isinstance(options, SourceSeekOptions) and options.yaw_to_travel

    def names(self) -> tuple[str, ...]:
        return HEADING_FEATURES if self.yaw_to_travel else ()

    def extra_obs(self, ctx: StepContext) -> np.ndarray | None:
        if not self.yaw_to_travel:
            return None
        a = self.n_agents
        yaw = yaw_from_matrix(ctx.rot[:, :a])
        reach = ctx.ranges[:, :a, :4] / 4.0                            # / range_max_m, like the ranges field
        rays = rotate_xy(RANGE_DIRECTIONS_FLU[:4, :2], yaw[..., None])  # front, back, left, right in the world
        hits = (rays * reach[..., None]).reshape(reach.shape[:-1] + (8,))
        return np.concatenate([np.sin(yaw)[..., None], np.cos(yaw)[..., None], hits], axis=-1)

    def velocity_yaw(self, ctx: StepContext | None, vel: np.ndarray) -> np.ndarray | None:
        if not self.yaw_to_travel:
            return None
        travel = np.arctan2(vel[..., 1], vel[..., 0])
        if ctx is None:
            return travel
        current = yaw_from_matrix(ctx.rot)
        return np.where(np.linalg.norm(vel[..., :2], axis=-1) > 0.05, travel, current)


class SourceSeek(ReachTask[SourceSeekOptions]):
    name = "source_seek"
    Options = SourceSeekOptions
    Features = SourceSeekFeatures
    reads_ranges = True            # its reward and extras read the range finders
    preset = TrainingPreset(task={"physics_hz": 120.0},
                            config={"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                                    "lr_critic": 5e-4, "ent_coef_start": 0.003, "gamma": 0.99,
                                    "hidden_sizes": (128, 128)})
    fixed_altitude_m = 1.0
    near_bonus = 0.0

    def __init__(self, options: SourceSeekOptions, n_slots: int) -> None:
        from sitl.scenario import load_scenario  # training side only (the planner never builds the task)
        self.room = load_scenario("room")
        super().__init__(options, n_slots)
        self.goal_radius_m = options.success_radius_m
        self.fixed_altitude_m = float(options.altitude_m)
        self.pillars = np.array([[*o.pos_m[:2], o.radius_m] for o in self.room.obstacles if o.kind == "cylinder"])

    def obstacles(self) -> tuple[Obstacle, ...]:
        return tuple(self.room.obstacles)

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-10.5, -10.5, 0.15]), np.array([10.5, 10.5, 2.9])

    def obs_config(self) -> ObservationConfig:
        names = self.features.names()
        return ObservationConfig(dims=2, goal="polar", vel_scale_m_s=self.o.max_speed_m_s, n_ranges=4,
                                 range_max_m=4.0, pos_scale_m=5.0, extra_dim=len(names), extra_names=names)

    def free_point(self, rng: np.random.Generator) -> np.ndarray:
        c = self.o.clearance_m
        lim = 10.0 - c
        for _ in range(10_000):
            q = rng.uniform(-lim, lim, 2)
            if np.all(np.linalg.norm(self.pillars[:, :2] - q, axis=1) >= self.pillars[:, 2] + c):
                return q
        raise RuntimeError("no free point in the room")

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        o = self.o
        alt = o.altitude_m
        source = self.free_point(rng)
        while True:
            start = self.free_point(rng)
            if np.linalg.norm(start - source) >= o.min_start_source_m:
                break
        self.goal[e, 0] = [source[0], source[1], alt]
        pos = np.array([[start[0], start[1], alt]])
        self.start_distances(e, pos)
        return SlotInit(pos=pos)

    def reward(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        r, near = super().reward(ctx)
        o = self.o
        closest = ctx.ranges[:, :1, :4].min(-1)
        safe = o.obstacle_safe_m
        near_obstacle = np.clip((safe - closest) / max(safe - 0.15, 1e-3), 0.0, 1.0)
        return r - o.obstacle_penalty * near_obstacle * (ctx.dt / REFERENCE_DT), near
