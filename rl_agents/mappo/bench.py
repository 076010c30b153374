"""Trainer throughput on PointNavVecEnv: ``python -m rl_agents.mappo.bench --envs 16 --workers 2``."""

from __future__ import annotations

import argparse
import functools
import json
import time

import numpy as np

from .config import MAPPOConfig
from .parallel import SubprocVecMAEnv
from .toy_env import PointNavVecEnv
from .trainer import MAPPOTrainer


class SlowPointNavVecEnv(PointNavVecEnv):
    """PointNavVecEnv that busy-waits ``cost_us`` per agent-step, standing in for a costly simulator."""

    def __init__(self, num_envs: int, num_agents: int, seed: int = 0, cost_us: float = 0.0) -> None:
        super().__init__(num_envs, num_agents, seed)
        self.cost_s = cost_us * 1e-6 * num_envs * num_agents

    def step(self, actions: np.ndarray) -> tuple:
        end = time.perf_counter() + self.cost_s
        out = super().step(actions)
        while time.perf_counter() < end:
            pass
        return out


def run(
    envs: int,
    agents: int,
    workers: int,
    iterations: int,
    cost_us: float = 0.0,
    warmup: int = 2,
    seed: int = 0,
) -> dict:
    """Train ``warmup + iterations`` iterations; agent-steps/s over the timed ones (collect + update)."""
    env: SubprocVecMAEnv | SlowPointNavVecEnv
    if workers > 0:
        factory = functools.partial(SlowPointNavVecEnv, envs // workers, agents, seed, cost_us)
        env = SubprocVecMAEnv(factory, num_workers=workers)
    else:
        env = SlowPointNavVecEnv(envs, agents, seed, cost_us)
    trainer = MAPPOTrainer(env, MAPPOConfig(seed=seed, total_steps=10**9))
    try:
        per_iter = env.num_envs * agents * trainer.config.rollout_steps
        trainer.train(per_iter * warmup)
        ms = trainer.train(per_iter * (warmup + iterations))
    finally:
        trainer.close()
    collect = float(np.sum([m["collect_time"] for m in ms]))
    update = float(np.sum([m["update_time"] for m in ms]))
    steps = per_iter * len(ms)
    return {
        "envs": env.num_envs, "agents": agents, "workers": workers, "cost_us": cost_us, "agent_steps": steps,
        "fps": steps / (collect + update), "collect_fps": steps / collect, "update_fps": steps / update,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--agents", type=int, default=2)
    ap.add_argument("--workers", type=int, default=0, help="0: in-process env; K: SubprocVecMAEnv(K)")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--cost-us", type=float, default=0.0, help="extra simulated env cost per agent-step")
    args = ap.parse_args()
    print(json.dumps(run(args.envs, args.agents, args.workers, args.iterations, args.cost_us)))


if __name__ == "__main__":
    main()
