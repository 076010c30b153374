"""DQN source seeking, after the nano-drone report: three discrete actions (forward, turn left, turn right), a
20 x 20 m room with five cylinders (`sitl/scenarios/room.yaml`), range sensors; success over 500 held-out
episodes (the report: 92 % in simulation, over 50 episodes).

    .venv/bin/python bench/seeds/source_seek_dqn.py --seed 1      # 250 CPU s of training (--max-cpu-s), <= 720 s wall
    .venv/bin/python bench/seeds/source_seek_dqn.py --scripted    # reference: turn to face the source, fly

The `source_seek` task (Crazyflie at 1 m, the autopilot holds the altitude; physics 120 Hz, actions at 10 Hz)
with ``yaw_to_travel`` so the vehicle faces where it flies and its front range finder looks ahead.
`rl_agents.sb3.DiscreteHeadingActions`: forward = 1 m/s along the commanded heading, left/right = turn it by
30 degrees (creeping at 0.2 m/s while the vehicle yaws). Observation (`RelativeBearingObs`, the report's final
one): front/back/left/right ranges, distance to the source and its bearing relative to the heading (7 values).
Reward: the task's (progress toward the source, a penalty near obstacles, -5 on contact, +5 on success); the
report's (1000 on success, -100 on a crash, -20 per m moved away, -1 per step) is not reproduced. Success: within
1 m of the source without contact within 60 s. Starts and sources are drawn anew each episode (the report
started every episode at the room's centre).
DQN (SB3): the report's replay memory (100 k), discount 0.99, Adam; 128-128 ReLU MLP, lr 5e-4, batch 128,
2 gradient steps per 64 transitions, target net every 10 k steps, epsilon 1 -> 0.02 over the first 25 % of
``--steps`` (800 k, sized so the 250 CPU s budget reaches it: epsilon must be low before the budget ends).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from seeds_common import PeriodicEval, RelativeBearingObs, run_episodes, save, sb3_act

OPTIONS: dict[str, Any] = {"physics_hz": 120.0, "yaw_to_travel": True}


def make_env(seed: int):
    from rl_agents.sb3 import DiscreteHeadingActions, make_vec_env
    return RelativeBearingObs(DiscreteHeadingActions(make_vec_env("source_seek", n_envs=64, seed=seed, **OPTIONS)))


def face_and_fly(obs: np.ndarray) -> np.ndarray:
    """The scripted reference on the same actions and observation: turn until the source is within 15 degrees
    ahead, then fly forward; no obstacle avoidance."""
    rel = np.arctan2(obs[:, 5], obs[:, 6])
    return np.where(rel > np.radians(15), 1, np.where(rel < -np.radians(15), 2, 0)).astype(np.int64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--steps", type=int, default=800_000, help="also the horizon of the epsilon schedule")
    ap.add_argument("--max-cpu-s", type=float, default=250.0, help="training budget, CPU s of this process")
    ap.add_argument("--max-wall-s", type=float, default=720.0, help="training cap, wall s")
    ap.add_argument("--eval-every", type=int, default=200_000)
    ap.add_argument("--gradient-steps", type=int, default=2, help="per 64 transitions")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--scripted", action="store_true", help="evaluate face_and_fly instead of training DQN")
    args = ap.parse_args()
    if args.scripted:
        ev = make_env(1000)
        try:
            final = run_episodes(ev, face_and_fly, args.episodes, 1000)
        finally:
            ev.close()
        print("final", final, flush=True)
        save("source_seek_scripted", {"experiment": "source_seek_dqn", "algo": "face_and_fly", "options": OPTIONS,
                                      "final_eval": final, "command": "bench/seeds/source_seek_dqn.py --scripted"})
        return
    import torch
    from stable_baselines3 import DQN
    torch.set_num_threads(1)
    env = make_env(args.seed)
    model = DQN("MlpPolicy", env, learning_rate=5e-4, buffer_size=100_000, learning_starts=5_000, batch_size=128,
                gamma=0.99, train_freq=1, gradient_steps=args.gradient_steps, target_update_interval=10_000,
                exploration_fraction=0.25, exploration_initial_eps=1.0, exploration_final_eps=0.02,
                policy_kwargs={"net_arch": [128, 128]}, seed=args.seed, device="cpu")
    cb = PeriodicEval(lambda: make_env(1000), args.eval_every, 64, 1000, None, args.max_wall_s,
                      log=lambda s: print(s, flush=True), max_cpu_s=args.max_cpu_s)
    t0 = time.perf_counter()
    model.learn(args.steps, callback=cb)
    out: dict[str, Any] = {"experiment": "source_seek_dqn", "algo": "dqn", "seed": args.seed, "options": OPTIONS,
                           "env_steps": int(model.num_timesteps), "wall_s": time.perf_counter() - t0,
                           "train_wall_s": cb.train_wall_s(), "train_cpu_s": cb.train_cpu_s(),
                           "history": cb.history, "command": f"bench/seeds/source_seek_dqn.py --seed {args.seed}"}
    env.close()
    ev = make_env(1000)
    try:
        out["final_eval"] = run_episodes(ev, sb3_act(model), args.episodes, 1000)
    finally:
        ev.close()
    print("final", out["final_eval"], flush=True)
    save(f"source_seek_dqn_s{args.seed}", out)


if __name__ == "__main__":
    main()
