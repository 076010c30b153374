"""What the seed-paper experiments share: the papers' observation wrappers, a held-out evaluation loop with
per-step smoothness figures, a periodic-evaluation callback for SB3, and the JSON/machine record."""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from frames import yaw_from_matrix

OUT = Path("bench/out/seeds")


# ---- observations ------------------------------------------------------------------------------------------
class PaperObs15(VecEnvWrapper):
    """The PPO/A2C report's 15-dim observation from a motor-level task's own one (goal, vel, attitude, rates):

    position relative to the goal (m), velocity (m/s), acceleration (m/s^2, finite difference of the estimated
    velocity between policy steps, / 10), roll, pitch, yaw (rad), body rates (rad/s, / 10). Every value comes from
    the estimator's (noisy) view the task observes.
    """

    ACC_SCALE = 10.0

    def __init__(self, venv: VecEnv) -> None:
        base = venv.unwrapped
        sl = base.obs_spec.slices()
        if not {"goal", "vel", "attitude", "body_rates"} <= set(sl):
            raise ValueError(f"PaperObs15 needs goal, vel, attitude and body_rates fields, got {list(sl)}")
        super().__init__(venv, observation_space=gym.spaces.Box(-10.0, 10.0, (15,), np.float32))
        cfg = base.obs_spec.config
        self.sl, self.cfg = sl, cfg
        self.dt = base.core.dt
        self.prev_vel = np.zeros((self.num_envs, 3))

    def _convert(self, obs: np.ndarray, prev_vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, sl = self.cfg, self.sl
        rel = -obs[:, sl["goal"]] * c.pos_scale_m                     # pos - goal
        vel = obs[:, sl["vel"]] * c.vel_scale_m_s
        acc = (vel - prev_vel) / self.dt / self.ACC_SCALE
        rot = obs[:, sl["attitude"]].reshape(-1, 3, 3)
        roll = np.arctan2(rot[:, 2, 1], rot[:, 2, 2])
        pitch = np.arcsin(np.clip(-rot[:, 2, 0], -1.0, 1.0))
        yaw = yaw_from_matrix(rot)
        rates = obs[:, sl["body_rates"]] * c.rate_scale_rad_s / 10.0
        out = np.concatenate([rel, vel, acc, np.stack([roll, pitch, yaw], 1), rates], axis=1)
        return np.clip(out, -10.0, 10.0).astype(np.float32), vel

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        vel = obs[:, self.sl["vel"]] * self.cfg.vel_scale_m_s
        out, self.prev_vel = self._convert(obs, vel)
        return out

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        for k in np.flatnonzero(dones):
            term = infos[k]["terminal_observation"][None]
            infos[k]["terminal_observation"] = self._convert(term, self.prev_vel[k:k + 1])[0][0]
        vel_now = obs[:, self.sl["vel"]] * self.cfg.vel_scale_m_s
        prev = np.where(dones[:, None], vel_now, self.prev_vel)       # a new episode starts with zero acceleration
        out, self.prev_vel = self._convert(obs, prev)
        return out, rew, dones, infos


class RelativeBearingObs(VecEnvWrapper):
    """The DQN report's observation from `source_seek` with ``yaw_to_travel``: the four range finders (body
    frame: front, back, left, right, / 4 m), the distance to the source (/ 5 m) and the bearing to it relative to
    the vehicle's heading (sin, cos): 7 values."""

    def __init__(self, venv: VecEnv) -> None:
        base = venv.unwrapped
        self.sl = base.obs_spec.slices()
        names = base.obs_spec.config.extra_names
        if "ranges" not in self.sl or "heading_sin" not in names:
            raise ValueError("RelativeBearingObs needs source_seek with yaw_to_travel=True")
        self.i_sin = self.sl["extra"].start + names.index("heading_sin")
        super().__init__(venv, observation_space=gym.spaces.Box(-10.0, 10.0, (7,), np.float32))

    def _convert(self, obs: np.ndarray) -> np.ndarray:
        g = obs[:, self.sl["goal"]]
        bearing = np.arctan2(g[:, 1], g[:, 2])
        heading = np.arctan2(obs[:, self.i_sin], obs[:, self.i_sin + 1])
        rel = bearing - heading
        return np.concatenate([obs[:, self.sl["ranges"]], g[:, :1], np.sin(rel)[:, None], np.cos(rel)[:, None]],
                              axis=1).astype(np.float32)

    def reset(self) -> np.ndarray:
        return self._convert(self.venv.reset())

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        for k in np.flatnonzero(dones):
            infos[k]["terminal_observation"] = self._convert(infos[k]["terminal_observation"][None])[0]
        return self._convert(obs), rew, dones, infos


# ---- evaluation ------------------------------------------------------------------------------------------
def run_episodes(venv: VecEnv, act: Callable[[np.ndarray], np.ndarray], episodes: int, seed: int,
                 on_done: Callable[[np.ndarray], None] | None = None, smoothness: bool = False) -> dict[str, Any]:
    """``episodes`` held-out episodes (seed ``seed``, spread evenly over the envs, extra ones dropped so short
    episodes are not over-counted); ``act(obs) -> actions``. With ``smoothness`` (motor-level tasks) each episode
    also gets the mean |change of the motor commands| per step (0..1 of max rpm), the RMS body rate (rad/s) and
    the RMS tilt (deg), from the true state."""
    base = venv.unwrapped
    n = venv.num_envs
    quota = [episodes // n + (1 if k < episodes % n else 0) for k in range(n)]
    got: list[list[dict[str, Any]]] = [[] for _ in range(n)]
    venv.seed(seed)
    obs = venv.reset()
    h = base.core.hover_nominal
    prev_cmd = None
    acc = {"jitter": np.zeros(n), "rate2": np.zeros(n), "tilt2": np.zeros(n), "steps": np.zeros(n)}
    t0 = time.perf_counter()
    while any(len(got[k]) < quota[k] for k in range(n)):
        a = act(obs)
        if smoothness:
            a_c = np.clip(np.asarray(a, dtype=float), -1, 1)
            cmd = np.where(a_c >= 0, h + a_c * (1 - h), h * (1 + a_c))
            if prev_cmd is not None:
                acc["jitter"] += np.abs(cmd - prev_cmd).mean(1)
            prev_cmd = cmd
        obs, _, dones, infos = venv.step(a)
        if smoothness:
            rates = base.core.sim.true_rates()[:, 0]
            tilt = np.degrees(np.arccos(np.clip(base.core.sim.true_rot()[:, 0, 2, 2], -1, 1)))
            acc["rate2"] += (rates ** 2).sum(1)
            acc["tilt2"] += tilt ** 2
            acc["steps"] += 1
        if dones.any() and on_done is not None:
            on_done(dones)
        for k in np.flatnonzero(dones):
            ep = dict(infos[k]["metrics"])
            ep["sb3_return"] = infos[k]["episode"]["r"]
            if smoothness:
                s = max(acc["steps"][k], 1)
                ep["motor_jitter"] = acc["jitter"][k] / max(s - 1, 1)
                ep["rms_rate_rad_s"] = math.sqrt(acc["rate2"][k] / s)
                ep["rms_tilt_deg"] = math.sqrt(acc["tilt2"][k] / s)
                for key in acc:
                    acc[key][k] = 0.0
                if prev_cmd is not None:
                    prev_cmd[k] = h
            if len(got[k]) < quota[k]:
                got[k].append(ep)
    eps = [e for row in got for e in row]
    ttg = [e["time_to_goal_s"] for e in eps if e["success"] and math.isfinite(e["time_to_goal_s"])]
    out: dict[str, Any] = {"episodes": len(eps), "seed": seed, "wall_s": time.perf_counter() - t0,
                           "success_rate": float(np.mean([e["success"] for e in eps])),
                           "mean_return": float(np.mean([e["return"] for e in eps])),
                           "time_to_goal_s": float(np.mean(ttg)) if ttg else math.nan,
                           "collision_episodes": int(sum(e["collisions"] > 0 for e in eps)),
                           "out_of_bounds": int(sum(e["out_of_bounds"] for e in eps)),
                           "mean_length": float(np.mean([e["length"] for e in eps]))}
    if smoothness:
        for key in ("motor_jitter", "rms_rate_rad_s", "rms_tilt_deg"):
            out[key] = float(np.mean([e[key] for e in eps]))
    return out


def sb3_act(model: Any) -> Callable[[np.ndarray], np.ndarray]:
    return lambda obs: model.predict(obs, deterministic=True)[0]


class PeriodicEval(BaseCallback):
    """Every ``every`` env steps: evaluate the deterministic policy on ``make_eval()`` (held-out seed); record
    (env steps, training wall and CPU s without evaluations, success); stop at ``target`` success or when the
    budget is spent: ``max_cpu_s`` CPU seconds of this process (the fair budget on a shared machine) or the
    ``max_wall_s`` cap."""

    def __init__(self, make_eval: Callable[[], VecEnv], every: int, episodes: int, seed: int,
                 target: float | None, max_wall_s: float, log: Callable[[str], None] = print,
                 max_cpu_s: float = math.inf) -> None:
        super().__init__()
        self.make_eval, self.every, self.episodes, self.seed = make_eval, every, episodes, seed
        self.target, self.max_wall_s, self.max_cpu_s, self.log = target, max_wall_s, max_cpu_s, log
        self.history: list[dict[str, Any]] = []
        self.reached: dict[str, Any] | None = None
        self._next = every
        self._eval_s = self._eval_cpu_s = 0.0
        self._t0 = self._c0 = 0.0

    def _on_training_start(self) -> None:
        self._t0, self._c0 = time.perf_counter(), time.process_time()

    def train_wall_s(self) -> float:
        return time.perf_counter() - self._t0 - self._eval_s

    def train_cpu_s(self) -> float:
        """CPU seconds of this process spent training (the fair figure on a shared machine)."""
        return time.process_time() - self._c0 - self._eval_cpu_s

    def spent(self) -> bool:
        return self.train_wall_s() >= self.max_wall_s or self.train_cpu_s() >= self.max_cpu_s

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next and not self.spent():
            return True
        self._next = self.num_timesteps + self.every
        t, c = time.perf_counter(), time.process_time()
        env = self.make_eval()
        try:
            r = run_episodes(env, sb3_act(self.model), self.episodes, self.seed)
        finally:
            env.close()
        self._eval_s += time.perf_counter() - t
        self._eval_cpu_s += time.process_time() - c
        row = {"env_steps": int(self.num_timesteps), "train_wall_s": self.train_wall_s(),
               "train_cpu_s": self.train_cpu_s(), "success_rate": r["success_rate"], "mean_return": r["mean_return"]}
        self.history.append(row)
        self.log(f"eval {row}")
        if self.target is not None and r["success_rate"] >= self.target and self.reached is None:
            self.reached = row
            return False
        return not self.spent()


# ---- records -----------------------------------------------------------------------------------------------
def machine() -> dict[str, Any]:
    import torch
    return {"cpus": os.cpu_count(), "cpu": platform.processor() or platform.machine(),
            "python": platform.python_version(), "torch": torch.__version__,
            "load_avg_1min": os.getloadavg()[0], "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


def save(name: str, data: dict[str, Any]) -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.json"
    path.write_text(json.dumps({**data, "machine": machine()}, indent=2, default=float))
    print(f"wrote {path}", flush=True)
    return path
