"""MAPPO (CTDE PPO) core: shared actor, centralised critic, rollouts, vectorised envs.

Names are imported lazily so env-only processes (SubprocVecMAEnv workers, toy_env) need not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "VecMAEnv": "vec_env",
    "MAPPOConfig": "config",
    "Actor": "networks",
    "Critic": "networks",
    "ValueNorm": "value_norm",
    "RolloutBatch": "buffer",
    "RolloutBuffer": "buffer",
    "compute_gae": "buffer",
    "RolloutWorker": "rollout",
    "Collector": "rollout",
    "actor_loss": "losses",
    "value_loss": "losses",
    "MAPPOTrainer": "trainer",
    "load_checkpoint": "trainer",       # rl_agents.runtime.checkpoint, re-exported
    "load_actor": "trainer",
    "SubprocVecMAEnv": "parallel",
    "PointNavVecEnv": "toy_env",
    "RayRolloutPool": "ray_backend",
    "LocalRolloutPool": "ray_backend",
    "add_backend_arguments": "backends",
    "make_collector": "backends",
    "RolloutBackend": "backends",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
