"""Policies on the training side: the `PolicyMeta` a checkpoint carries, taken from an env, and the scripted
baseline wrapped as a `Policy`.

Loading and flying a checkpoint is the policy runtime's job (`rl_agents.runtime`: `load_policy`, `Policy`,
`PolicyMeta`, `PolicyError`, re-exported here); it needs no simulator. `swarm train` writes
``policy_meta(core).to_dict()`` into the checkpoint's ``extra``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from rl_agents.runtime.meta import POLICY_FORMAT, PolicyError, PolicyMeta
from rl_agents.runtime.policy import Policy, load_policy

__all__ = ["POLICY_FORMAT", "Policy", "PolicyError", "PolicyMeta", "load_policy", "policy_meta", "scripted_baseline"]


def policy_meta(core: Any) -> PolicyMeta:
    """What a checkpoint must carry to be flown, from a `rl_agents.envs.core.SwarmCore`."""
    task, o = core.task, core.o
    return PolicyMeta(
        task=task.name,
        task_options=dict(dataclasses.asdict(o)),
        obs_spec=core.obs_spec.to_dict(),
        act_dim=int(core.act_dim),
        action_level=o.action_level,
        policy_hz=float(o.policy_hz),
        dims=int(task.dims),
        max_speed_m_s=float(o.max_speed_m_s),
        max_climb_m_s=float(o.max_climb_m_s),
        fixed_altitude_m=task.fixed_altitude_m,
        goal_radius_m=float(task.goal_radius_m),
        hold_s=float(task.hold_s),
        min_separation_m=float(o.min_separation_m),
        action_spec=dict(core.action_spec()),
    )


def scripted_baseline(task: str, n_agents: int, seed: int = 0, **options: Any) -> Policy:
    """The task's scripted baseline (potential field / PID) wrapped as a Policy with the task's metadata (and
    task `options`), so the planner can fly it over MAVLink exactly as it flies a trained actor."""
    import torch

    from rl_agents.baselines import scripted_policy
    from rl_agents.registry import make_vec_env
    env = make_vec_env(task, num_envs=1, seed=seed, **{**options, "n_agents": n_agents})
    try:
        core = env.core
        act = scripted_policy(core)
        meta, spec = policy_meta(core), core.obs_spec
    finally:
        env.close()

    class Baseline(torch.nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:      # (A, D) -> (A, act_dim)
            return torch.as_tensor(act(obs.numpy()[None])[0], dtype=torch.float32)
    return Policy(Path(f"<scripted {task} baseline>"), meta, spec, Baseline())
