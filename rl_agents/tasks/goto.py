"""`goto` (PPO/A2C vs PID report): one vehicle flies from a random start to a random goal in a 2 m cube.

* Start and goal: independent, uniform in the cube (side ``cube_m``, centre ``altitude_m`` up), at least
  ``min_start_goal_m`` apart; yaw 0 (``random_yaw`` draws it).
* Actions: velocity (default), attitude/thrust or per-motor (``action_level``); see `rl_agents.envs.core`.
* Observation: goal - pos (3), velocity (3); lower levels add the rotation matrix (9) and body rates (3).
* Reward: progress toward the goal, 0.1 per step at full speed (``0.1 (d_prev - d) / (v_max dt)``), +0.1 per step
  within 0.1 m, -5 on a crash or leaving the arena (the cube grown by 1 m), +5 on success.
* Termination: success, crash (contact, arena, flip); truncation at ``episode_s`` (10 s).
* Success: within 0.1 m of the goal for 1 s without interruption.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from rl_agents.runtime.observations import ObservationConfig
from rl_agents.tasks.base import ACTION_LEVELS, ReachTask, SlotInit, TaskOptions, TrainingPreset


@dataclass
class GotoOptions(TaskOptions):
    episode_s: float = 10.0
    cube_m: float = 2.0
    altitude_m: float = 1.5
    min_start_goal_m: float = 0.5
    random_yaw: bool = False
    start_tilt_deg: float = 0.0           # attitude/motor levels: random initial roll/pitch up to this


GotoOptionsT = TypeVar("GotoOptionsT", bound=GotoOptions)


class GotoBase(ReachTask[GotoOptionsT]):
    """What `goto` and `hover` share: the cube, the arena, the observation, the start pose."""

    levels = ACTION_LEVELS
    hold_s = 1.0
    goal_radius_m = 0.1

    def centre(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.o.altitude_m])

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        half = self.o.cube_m / 2 + 1.0
        c = self.centre()
        return np.array([-half, -half, max(c[2] - half, 0.15)]), np.array([half, half, c[2] + half])

    def obs_config(self) -> ObservationConfig:
        return ObservationConfig(dims=3, vel_scale_m_s=self.o.max_speed_m_s)

    def _start_pose(self, e: int, rng: np.random.Generator, start: np.ndarray) -> SlotInit:
        o = self.o
        yaw = rng.uniform(-math.pi, math.pi) if o.random_yaw else 0.0
        tilt = math.radians(o.start_tilt_deg) if o.action_level != "velocity" else 0.0
        rpy = np.array([[rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), yaw]])
        self.start_distances(e, start[None])
        return SlotInit(pos=start[None], yaw=np.array([yaw]), rpy=rpy)

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        o, c, h = self.o, self.centre(), self.o.cube_m / 2
        goal = rng.uniform(c - h, c + h)
        for _ in range(1000):
            start = rng.uniform(c - h, c + h)
            if np.linalg.norm(start - goal) >= o.min_start_goal_m:
                break
        self.goal[e, 0] = goal
        return self._start_pose(e, rng, start)


class Goto(GotoBase[GotoOptions]):
    name = "goto"
    Options = GotoOptions
    preset = TrainingPreset(task={"physics_hz": 120.0},
                            config={"rollout_steps": 32, "num_minibatches": 4, "epochs": 5, "lr_actor": 1e-3,
                                    "lr_critic": 1e-3, "ent_coef_start": 0.0, "gamma": 0.98, "log_std_init": -0.7})
