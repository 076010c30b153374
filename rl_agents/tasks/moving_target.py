"""`moving_target` (thesis): N vehicles each track a moving target; the targets' paths weave around each other.

* Targets: Lissajous curves about (0, 0, ``altitude_m``), amplitudes 0.6-1.5 m horizontally, up to 0.3 m in z,
  peak speed <= ``target_speed_m_s`` (0.5); resampled until targets stay >= 0.5 m apart all episode.
  Vehicle i tracks target i.
* Starts: random within the central 2 m square, at least 0.5 m apart.
* Actions: 3-D velocity. Observation: target - pos, target velocity, velocity, k nearest neighbours.
* Reward: tracking (`rl_agents.tasks.base.TrackingTask`), cooperative: half own, half the team mean.
* Termination: all out; otherwise the episode runs ``episode_s`` (15 s).
* Success: mean tracking error after ``warmup_s`` (3 s) <= ``error_threshold_m`` (0.25 m), zero collisions,
  closest approach >= ``min_separation_m``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rl_agents.tasks.base import PlannedTrackingTask, SlotInit, TrackingOptions, sample_separated


@dataclass
class MovingTargetOptions(TrackingOptions):
    n_agents: int = 3
    episode_s: float = 15.0
    altitude_m: float = 1.5
    target_speed_m_s: float = 0.5
    warmup_s: float = 3.0
    error_threshold_m: float = 0.25


class MovingTarget(PlannedTrackingTask[MovingTargetOptions]):
    name = "moving_target"
    Options = MovingTargetOptions
    team_weight = 0.5

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-3.5, -3.5, 0.3]), np.array([3.5, 3.5, self.o.altitude_m + 2.0])

    def _targets(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        o, a = self.o, self.A
        t = self.time_grid()[:, None, None]
        amp = np.concatenate([rng.uniform(0.6, 1.5, (a, 2)), rng.uniform(0.0, 0.3, (a, 1))], axis=1)
        omega = rng.uniform(0.15, 0.45, (a, 3))
        omega = np.minimum(omega, o.target_speed_m_s / np.sqrt(3) / np.maximum(amp, 1e-6))
        phase = rng.uniform(-np.pi, np.pi, (a, 3))
        centre = np.array([0.0, 0.0, o.altitude_m])
        traj = centre + amp * np.sin(omega * t + phase)
        vel = amp * omega * np.cos(omega * t + phase)
        return traj, vel

    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        for _ in range(100):
            traj, vel = self._targets(rng)
            gaps = np.linalg.norm(traj[:, :, None] - traj[:, None], axis=-1) + np.eye(self.A) * 1e9
            if gaps.min() >= 0.5:
                break
        self.set_plan(e, traj, vel)
        z = self.o.altitude_m
        start = sample_separated(rng, self.A, np.array([-1.0, -1.0, z - 0.2]), np.array([1.0, 1.0, z + 0.2]), 0.5)
        return SlotInit(pos=start)
