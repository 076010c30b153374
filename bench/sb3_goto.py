"""SB3 PPO on `goto` through rl_agents.sb3: 300 k env steps, then 500 held-out episodes (seed 1000).

    .venv/bin/python bench/sb3_goto.py --seed 1            # about 3-5 min on the shared 2-core machine

PPO with the settings of the `swarm train goto` preset where SB3 has them (64 envs x 32 steps per rollout,
4 minibatches, 5 epochs, lr 1e-3 annealed linearly to 0, gamma 0.98, no entropy bonus, 64-64 tanh MLP,
log std -0.7), physics 120 Hz. Success = within 0.1 m of the goal for 1 s (the task's rule), deterministic
actions, on episodes whose seeds training never used. JSON to bench/out/sb3_goto_s<seed>.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

OPTIONS = {"physics_hz": 120.0}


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

    from rl_agents.sb3 import evaluate, make_vec_env
    torch.set_num_threads(1)
    env = make_vec_env("goto", n_envs=64, seed=args.seed, **OPTIONS)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=512, n_epochs=5, learning_rate=lambda f: 1e-3 * f,
                gamma=0.98, gae_lambda=0.95, ent_coef=0.0, seed=args.seed, device="cpu",
                policy_kwargs={"net_arch": [64, 64], "activation_fn": torch.nn.Tanh, "log_std_init": -0.7})
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(args.steps)
    train_s, train_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    train_success = float(sum(model.ep_success_buffer) / max(len(model.ep_success_buffer), 1))
    t1 = time.perf_counter()
    report = evaluate(model, "goto", episodes=args.episodes, seed=args.eval_seed, **OPTIONS)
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
