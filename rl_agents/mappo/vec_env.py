"""The vectorised multi-agent env contract that MAPPO trainers consume."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

ResetResult = tuple[np.ndarray, np.ndarray, np.ndarray]

# (obs, state, rewards, dones, truncated, alive, infos)
StepResult = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]
]


@runtime_checkable
class VecMAEnv(Protocol):
    """E parallel episodes of A agents each, stepped in lockstep.

    * ``reset(seed) -> (obs[E, A, obs_dim] f32, state[E, state_dim] f32, alive[E, A] bool)``
    * ``step(actions[E, A, act_dim]) -> (obs, state, rewards[E, A] f32, dones[E] bool, truncated[E] bool,
      alive[E, A] bool, infos)``. Actions are continuous, nominally in [-1, 1]; the env clips them.
      ``dones`` = episode ended (terminated or truncated). A done env auto-resets and returns the first
      obs/state/alive of its new episode; ``infos[e]`` then holds ``"final_obs"``, ``"final_state"`` (the
      pre-reset values, for bootstrapping truncated episodes) and ``"episode"``:
      ``{"return": float, "length": int, "success": bool, ...}``.
    * ``alive[e, a] == False`` marks an agent that is out (crashed): its transitions are dropped from the
      actor loss (death masking); the critic still learns from the global state.
    * An optional ``close()`` is called by the trainer's ``close()``.
    """

    num_envs: int
    num_agents: int
    obs_dim: int
    state_dim: int
    act_dim: int

    def reset(self, seed: int | None = None) -> ResetResult: ...

    def step(self, actions: np.ndarray) -> StepResult: ...
