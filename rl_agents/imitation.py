"""Imitation warm start for `swarm train`: DAgger from the task's scripted baseline into the MAPPO actor.

``dagger(actor, env, steps, rounds)`` (Ross et al. 2011) plays ``rounds`` equal shares of ``steps`` agent steps
in an in-process vec env. Round 0 flies the expert (`rl_agents.baselines.scripted_policy`); later rounds fly the
student (the actor's mean action plus Gaussian ``noise``), so the data covers the states the student reaches,
not only those the expert does. Every observation of an alive agent is labelled with the expert's action, the
data set grows over the rounds, and after each round the actor's mean is fitted to it by mean squared error
(Adam, learning rate falling linearly to 0 within each fit, so the fit ends precise rather than noisy).
The log std is left alone: PPO then fine-tunes from there with its own exploration (``log_std_init``).

The expert sees exactly the observation the actor sees (the baselines read only the observation), so the actor
can represent it; what the warm start buys is a policy that starts near the expert instead of at random.
"""

from __future__ import annotations

import math
import time
from typing import Any, TextIO

import numpy as np
import torch

from rl_agents.baselines import scripted_policy
from rl_agents.errors import OptionError
from rl_agents.mappo.networks import Actor


def _fit(actor: Actor, obs: np.ndarray, target: np.ndarray, epochs: int, lr: float, batch_size: int,
         rng: np.random.Generator) -> float:
    """Fit the actor's mean to `target` (MSE, Adam); returns the last epoch's mean loss."""
    opt = torch.optim.Adam([p for n, p in actor.named_parameters() if n != "log_std"], lr=lr)
    x, y = torch.from_numpy(obs), torch.from_numpy(target)
    n = len(x)
    batch_size = max(256, min(batch_size, n // 16))     # small data sets still get 16 steps an epoch
    total = epochs * math.ceil(n / batch_size)           # the learning rate falls linearly to 0 over the fit
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: max(0.0, 1.0 - k / total))
    loss_sum, batches = math.nan, 0
    for _ in range(epochs):
        perm = torch.from_numpy(rng.permutation(n))
        loss_sum, batches = 0.0, 0
        for start in range(0, n, batch_size):
            idx = perm[start:start + batch_size]
            loss = torch.nn.functional.mse_loss(actor(x[idx]), y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            loss_sum += float(loss.detach())
            batches += 1
    return loss_sum / max(batches, 1)


def dagger(actor: Actor, env: Any, steps: int, rounds: int = 4, epochs: int = 10, lr: float = 1e-3,
           batch_size: int = 4096, noise: float = 0.1, seed: int = 0,
           log: TextIO | None = None) -> dict[str, Any]:
    """Warm-start `actor` in place by DAgger on `env` (a `SwarmVecEnv`: it must have ``.core``).

    Returns ``{"agent_steps", "samples", "rounds": [{"round", "driver", "episodes", "success_rate", "mse"}],
    "wall_time_s"}``; the success rate of each round is that of the episodes its driver flew.
    """
    if steps <= 0 or rounds <= 0:
        raise OptionError(f"imitation needs steps > 0 and rounds > 0, got steps={steps}, rounds={rounds}")
    t0 = time.perf_counter()
    expert = scripted_policy(env.core)
    rng = np.random.default_rng(seed)
    torch_gen = torch.Generator().manual_seed(seed)
    per_step = env.num_envs * env.num_agents
    steps_per_round = max(1, math.ceil(steps / rounds / per_step))
    data_obs: list[np.ndarray] = []
    data_act: list[np.ndarray] = []
    history: list[dict[str, Any]] = []
    obs, _, alive = env.reset(seed)
    agent_steps = 0
    for r in range(rounds):
        driver = "expert" if r == 0 else "student"
        episodes: list[dict[str, Any]] = []
        for _ in range(steps_per_round):
            obs = np.ascontiguousarray(obs, dtype=np.float32)
            label = np.clip(expert(obs), -1.0, 1.0).astype(np.float32)
            live = np.asarray(alive, bool)
            data_obs.append(obs[live])
            data_act.append(label[live])
            if driver == "expert":
                act = label
            else:
                with torch.no_grad():
                    mean = actor(torch.from_numpy(obs))
                    act = (mean + noise * torch.randn(mean.shape, generator=torch_gen)).numpy()
            obs, _, _, dones, _, alive, infos = env.step(act)
            if dones.any() and hasattr(expert, "reset"):
                expert.reset(dones)
            episodes += [infos[e]["episode"] for e in np.flatnonzero(dones) if "episode" in infos[e]]
            agent_steps += per_step
        samples = np.concatenate(data_obs)
        mse = _fit(actor, samples, np.concatenate(data_act), epochs, lr, batch_size, rng)
        success = float(np.mean([bool(e.get("success")) for e in episodes])) if episodes else math.nan
        history.append({"round": r, "driver": driver, "episodes": len(episodes), "success_rate": success,
                        "mse": mse})
        if log is not None:
            print(f"imitation round {r + 1}/{rounds} ({driver} flew): {len(episodes)} episodes, success "
                  f"{success:.3f}; fit on {len(samples):,} samples, mse {mse:.5f}", file=log, flush=True)
    return {"agent_steps": agent_steps, "samples": sum(len(o) for o in data_obs), "rounds": history,
            "wall_time_s": time.perf_counter() - t0}
