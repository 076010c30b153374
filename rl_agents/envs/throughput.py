"""Env throughput in agent-steps/s, one process: ``python -m rl_agents.envs.throughput swap --envs 8``.

Steps a `SwarmVecEnv` with random actions (or the scripted baseline) for a fixed wall time after a warm-up and
reports agent-steps/s (env steps x agents per second) per wall second and per CPU second of this process (the
fair figure on a shared machine), env steps/s and simulated seconds per wall second.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np


def measure(task: str, num_envs: int | None = None, seconds: float = 3.0, policy: str = "random", seed: int = 0,
            **options: Any) -> dict[str, Any]:
    """agent-steps/s of `task` with `num_envs` slots (default: about 32 vehicles per world)."""
    from rl_agents.baselines import scripted_policy
    from rl_agents.registry import make_vec_env, resolve_task
    cls = resolve_task(task)
    if num_envs is None:
        per = options.get("n_agents", cls.Options().n_agents) + cls.n_npcs
        num_envs = max(1, 32 // per)
    env = make_vec_env(task, num_envs=num_envs, seed=seed, **options)
    rng = np.random.default_rng(seed)
    act = scripted_policy(env.core) if policy == "baseline" else (
        lambda obs: rng.uniform(-1, 1, (env.num_envs, env.num_agents, env.act_dim)))
    try:
        obs, _, _ = env.reset(seed)
        for _ in range(10):
            obs, *_ = env.step(act(obs))
        steps, t0, c0 = 0, time.perf_counter(), time.process_time()
        while time.perf_counter() - t0 < seconds:
            obs, *_ = env.step(act(obs))
            steps += 1
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        env.close()
    agent_steps = steps * env.num_envs * env.num_agents
    return {"task": cls.name, "envs": env.num_envs, "agents": env.num_agents, "policy": policy,
            "physics_hz": env.core.o.physics_hz, "policy_hz": env.core.o.policy_hz,
            "agent_steps_per_s": agent_steps / wall, "agent_steps_per_cpu_s": agent_steps / max(cpu, 1e-9),
            "env_steps_per_s": steps * env.num_envs / wall,
            "sim_speedup": steps * env.core.dt * env.num_envs / wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("task")
    ap.add_argument("--envs", type=int, default=None)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--policy", choices=("random", "baseline"), default="baseline")
    ap.add_argument("--physics-hz", type=float, default=240.0)
    ap.add_argument("--agents", type=int, default=None)
    args = ap.parse_args()
    opts: dict[str, Any] = {"physics_hz": args.physics_hz}
    if args.agents:
        opts["n_agents"] = args.agents
    print(json.dumps(measure(args.task, args.envs, args.seconds, args.policy, **opts)))


if __name__ == "__main__":
    main()
