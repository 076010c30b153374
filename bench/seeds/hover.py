"""Hover, after the RotorS/TRPO paper: TRPO (sb3-contrib) vs PPO (SB3) vs our MAPPO, steps and wall time until
the vehicle holds within 0.1 m.

    .venv/bin/python bench/seeds/hover.py --algo trpo --seed 1      # each: 150 CPU s of training (--max-cpu-s)
    .venv/bin/python bench/seeds/hover.py --algo ppo --seed 1
    .venv/bin/python bench/seeds/hover.py --algo mappo --seed 1

The `hover` task at the motor level, as the paper (its policy outputs rotor speeds): start up to 0.3 m from the
hold point (per axis), 0.3 m/s and 10 degrees off; 5 s episodes; physics 120 Hz, actions at 60 Hz; ideal sensors.
Success: within 0.1 m of the point for (at least) the last 1 s of the episode. Every ``--eval-every`` env steps
the deterministic policy flies 64 held-out episodes (seed 1000); the run stops when 90 % of them succeed
(``--target``) and reports the env steps and the training wall time (evaluations excluded) at that point, or
the best figure when the budget runs out: ``--max-cpu-s`` CPU seconds of this process (150; the fair budget on a
machine shared with other jobs) or ``--max-wall-s`` (720), whichever comes first.
Every algorithm: 64 envs in one packed world, 64-64 tanh MLPs,
initial log std -1.6 (motor commands need small exploration noise, as `goto_motor.pt`), one torch thread.
TRPO: the paper's table where it maps (gamma 0.995, value-function lr 5e-4, max KL 0.01).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from seeds_common import PeriodicEval, run_episodes, save

OPTIONS: dict[str, Any] = {"action_level": "motor", "physics_hz": 120.0, "policy_hz": 60.0}


def make_env(seed: int):
    from rl_agents.sb3 import make_vec_env
    return make_vec_env("hover", n_envs=64, seed=seed, **OPTIONS)


def run_sb3(algo: str, args: argparse.Namespace) -> dict[str, Any]:
    import torch
    from sb3_contrib import TRPO
    from stable_baselines3 import PPO
    env = make_env(args.seed)
    pk = {"net_arch": [64, 64], "activation_fn": torch.nn.Tanh, "log_std_init": -1.6}
    if algo == "ppo":
        model = PPO("MlpPolicy", env, n_steps=64, batch_size=1024, n_epochs=5, learning_rate=3e-4, gamma=0.99,
                    seed=args.seed, device="cpu", policy_kwargs=pk)
    else:
        model = TRPO("MlpPolicy", env, n_steps=64, batch_size=1024, learning_rate=5e-4, gamma=0.995,
                     target_kl=0.01, seed=args.seed, device="cpu", policy_kwargs=pk)
    cb = PeriodicEval(lambda: make_env(1000), args.eval_every, 64, 1000, args.target, args.max_wall_s,
                      log=lambda s: print(s, flush=True), max_cpu_s=args.max_cpu_s)
    t0 = time.perf_counter()
    model.learn(args.max_steps, callback=cb)
    wall = time.perf_counter() - t0
    env.close()
    return {"env_steps": int(model.num_timesteps), "wall_s": wall, "train_wall_s": cb.train_wall_s(),
            "train_cpu_s": cb.train_cpu_s(), "reached": cb.reached, "history": cb.history, "model": model}


def run_mappo(args: argparse.Namespace) -> dict[str, Any]:
    from rl_agents.baselines import actor_policy
    from rl_agents.mappo.config import MAPPOConfig
    from rl_agents.mappo.trainer import MAPPOTrainer
    from rl_agents.registry import make_vec_env
    cfg = MAPPOConfig(rollout_steps=64, num_minibatches=4, epochs=5, lr_actor=3e-4, lr_critic=3e-4, gamma=0.99,
                      log_std_init=-1.6, hidden_sizes=(64, 64), seed=args.seed, total_steps=args.max_steps)
    trainer = MAPPOTrainer(make_vec_env("hover", num_envs=64, seed=args.seed, **OPTIONS), cfg)
    history: list[dict[str, Any]] = []
    state = {"next": args.eval_every, "eval_s": 0.0, "eval_cpu_s": 0.0, "reached": None}
    t0, c0 = time.perf_counter(), time.process_time()

    def train_wall() -> float:
        return time.perf_counter() - t0 - state["eval_s"]

    def train_cpu() -> float:
        return time.process_time() - c0 - state["eval_cpu_s"]

    def spent() -> bool:
        return train_wall() >= args.max_wall_s or train_cpu() >= args.max_cpu_s

    def on_iteration(m: dict[str, Any]) -> bool:
        if trainer.agent_steps < state["next"] and not spent():
            return False
        state["next"] = trainer.agent_steps + args.eval_every
        t, c = time.perf_counter(), time.process_time()
        env = make_env(1000)
        policy = actor_policy(trainer.actor)
        try:
            r = run_episodes(env, lambda obs: policy(obs[:, None, :])[:, 0], 64, 1000)
        finally:
            env.close()
        state["eval_s"] += time.perf_counter() - t
        state["eval_cpu_s"] += time.process_time() - c
        row = {"env_steps": int(trainer.agent_steps), "train_wall_s": train_wall(), "train_cpu_s": train_cpu(),
               "success_rate": r["success_rate"], "mean_return": r["mean_return"]}
        history.append(row)
        print(f"eval {row}", flush=True)
        if r["success_rate"] >= args.target and state["reached"] is None:
            state["reached"] = row
            return True
        return spent()

    trainer.train(args.max_steps, callback=on_iteration)
    wall = time.perf_counter() - t0
    trainer.close()
    return {"env_steps": int(trainer.agent_steps), "wall_s": wall, "train_wall_s": train_wall(),
            "train_cpu_s": train_cpu(), "reached": state["reached"], "history": history, "actor": trainer.actor}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algo", choices=("trpo", "ppo", "mappo"), required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=20_000_000)
    ap.add_argument("--max-cpu-s", type=float, default=150.0, help="training budget, CPU s of this process")
    ap.add_argument("--max-wall-s", type=float, default=720.0, help="training cap, wall s")
    ap.add_argument("--eval-every", type=int, default=131_072)
    ap.add_argument("--target", type=float, default=0.9)
    ap.add_argument("--final-episodes", type=int, default=500)
    args = ap.parse_args()
    import torch
    torch.set_num_threads(1)
    res = run_mappo(args) if args.algo == "mappo" else run_sb3(args.algo, args)
    env = make_env(1000)
    try:
        if args.algo == "mappo":
            from rl_agents.baselines import actor_policy
            policy = actor_policy(res.pop("actor"))
            act = lambda obs: policy(obs[:, None, :])[:, 0]  # noqa: E731
        else:
            from seeds_common import sb3_act
            act = sb3_act(res.pop("model"))
        final = run_episodes(env, act, args.final_episodes, 1000)
    finally:
        env.close()
    best = max(res["history"], key=lambda r: (r["success_rate"], r["mean_return"])) if res["history"] else None
    out = {"experiment": "hover", "algo": args.algo, "seed": args.seed, "options": OPTIONS, "target": args.target,
           **res, "best_eval": best, "final_eval": final, "command": f"bench/seeds/hover.py --algo {args.algo} "
           f"--seed {args.seed}"}
    print({k: out[k] for k in ("algo", "env_steps", "train_wall_s", "train_cpu_s", "reached", "best_eval")}, flush=True)
    print("final", final, flush=True)
    save(f"hover_{args.algo}_s{args.seed}", out)
    np.seterr(all="ignore")


if __name__ == "__main__":
    main()
