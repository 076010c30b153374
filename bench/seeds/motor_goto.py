"""PPO vs A2C vs PID, after the quadcopter-controller report: motor-level goto with its 15-dim observation,
sensor and motor noise and wind; mean return, success, time to goal and smoothness.

    .venv/bin/python bench/seeds/motor_goto.py --algo ppo --seed 1     # 200 CPU s of training, <= 720 s wall
    .venv/bin/python bench/seeds/motor_goto.py --algo a2c --seed 1
    .venv/bin/python bench/seeds/motor_goto.py --algo pid               # no training

The `goto` task at the motor level (four motor commands around hover, 60 Hz; physics 120 Hz) with the noise of
`goto_motor.pt`: realistic sensors (noisy, biased position, velocity, attitude), 2 % motor-command noise every
tick, 0.5 m/s steady wind and 0.2 m/s gusts. The learners see the report's 15 values (`PaperObs15`: position
relative to the goal, velocity, acceleration, roll/pitch/yaw, body rates); the PID (`rl_agents.baselines.
motor_pid_policy`: position PID + geometric attitude control + mixer) reads the task's own observation from
the same estimator. The reward is the task's (progress, +0.1 per 0.1 s within 0.1 m, -5 crash, +5 success);
the report's own reward and episode length are not ours, so returns compare between our algorithms only.
Both learners get the same env-step budget (``--steps``), 64 envs, 64-64 tanh MLPs, log std -1.6 at start.
Evaluation: 500 held-out episodes (seed 1000), deterministic; smoothness = mean |change of each motor command|
per step (fraction of max rpm), RMS body rate and RMS tilt over the episode, from the true state.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from seeds_common import PaperObs15, PeriodicEval, run_episodes, save

OPTIONS: dict[str, Any] = {"action_level": "motor", "physics_hz": 120.0, "policy_hz": 60.0,
                           "sensor_noise": "realistic", "motor_noise": 0.02, "wind_m_s": 0.5, "gust_m_s": 0.2}


def make_env(seed: int, wrap: bool = True):
    from rl_agents.sb3 import make_vec_env
    env = make_vec_env("goto", n_envs=64, seed=seed, **OPTIONS)
    return PaperObs15(env) if wrap else env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algo", choices=("ppo", "a2c", "pid"), required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--steps", type=int, default=3_000_000)
    ap.add_argument("--max-cpu-s", type=float, default=200.0, help="training budget, CPU s of this process")
    ap.add_argument("--max-wall-s", type=float, default=720.0, help="training cap, wall s")
    ap.add_argument("--eval-every", type=int, default=500_000)
    ap.add_argument("--episodes", type=int, default=500)
    args = ap.parse_args()
    import torch
    torch.set_num_threads(1)
    out: dict[str, Any] = {"experiment": "motor_goto", "algo": args.algo, "seed": args.seed, "options": OPTIONS,
                           "command": f"bench/seeds/motor_goto.py --algo {args.algo} --seed {args.seed}"}
    if args.algo == "pid":
        from rl_agents.baselines import motor_pid_policy
        env = make_env(1000, wrap=False)
        pid = motor_pid_policy(env.core)
        try:
            final = run_episodes(env, lambda obs: pid(obs[:, None, :])[:, 0], args.episodes, 1000,
                                 on_done=pid.reset, smoothness=True)
        finally:
            env.close()
    else:
        from stable_baselines3 import A2C, PPO
        env = make_env(args.seed)
        pk = {"net_arch": [64, 64], "activation_fn": torch.nn.Tanh, "log_std_init": -1.6}
        if args.algo == "ppo":
            model = PPO("MlpPolicy", env, n_steps=64, batch_size=1024, n_epochs=5, learning_rate=3e-4, gamma=0.99,
                        seed=args.seed, device="cpu", policy_kwargs=pk)
        else:
            model = A2C("MlpPolicy", env, n_steps=8, learning_rate=7e-4, gamma=0.99, seed=args.seed, device="cpu",
                        policy_kwargs=pk)
        cb = PeriodicEval(lambda: make_env(1000), args.eval_every, 64, 1000, None, args.max_wall_s,
                          log=lambda s: print(s, flush=True), max_cpu_s=args.max_cpu_s)
        t0 = time.perf_counter()
        model.learn(args.steps, callback=cb)
        out.update(env_steps=int(model.num_timesteps), wall_s=time.perf_counter() - t0,
                   train_wall_s=cb.train_wall_s(), train_cpu_s=cb.train_cpu_s(), history=cb.history)
        env.close()
        ev = make_env(1000)
        try:
            final = run_episodes(ev, lambda obs: model.predict(obs, deterministic=True)[0], args.episodes, 1000,
                                 smoothness=True)
        finally:
            ev.close()
    out["final_eval"] = final
    print("final", final, flush=True)
    save(f"motor_goto_{args.algo}_s{args.seed}", out)


if __name__ == "__main__":
    main()
