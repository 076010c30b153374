"""PointNavVecEnv: a numpy-vectorised multi-agent point-mass goal-reaching task for tests and benchmarks."""

from __future__ import annotations

from typing import Any

import numpy as np


class PointNavVecEnv:
    """E envs x A point masses in 2-D, each with its own goal.

    * action[a] in [-1, 1]^2 (clipped): velocity command x ``max_speed`` (1 m/s); the velocity follows it with
      a first-order lag ``vel_tau``; dt 0.1 s.
    * obs[a] = (goal - pos, vel, relative position of the nearest other agent) -> 6 floats.
    * state = (all positions, all goals, all velocities, alive flags, t / episode_length) -> 7A + 1 floats.
    * reward[a] = ``progress_scale`` x (distance decrease this step) + ``success_bonus`` when all agents are
      within ``success_radius`` of their goals (terminates, success) - ``crash_penalty`` when the agent
      leaves the ``arena`` square (it is then out: alive=False, frozen). All out terminates; the episode is
      truncated after ``episode_length`` steps. Episode "return" is the agents' mean summed reward.
    """

    obs_per_agent = 6

    def __init__(
        self,
        num_envs: int = 16,
        num_agents: int = 2,
        seed: int = 0,
        episode_length: int = 50,
        dt: float = 0.1,
        max_speed: float = 1.0,
        vel_tau: float = 0.2,
        success_radius: float = 0.1,
        success_bonus: float = 5.0,
        progress_scale: float = 1.0,
        crash_penalty: float = 1.0,
        arena: float = 2.0,
        spawn: float = 1.0,
    ) -> None:
        self.num_envs, self.num_agents = int(num_envs), int(num_agents)
        self.obs_dim = self.obs_per_agent
        self.state_dim = 7 * self.num_agents + 1
        self.act_dim = 2
        self.episode_length, self.dt, self.max_speed = int(episode_length), float(dt), float(max_speed)
        self.alpha = min(1.0, dt / vel_tau) if vel_tau > 0 else 1.0
        self.success_radius, self.success_bonus = float(success_radius), float(success_bonus)
        self.progress_scale, self.crash_penalty = float(progress_scale), float(crash_penalty)
        self.arena, self.spawn = float(arena), float(spawn)
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        e, a = self.num_envs, self.num_agents
        self.pos = np.zeros((e, a, 2))
        self.goal = np.zeros((e, a, 2))
        self.vel = np.zeros((e, a, 2))
        self.alive = np.ones((e, a), bool)
        self.dist = np.zeros((e, a))
        self.t = np.zeros(e, np.int64)
        self.ep_return = np.zeros(e)

    # ----------------------------------------------------------------- API
    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reset every env; ``seed`` (default: the constructor's) reseeds the env's generator."""
        self._rng = np.random.default_rng(self.seed if seed is None else seed)
        self._reset_envs(np.ones(self.num_envs, bool))
        return self._obs(), self._state(), self.alive.copy()

    def step(self, actions: np.ndarray) -> tuple[Any, ...]:
        """Advance all envs one step; done envs auto-reset (see VecMAEnv)."""
        cmd = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, self.num_agents, 2), -1.0, 1.0)
        live = self.alive[..., None]
        self.vel += (cmd * self.max_speed - self.vel) * self.alpha
        self.vel *= live
        self.pos += self.vel * self.dt
        dist = np.linalg.norm(self.goal - self.pos, axis=-1)
        rewards = self.progress_scale * (self.dist - dist) * self.alive
        self.dist = dist
        crashed = self.alive & (np.abs(self.pos) > self.arena).any(-1)
        rewards -= self.crash_penalty * crashed
        self.alive &= ~crashed
        self.vel *= self.alive[..., None]
        success = (self.alive & (dist < self.success_radius)).all(-1)
        rewards += self.success_bonus * success[:, None]
        self.t += 1
        self.ep_return += rewards.mean(-1)
        terminated = success | ~self.alive.any(-1)
        truncated = (self.t >= self.episode_length) & ~terminated
        dones = terminated | truncated
        obs, state = self._obs(), self._state()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            for e in np.flatnonzero(dones):
                infos[e] = {
                    "final_obs": obs[e].copy(),
                    "final_state": state[e].copy(),
                    "episode": {
                        "return": float(self.ep_return[e]),
                        "length": int(self.t[e]),
                        "success": bool(success[e]),
                        "crashed": int((~self.alive[e]).sum()),
                    },
                }
            self._reset_envs(dones)
            obs, state = self._obs(), self._state()
        return obs, state, rewards.astype(np.float32), dones, truncated, self.alive.copy(), infos

    def close(self) -> None:
        """Nothing to release."""

    # ----------------------------------------------------------------- internals
    def _reset_envs(self, mask: np.ndarray) -> None:
        n = int(mask.sum())
        shape = (n, self.num_agents, 2)
        self.pos[mask] = self._rng.uniform(-self.spawn, self.spawn, shape)
        self.goal[mask] = self._rng.uniform(-self.spawn, self.spawn, shape)
        self.vel[mask] = 0.0
        self.alive[mask] = True
        self.dist[mask] = np.linalg.norm(self.goal[mask] - self.pos[mask], axis=-1)
        self.t[mask] = 0
        self.ep_return[mask] = 0.0

    def _obs(self) -> np.ndarray:
        e, a = self.num_envs, self.num_agents
        obs = np.zeros((e, a, self.obs_per_agent), np.float32)
        obs[..., 0:2] = self.goal - self.pos
        obs[..., 2:4] = self.vel
        if a > 1:
            rel = self.pos[:, None, :, :] - self.pos[:, :, None, :]  # [E, A(self), A(other), 2]
            d2 = (rel**2).sum(-1)
            d2[:, np.arange(a), np.arange(a)] = np.inf
            nearest = d2.argmin(-1)  # [E, A]
            obs[..., 4:6] = np.take_along_axis(rel, nearest[..., None, None], axis=2)[:, :, 0, :]
        return obs

    def _state(self) -> np.ndarray:
        e = self.num_envs
        parts = [
            self.pos.reshape(e, -1),
            self.goal.reshape(e, -1),
            self.vel.reshape(e, -1),
            self.alive.astype(np.float64),
            (self.t / self.episode_length)[:, None],
        ]
        return np.concatenate(parts, axis=1).astype(np.float32)
