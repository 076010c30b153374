"""The thesis' dynamic hyper-parameters as an ablation on `swap` (4 vehicles): schedules vs constants, our MAPPO
(CTDE, as the thesis), the same budget, 3 seeds each.

    .venv/bin/python bench/seeds/swap_schedules.py --seeds 1 2 3          # 6 runs of --steps agent steps each

The seed text of the thesis holds its abstract and table of contents only: §4.1 "multi-agent stability design"
with 4.1.1 learning-rate, 4.1.2 entropy and 4.1.3 network adjustment strategies. What is ablated here:

* ``schedule``: learning rate 5e-4 -> 0 linearly, entropy coefficient 0.001 -> 0 linearly, and the network-update
  size (PPO's clip range, how far one update may move the policy network) 0.2 -> 0.05 linearly;
* ``constant``: the same starting values held for the whole run.

Everything else is `swarm train swap`'s preset (physics 120 Hz, proximity penalty 1.0 within 0.5 m, 16 envs x 4
agents, rollout 64, 4 minibatches, 5 epochs, 128-128 networks, log std -1.0, value normalisation). Reported per
run: success over 200 held-out episodes (seed 1000, deterministic), collisions, time to goal, the training
success of the last iterations, the agent steps and wall time until training success first reached 90 % over
>= 100 episodes; mean and spread over the seeds per arm.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np
from seeds_common import save

TASK: dict[str, Any] = {"n_agents": 4, "physics_hz": 120.0, "proximity_penalty": 1.0, "safe_distance_m": 0.5}
CONFIG: dict[str, Any] = {"rollout_steps": 64, "num_minibatches": 4, "epochs": 5, "lr_actor": 5e-4,
                          "lr_critic": 5e-4, "ent_coef_start": 0.001, "gamma": 0.99, "hidden_sizes": (128, 128),
                          "log_std_init": -1.0}
CLIP_START, CLIP_END = 0.2, 0.05


def run(arm: str, seed: int, steps: int) -> dict[str, Any]:
    from rl_agents.baselines import actor_policy, evaluate
    from rl_agents.mappo.config import MAPPOConfig
    from rl_agents.mappo.trainer import MAPPOTrainer
    from rl_agents.registry import make_vec_env
    sched = "linear" if arm == "schedule" else "constant"
    cfg = MAPPOConfig(**CONFIG, lr_schedule=sched, ent_schedule=sched, clip=CLIP_START, seed=seed,
                      total_steps=steps)
    trainer = MAPPOTrainer(make_vec_env("swap", num_envs=16, seed=seed, **TASK), cfg)
    window: list[tuple[int, float]] = []
    reached: dict[str, Any] = {}
    t0, c0 = time.perf_counter(), time.process_time()

    def on_iteration(m: dict[str, Any]) -> bool:
        if arm == "schedule":   # the network-update size for the next iteration
            frac = min(trainer.agent_steps / steps, 1.0)
            trainer.config.clip = CLIP_START + (CLIP_END - CLIP_START) * frac
        if m["episodes"]:
            window.append((int(m["episodes"]), float(m["success_rate"]) * int(m["episodes"])))
            while sum(n for n, _ in window) - window[0][0] >= 100:
                window.pop(0)
            n_eps = sum(n for n, _ in window)
            if not reached and n_eps >= 100 and sum(s for _, s in window) / n_eps >= 0.9:
                reached.update(agent_steps=int(trainer.agent_steps), wall_s=time.perf_counter() - t0)
        return False

    trainer.train(steps, callback=on_iteration)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    last = [m["success_rate"] for m in trainer.metrics[-5:] if m.get("episodes")]
    actor = trainer.actor
    trainer.close()
    report = evaluate("swap", actor_policy(actor), episodes=200, seed=1000, num_envs=16, **TASK)
    report.pop("episode_list")
    row = {"arm": arm, "seed": seed, "agent_steps": int(trainer.agent_steps), "wall_s": wall, "cpu_s": cpu,
           "train_success_last": float(np.mean(last)) if last else math.nan, "reached_90": reached or None,
           "eval": report}
    print(row, flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--steps", type=int, default=400_000, help="agent steps per run")
    ap.add_argument("--arms", nargs="+", default=["schedule", "constant"], choices=("schedule", "constant"))
    args = ap.parse_args()
    import torch
    torch.set_num_threads(1)
    rows = [run(arm, seed, args.steps) for seed in args.seeds for arm in args.arms]
    summary: dict[str, Any] = {}
    for arm in args.arms:
        mine = [r for r in rows if r["arm"] == arm]
        succ = [r["eval"]["success_rate"] for r in mine]
        hit = [r["reached_90"]["agent_steps"] for r in mine if r["reached_90"]]
        summary[arm] = {"eval_success_mean": float(np.mean(succ)), "eval_success_std": float(np.std(succ)),
                        "eval_success": succ, "collisions": [r["eval"]["collisions"] for r in mine],
                        "time_to_goal_s": [r["eval"]["time_to_goal_s"] for r in mine],
                        "train_success_last": [r["train_success_last"] for r in mine],
                        "runs_reaching_90": len(hit), "steps_to_90_mean": float(np.mean(hit)) if hit else math.nan,
                        "wall_s": [r["wall_s"] for r in mine]}
        print(arm, summary[arm], flush=True)
    save("swap_schedules", {"experiment": "swap_schedules", "task": TASK, "config": CONFIG, "steps": args.steps,
                            "seeds": args.seeds, "rows": rows, "summary": summary,
                            "command": "bench/seeds/swap_schedules.py --seeds " + " ".join(map(str, args.seeds))})


if __name__ == "__main__":
    main()
