"""Rollout collection: a VecMAEnv driven by a local copy of the actor."""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from .buffer import RolloutBatch, RolloutBuffer
from .networks import Actor
from .vec_env import VecMAEnv


@runtime_checkable
class Collector(Protocol):
    """What the trainer pulls rollouts from: a RolloutWorker (local backend) or a pool of them (Ray backend).

    Besides ``collect`` and ``close``, a collector exposes the env dimensions (``num_agents``, ``obs_dim``,
    ``state_dim``, ``act_dim``), directly or through an ``env`` attribute, and may offer ``stats() -> dict``
    (merged into the trainer's per-iteration metrics).
    """

    def collect(self, actor_state_dict: Mapping[str, Any] | None, steps: int) -> RolloutBatch: ...

    def close(self) -> None: ...


class RolloutWorker:
    """Holds one VecMAEnv and its own actor copy; ``collect`` plays ``steps`` steps in every env.

    The env is reset once (with ``seed``) on the first collect and keeps running across calls, so an
    episode may span two rollouts. Only numpy leaves the worker, so it can live in another process.
    """

    def __init__(self, env: VecMAEnv, actor: Actor, seed: int = 0) -> None:
        self.env = env
        self.actor = copy.deepcopy(actor).eval()
        for p in self.actor.parameters():
            p.requires_grad_(False)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self._obs: np.ndarray | None = None
        self._state: np.ndarray | None = None
        self._alive: np.ndarray | None = None
        self.last_collect_time = 0.0

    def reset(self) -> None:
        """Reset the env with the worker's seed (done automatically on the first collect)."""
        obs, state, alive = self.env.reset(seed=self.seed)
        self._obs, self._state, self._alive = _f32(obs), _f32(state), np.asarray(alive, bool)

    def collect(self, actor_state_dict: Mapping[str, Any] | None, steps: int) -> RolloutBatch:
        """Load the actor weights (None: keep the current ones) and play ``steps`` steps."""
        t0 = time.perf_counter()
        if actor_state_dict is not None:
            self.actor.load_state_dict(actor_state_dict)
        if self._obs is None:
            self.reset()
        env = self.env
        buf = RolloutBuffer(steps, env.num_envs, env.num_agents, env.obs_dim, env.state_dim, env.act_dim)
        obs, state, alive = self._obs, self._state, self._alive
        assert obs is not None and state is not None and alive is not None     # (set by reset())
        for _ in range(steps):
            actions_t, logp_t = self.actor.act(torch.from_numpy(obs), generator=self.generator)
            actions = actions_t.numpy()
            next_obs, next_state, rewards, dones, truncated, next_alive, infos = env.step(actions)
            next_state = _f32(next_state)
            dones = np.asarray(dones, bool)
            boot_state = next_state
            if dones.any():
                boot_state = next_state.copy()
                for e in np.flatnonzero(dones):
                    info = infos[e]
                    boot_state[e] = info["final_state"]
                    if "episode" in info:
                        buf.episodes.append(dict(info["episode"]))
            buf.add(obs, state, alive, actions, logp_t.numpy(), rewards, dones, truncated, boot_state)
            obs, state, alive = _f32(next_obs), next_state, np.asarray(next_alive, bool)
        self._obs, self._state, self._alive = obs, state, alive
        self.last_collect_time = time.perf_counter() - t0
        return buf.batch()

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()


def _f32(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float32)
