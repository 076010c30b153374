"""A deployable policy: the decentralised actor of a checkpoint plus everything needed to fly it
outside training (task, observation spec, action scaling, policy rate, success rule).

`swarm train` writes `policy_metadata(core)` into the checkpoint's `extra`; the ground-station planner
and `swarm eval` load it with `load_policy`, which refuses a checkpoint whose observation or action
spec does not match the task it is asked to fly, naming both.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rl_agents.observations import ObservationSpec

POLICY_FORMAT = 1


class PolicyError(ValueError):
    """A checkpoint cannot be used here; the message names the file and the reason."""

    user_error = True      # swarm_cli prints it as one line, exit 2


def policy_metadata(core: Any) -> dict[str, Any]:
    """What a checkpoint must carry to be flown: from a `rl_agents.envs.core.SwarmCore`."""
    task, o = core.task, core.o
    return {
        "policy_format": POLICY_FORMAT,
        "task": task.name,
        "task_options": {k: v for k, v in dataclasses.asdict(o).items()},
        "obs_spec": core.obs_spec.to_dict(),
        "act_dim": int(core.act_dim),
        "action_level": o.action_level,
        "policy_hz": float(o.policy_hz),
        "dims": int(task.dims),
        "max_speed_m_s": float(o.max_speed_m_s),
        "max_climb_m_s": float(o.max_climb_m_s),
        "fixed_altitude_m": task.fixed_altitude_m,
        "goal_radius_m": float(getattr(task, "goal_radius_m", 0.1)),
        "hold_s": float(task.hold_s),
        "min_separation_m": float(o.min_separation_m),
    }


@dataclass
class Policy:
    path: Path
    meta: dict[str, Any]
    spec: ObservationSpec
    actor: torch.nn.Module

    @property
    def task(self) -> str:
        return self.meta["task"]

    @property
    def policy_hz(self) -> float:
        return self.meta["policy_hz"]

    @property
    def act_dim(self) -> int:
        return self.meta["act_dim"]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions (A, act_dim) in [-1, 1] for observations (A, obs_dim)."""
        with torch.no_grad():
            mean = self.actor(torch.as_tensor(np.asarray(obs, dtype=np.float32)))
        return np.clip(mean.numpy().astype(float), -1.0, 1.0)

    def velocity_enu(self, actions: np.ndarray) -> np.ndarray:
        """Velocity setpoints (A, 3) m/s ENU for velocity-level actions; z = 0 for fixed-altitude tasks."""
        m = self.meta
        scale = np.array([m["max_speed_m_s"], m["max_speed_m_s"], m["max_climb_m_s"]])[:m["dims"]]
        out = np.zeros((actions.shape[0], 3))
        out[:, :m["dims"]] = actions * scale
        return out


def load_policy(path: str | Path, task: str | None = None, obs_spec: ObservationSpec | None = None,
                act_dim: int | None = None) -> Policy:
    """Load a checkpoint's actor and metadata; refuse it if it was trained for another task or spec."""
    from rl_agents.mappo.trainer import CheckpointError, load_actor, load_checkpoint
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"{path}: checkpoint not found")
    try:
        ckpt = load_checkpoint(path)
    except CheckpointError as exc:
        raise PolicyError(str(exc)) from None
    meta = dict(ckpt.get("extra", {}))
    if meta.get("policy_format") != POLICY_FORMAT:
        raise PolicyError(f"{path}: checkpoint has no flyable policy metadata (policy_format "
                          f"{meta.get('policy_format')!r}, expected {POLICY_FORMAT})")
    if task is not None and meta["task"] != task:
        raise PolicyError(f"{path}: trained for task {meta['task']!r}, asked to fly {task!r}")
    spec = ObservationSpec.from_dict(meta["obs_spec"])
    if obs_spec is not None:
        try:
            obs_spec.check_compatible(spec, what=str(path))
        except ValueError as exc:
            raise PolicyError(str(exc)) from None
    if act_dim is not None and meta["act_dim"] != act_dim:
        raise PolicyError(f"{path}: action spec mismatch: checkpoint has act_dim {meta['act_dim']} "
                          f"({meta['action_level']}), task has act_dim {act_dim}")
    return Policy(path, meta, spec, load_actor(path))


def scripted_baseline(task: str, n_agents: int, seed: int = 0, **options: Any) -> Policy:
    """The task's scripted baseline (potential field / PID) wrapped as a Policy with the task's metadata (and
    task `options`), so the planner can fly it over MAVLink exactly as it flies a trained actor."""
    from rl_agents.baselines import scripted_policy
    from rl_agents.registry import make_vec_env
    env = make_vec_env(task, num_envs=1, seed=seed, **{**options, "n_agents": n_agents})
    try:
        core = env.core
        act = scripted_policy(core)
        meta, spec = policy_metadata(core), core.obs_spec
    finally:
        env.close()

    class Baseline(torch.nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:      # (A, D) -> (A, act_dim)
            return torch.as_tensor(act(obs.numpy()[None])[0], dtype=torch.float32)
    return Policy(Path(f"<scripted {task} baseline>"), meta, spec, Baseline())
