"""`formation`: N vehicles form a shape around a moving centre and hold it while it travels and turns.

* Centre: starts at (-2, U(-0.5, 0.5), ``altitude_m``), moves at ``speed_m_s`` (0.4) with heading U(-30, 30) deg,
  turning by U(-45, 45) deg over 2 s at mid-episode. Vehicle i's goal: centre + its vertex of the shape
  (``polygon``: regular N-gon with neighbour spacing ``spacing_m``; ``line``: abreast; ``wedge``: a V), rotated
  with the heading.
* Starts: each vehicle within 0.35 m (0.2 m in z) of its vertex, at least 0.4 m apart: form up, then hold.
* Actions: 3-D velocity. Observation: goal - pos, goal velocity, velocity, k nearest neighbours.
* Reward: tracking (`rl_agents.tasks.base.TrackingTask`), team weight 0.5, plus the common terms.
* Termination: all out; otherwise the episode runs ``episode_s`` (15 s).
* Success: mean formation error after ``warmup_s`` (4 s) <= ``error_threshold_m`` (0.2 m), zero collisions,
  closest approach >= ``min_separation_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rl_agents.errors import OptionError
from rl_agents.tasks.base import FieldGains, PlannedTrackingTask, SlotInit, TrackingOptions, TrainingPreset

SHAPES = ("polygon", "line", "wedge")


@dataclass
class FormationOptions(TrackingOptions):
    n_agents: int = 4
    episode_s: float = 15.0
    shape: Literal["polygon", "line", "wedge"] = "polygon"
    spacing_m: float = 0.7
    speed_m_s: float = 0.4
    altitude_m: float = 1.5
    warmup_s: float = 4.0
    error_threshold_m: float = 0.2


def shape_offsets(shape: str, n: int, spacing: float) -> np.ndarray:
    """(n, 2) vertex offsets in the formation frame (x forward, y left), centred on the origin."""
    if shape not in SHAPES:
        raise OptionError(f"shape must be one of {', '.join(SHAPES)}, got {shape!r}")
    if shape == "polygon" and n >= 3:
        r = spacing / (2 * math.sin(math.pi / n))
        ang = 2 * math.pi * np.arange(n) / n
        return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    if shape == "wedge":
        k = np.arange(n)
        side = np.where(k % 2 == 1, 1.0, -1.0) * ((k + 1) // 2)
        pts = np.stack([-np.abs(side) * spacing * 0.7, side * spacing * 0.7], axis=1)
        return pts - pts.mean(0)
    y = (np.arange(n) - (n - 1) / 2) * spacing
    return np.stack([np.zeros(n), y], axis=1)


class Formation(PlannedTrackingTask[FormationOptions]):
    name = "formation"
    Options = FormationOptions
    preset = TrainingPreset(task={"physics_hz": 120.0},
                            config={"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                                    "lr_critic": 5e-4, "ent_coef_start": 0.003, "hidden_sizes": (128, 128)})
    baseline_gains = FieldGains(r_agent=0.45, k_agent=1.0)   # the vertices sit close together: push at short range
    team_weight = 0.5

    def __init__(self, options: FormationOptions, n_slots: int) -> None:
        super().__init__(options, n_slots)
        self.offsets = shape_offsets(options.shape, self.A, options.spacing_m)

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        reach = self.o.speed_m_s * self.o.episode_s + 3.0
        return np.array([-reach, -reach, 0.3]), np.array([reach, reach, self.o.altitude_m + 2.0])

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        o = self.o
        t = self.time_grid()
        h0 = math.radians(rng.uniform(-30, 30))
        turn = math.radians(rng.uniform(-45, 45))
        mid = o.episode_s / 2
        heading = h0 + turn * np.clip((t - mid) / 2.0, 0.0, 1.0)
        speed = o.speed_m_s
        vel_c = speed * np.stack([np.cos(heading), np.sin(heading), np.zeros_like(t)], axis=1)
        centre = np.array([-2.0, rng.uniform(-0.5, 0.5), o.altitude_m])
        path = centre + np.concatenate([np.zeros((1, 3)), np.cumsum(vel_c[:-1] * self.dt, axis=0)])
        c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
        ox, oy = self.offsets[:, 0][None], self.offsets[:, 1][None]
        rel = np.stack([c * ox - s * oy, s * ox + c * oy, np.zeros_like(c * ox)], axis=-1)   # (T+1, A, 3)
        traj = path[:, None, :] + rel
        dh = np.gradient(heading, self.dt)[:, None, None]
        rel_vel = dh * np.stack([-rel[..., 1], rel[..., 0], np.zeros_like(rel[..., 0])], axis=-1)
        self.set_plan(e, traj, vel_c[:, None, :] + rel_vel)
        for _ in range(1000):
            start = traj[0] + rng.uniform(-1.0, 1.0, (self.A, 3)) * np.array([0.35, 0.35, 0.2])
            gaps = np.linalg.norm(start[:, None] - start[None], axis=-1) + np.eye(self.A) * 1e9
            if gaps.min() >= 0.4:
                break
        return SlotInit(pos=start)
