"""SB3 PPO on `goto` through rl_agents.sb3: 300 k env steps, then 500 held-out episodes (seed 1000).

    .venv/bin/python bench/sb3_goto.py --seed 1            # about 3-5 min on the shared 2-core machine

PPO with the tuned preset that the README's snippet uses, `rl_agents.sb3.ppo_kwargs("goto")` and
`env_kwargs("goto")` (the settings of the `swarm train goto` preset where SB3 has them: 64 envs x 32 steps per
rollout, 4 minibatches, 5 epochs, lr 1e-3 annealed linearly to 0, gamma 0.98, no entropy bonus, 64-64 tanh
MLP, log std -0.7; physics 120 Hz), one torch thread. Success = within 0.1 m of the goal for 1 s (the task's
rule), deterministic actions, on episodes whose seeds training never used. JSON to bench/out/sb3_goto_s<seed>.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--eval-seed", type=int, default=1000)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    import torch
    from stable_baselines3 import PPO

    from rl_agents.sb3 import env_kwargs, evaluate, make_vec_env, ppo_kwargs, task_options
    torch.set_num_threads(1)
    env = make_vec_env("goto", seed=args.seed, **env_kwargs("goto"))
    model = PPO("MlpPolicy", env, seed=args.seed, **ppo_kwargs("goto"))
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(args.steps)
    train_s, train_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    train_success = float(sum(model.ep_success_buffer) / max(len(model.ep_success_buffer), 1))
    t1 = time.perf_counter()
    report = evaluate(model, "goto", episodes=args.episodes, seed=args.eval_seed, **task_options("goto"))
    eval_s = time.perf_counter() - t1
    report.pop("episode_list")
    out = {"seed": args.seed, "env_steps": int(model.num_timesteps), "train_wall_s": train_s,
           "train_cpu_s": train_cpu_s,
           "env_steps_per_s": model.num_timesteps / train_s, "train_success_last_100": train_success,
           "eval_wall_s": eval_s, "eval": report}
    print(json.dumps(out, indent=2))
    path = Path(args.out or f"bench/out/sb3_goto_s{args.seed}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    model.save(path.with_suffix(".zip"))


if __name__ == "__main__":
    main()
