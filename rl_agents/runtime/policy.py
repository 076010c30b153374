"""A deployable policy: a checkpoint's decentralised actor plus its `PolicyMeta` (task, observation spec, action
scaling, policy rate, success rule), loaded without any simulator.

`load_policy` refuses a checkpoint whose task, observation spec or action size does not match what it is asked to
fly, naming both. torch is imported when a policy is loaded, not when this module is (``swarm sim`` imports
`PolicyError` through the CLI and loads no torch).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rl_agents.runtime.meta import PolicyError, PolicyMeta
from rl_agents.runtime.observations import ObservationSpec

if TYPE_CHECKING:
    import torch


@dataclass
class Policy:
    path: Path
    meta: PolicyMeta
    spec: ObservationSpec
    actor: torch.nn.Module

    @property
    def task(self) -> str:
        return self.meta.task

    @property
    def policy_hz(self) -> float:
        return self.meta.policy_hz

    @property
    def act_dim(self) -> int:
        return self.meta.act_dim

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions (A, act_dim) in [-1, 1] for observations (A, obs_dim)."""
        import torch
        with torch.no_grad():
            mean = self.actor(torch.as_tensor(np.asarray(obs, dtype=np.float32)))
        return np.clip(mean.numpy().astype(float), -1.0, 1.0)

    def velocity_enu(self, actions: np.ndarray) -> np.ndarray:
        """Velocity setpoints (A, 3) m/s ENU for velocity-level actions; z = 0 for fixed-altitude tasks."""
        m = self.meta
        scale = np.array([m.max_speed_m_s, m.max_speed_m_s, m.max_climb_m_s])[:m.dims]
        out = np.zeros((actions.shape[0], 3))
        out[:, :m.dims] = actions * scale
        return out


def read_meta(ckpt: dict[str, Any], path: str | Path) -> PolicyMeta:
    """The `PolicyMeta` of a loaded checkpoint (its ``extra``); `PolicyError` naming `path` if it has none."""
    return PolicyMeta.from_dict(dict(ckpt.get("extra", {})), what=str(path))


def load_policy(path: str | Path, task: str | None = None, obs_spec: ObservationSpec | None = None,
                act_dim: int | None = None) -> Policy:
    """Load a checkpoint's actor and metadata; refuse it if it was trained for another task or spec."""
    from rl_agents.runtime.checkpoint import CheckpointError, actor_from_checkpoint, load_checkpoint
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"{path}: checkpoint not found")
    try:
        ckpt = load_checkpoint(path)
    except CheckpointError as exc:
        raise PolicyError(str(exc)) from None
    meta = read_meta(ckpt, path)
    if task is not None and meta.task != task:
        raise PolicyError(f"{path}: trained for task {meta.task!r}, asked to fly {task!r}")
    try:
        spec = ObservationSpec.from_dict(meta.obs_spec)
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(f"{path}: bad observation spec in the policy metadata ({exc})") from None
    if obs_spec is not None:
        try:
            obs_spec.check_compatible(spec, what=str(path))
        except ValueError as exc:
            raise PolicyError(str(exc)) from None
    if act_dim is not None and meta.act_dim != act_dim:
        raise PolicyError(f"{path}: action spec mismatch: checkpoint has act_dim {meta.act_dim} "
                          f"({meta.action_level}), task has act_dim {act_dim}")
    return Policy(path, meta, spec, actor_from_checkpoint(ckpt))
