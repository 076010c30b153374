"""SB3 PPO throughput: the packed-world VecEnv (rl_agents.sb3) side by side with gymnasium envs in DummyVecEnv.

    .venv/bin/python bench/sb3_throughput.py                 # about 3 min; --task goto_motor, --steps-scale 2

Cases, each a fresh PPO("MlpPolicy") learning for a fixed number of env steps (same PPO work per sample:
rollouts of 4,096 env steps, 4 minibatches of 1,024, 5 epochs, one torch thread), goto at physics 120 Hz
(the `swarm train` setting; ``--task goto_motor``: motor level, actions at 60 Hz as `goto_motor.pt`):

* ``env only``: the packed VecEnv stepped with random actions, no learner (the ceiling);
* ``sb3 packed 64``: PPO through ``rl_agents.sb3.make_vec_env(task, n_envs=64)``;
* ``sb3 gym x1``: PPO through ``DummyVecEnv([gymnasium.make("swarm/Goto-v0")])`` (what a new user tries first);
* ``sb3 gym x8``: PPO through ``DummyVecEnv`` of 8 gymnasium envs (8 PyBullet worlds in one process).

Reports env steps per wall second and per CPU second of this process (the fair figure on a shared machine) and
the ratios to ``sb3 gym x1``. JSON to bench/out/sb3_throughput_<task>.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

OPTIONS: dict[str, Any] = {"physics_hz": 120.0}
# per task on top of OPTIONS: goto_motor runs at the rate `goto_motor.pt` was trained at
TASK_OPTIONS: dict[str, dict[str, Any]] = {"goto_motor": {"policy_hz": 60.0}}
ROLLOUT = 4096


def _ppo(env: Any, n_envs: int, seed: int):
    from stable_baselines3 import PPO
    return PPO("MlpPolicy", env, n_steps=ROLLOUT // n_envs, batch_size=1024, n_epochs=5, seed=seed, device="cpu",
               verbose=0)


def _timed(fn) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def case_env_only(task: str, steps: int, seed: int) -> dict[str, Any]:
    from rl_agents.sb3 import make_vec_env
    env = make_vec_env(task, n_envs=64, seed=seed, **OPTIONS)
    rng = np.random.default_rng(seed)
    try:
        env.reset()
        for _ in range(5):
            env.step(rng.uniform(-1, 1, (64, env.act_dim)))
        n = max(1, steps // 64)

        def run() -> None:
            for _ in range(n):
                env.step(rng.uniform(-1, 1, (64, env.act_dim)).astype(np.float32))
        wall, cpu = _timed(run)
    finally:
        env.close()
    return {"case": "env only (packed 64, random actions)", "env_steps": n * 64, "wall_s": wall, "cpu_s": cpu}


def case_packed(task: str, steps: int, seed: int) -> dict[str, Any]:
    from rl_agents.sb3 import make_vec_env
    env = make_vec_env(task, n_envs=64, seed=seed, **OPTIONS)
    try:
        model = _ppo(env, 64, seed)
        model.learn(ROLLOUT)                              # warm-up: first rollout and update, not timed
        wall, cpu = _timed(lambda: model.learn(steps, reset_num_timesteps=False))
        done = model.num_timesteps - ROLLOUT
    finally:
        env.close()
    return {"case": "sb3 PPO, packed VecEnv, 64 envs", "env_steps": done, "wall_s": wall, "cpu_s": cpu}


def case_gym(task: str, n_envs: int, steps: int, seed: int) -> dict[str, Any]:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from rl_agents.registry import make_gym_env
    from rl_agents.sb3 import resolve
    name, opts = resolve(task, OPTIONS)
    env = DummyVecEnv([lambda i=i: make_gym_env(name, seed=seed + i, **opts) for i in range(n_envs)])
    try:
        model = _ppo(env, n_envs, seed)
        model.learn(ROLLOUT)
        wall, cpu = _timed(lambda: model.learn(steps, reset_num_timesteps=False))
        done = model.num_timesteps - ROLLOUT
    finally:
        env.close()
    return {"case": f"sb3 PPO, DummyVecEnv of {n_envs} gym env{'s' if n_envs > 1 else ''}", "env_steps": done,
            "wall_s": wall, "cpu_s": cpu}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="goto")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps-scale", type=float, default=1.0, help="multiply every case's env steps")
    ap.add_argument("--out", default=None, help="default bench/out/sb3_throughput_<task>.json")
    args = ap.parse_args()
    import torch
    torch.set_num_threads(1)
    OPTIONS.update(TASK_OPTIONS.get(args.task, {}))
    s = args.steps_scale
    results = [
        case_env_only(args.task, int(40_960 * s), args.seed),
        case_packed(args.task, int(40_960 * s), args.seed),
        case_gym(args.task, 1, int(8_192 * s), args.seed),
        case_gym(args.task, 8, int(8_192 * s), args.seed),
    ]
    base = next(r for r in results if "of 1 gym" in r["case"])
    base_rate = base["env_steps"] / base["wall_s"]
    print(f"task {args.task} {OPTIONS}, load average {os.getloadavg()[0]:.2f} at the end, "
          f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}")
    print(f"{'case':<44} {'env steps':>9} {'wall s':>7} {'steps/s':>9} {'steps/cpu-s':>11} {'vs gym x1':>9}")
    for r in results:
        r["steps_per_s"] = r["env_steps"] / r["wall_s"]
        r["steps_per_cpu_s"] = r["env_steps"] / max(r["cpu_s"], 1e-9)
        r["ratio_vs_gym_x1"] = r["steps_per_s"] / base_rate
        print(f"{r['case']:<44} {r['env_steps']:>9} {r['wall_s']:>7.1f} {r['steps_per_s']:>9,.0f} "
              f"{r['steps_per_cpu_s']:>11,.0f} {r['ratio_vs_gym_x1']:>8.1f}x")
    out = Path(args.out or f"bench/out/sb3_throughput_{args.task}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"task": args.task, "options": OPTIONS, "load_avg": os.getloadavg(),
                               "results": results}, indent=2))


if __name__ == "__main__":
    main()
