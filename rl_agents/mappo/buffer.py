"""Rollout storage [T, E, A] and generalised advantage estimation."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class RolloutBatch:
    """One rollout of T steps from E envs with A agents, as numpy arrays.

    ``alive[t]`` is the mask that came with ``obs[t]`` (agent could act). ``next_states[t]`` is the state the
    step led to: the pre-reset ``final_state`` when ``dones[t]``, else ``states[t + 1]``.
    """

    obs: np.ndarray  # [T, E, A, obs_dim] f32
    states: np.ndarray  # [T, E, state_dim] f32
    actions: np.ndarray  # [T, E, A, act_dim] f32 (unclipped samples)
    log_probs: np.ndarray  # [T, E, A] f32
    rewards: np.ndarray  # [T, E, A] f32
    dones: np.ndarray  # [T, E] bool
    truncated: np.ndarray  # [T, E] bool
    alive: np.ndarray  # [T, E, A] bool
    next_states: np.ndarray  # [T, E, state_dim] f32
    episodes: list[dict[str, Any]] = field(default_factory=list)  # "episode" infos finished in the rollout

    @property
    def num_steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def agent_steps(self) -> int:
        """Number of (env step, agent) transitions, alive or not."""
        return int(np.prod(self.obs.shape[:3]))


class RolloutBuffer:
    """Preallocated storage filled step by step, then frozen into a RolloutBatch."""

    def __init__(
        self, steps: int, num_envs: int, num_agents: int, obs_dim: int, state_dim: int, act_dim: int
    ) -> None:
        t, e, a = steps, num_envs, num_agents
        self.steps = steps
        self.obs = np.zeros((t, e, a, obs_dim), np.float32)
        self.states = np.zeros((t, e, state_dim), np.float32)
        self.actions = np.zeros((t, e, a, act_dim), np.float32)
        self.log_probs = np.zeros((t, e, a), np.float32)
        self.rewards = np.zeros((t, e, a), np.float32)
        self.dones = np.zeros((t, e), bool)
        self.truncated = np.zeros((t, e), bool)
        self.alive = np.zeros((t, e, a), bool)
        self.next_states = np.zeros((t, e, state_dim), np.float32)
        self.episodes: list[dict[str, Any]] = []
        self.t = 0

    def add(
        self,
        obs: np.ndarray,
        state: np.ndarray,
        alive: np.ndarray,
        actions: np.ndarray,
        log_probs: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        truncated: np.ndarray,
        next_state: np.ndarray,
    ) -> None:
        """Store one step; ``next_state`` must already hold final_state for done envs."""
        if self.t >= self.steps:
            raise IndexError("RolloutBuffer is full")
        t = self.t
        self.obs[t], self.states[t], self.alive[t] = obs, state, alive
        self.actions[t], self.log_probs[t], self.rewards[t] = actions, log_probs, rewards
        self.dones[t], self.truncated[t], self.next_states[t] = dones, truncated, next_state
        self.t += 1

    def batch(self) -> RolloutBatch:
        """The filled buffer as a RolloutBatch (arrays are not copied)."""
        if self.t != self.steps:
            raise ValueError(f"buffer holds {self.t} of {self.steps} steps")
        return RolloutBatch(
            self.obs, self.states, self.actions, self.log_probs, self.rewards, self.dones, self.truncated,
            self.alive, self.next_states, list(self.episodes),
        )


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    dones: np.ndarray,
    truncated: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(gamma, lambda) over axis 0; returns (advantages, returns = advantages + values).

    rewards/values/next_values: [T, E, ...]; dones/truncated: [T, E] (broadcast over trailing axes).
    ``next_values[t]`` is V of the state step t led to (of ``final_state`` when done). Terminated steps
    bootstrap 0, truncated ones bootstrap ``next_values``; the GAE recursion never crosses an episode end.
    """
    rewards = np.asarray(rewards, np.float64)
    values = np.asarray(values, np.float64)
    next_values = np.asarray(next_values, np.float64)
    extra = (1,) * (rewards.ndim - np.ndim(dones))
    done = np.asarray(dones, bool).reshape(np.shape(dones) + extra)
    trunc = np.asarray(truncated, bool).reshape(np.shape(truncated) + extra)
    not_terminal = 1.0 - (done & ~trunc)
    not_done = 1.0 - done
    adv = np.zeros(np.broadcast_shapes(rewards.shape, values.shape))
    last = np.zeros(adv.shape[1:])
    for t in range(rewards.shape[0] - 1, -1, -1):
        delta = rewards[t] + gamma * next_values[t] * not_terminal[t] - values[t]
        last = delta + gamma * lam * not_done[t] * last
        adv[t] = last
    return adv.astype(np.float32), (adv + values).astype(np.float32)
