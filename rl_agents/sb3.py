"""Stable-Baselines3 on the packed world: ``make_vec_env(task, n_envs=64, seed=0, **options)`` -> an SB3 VecEnv.

All ``n_envs`` environments are slots of one PyBullet world (`rl_agents.envs.sim.PackedSim`, through
`rl_agents.registry.make_vec_env`), stepped together in this process as ``swarm train`` steps them, instead of
one world per env behind a ``DummyVecEnv`` / ``SubprocVecEnv``::

    import torch
    from stable_baselines3 import PPO
    from rl_agents.sb3 import env_kwargs, make_vec_env, ppo_kwargs
    torch.set_num_threads(1)                    # one thread is fastest for these small nets
    env = make_vec_env("goto", seed=0, **env_kwargs("goto"))
    PPO("MlpPolicy", env, seed=0, **ppo_kwargs("goto")).learn(300_000)

``ppo_kwargs(task)`` and ``env_kwargs(task)`` are the tuned settings (`PRESETS`) that `bench/sb3_goto.py`
measures; SB3's defaults (gamma 0.99, log std 0, 10 epochs of 2,048-step rollouts) do not learn ``goto`` in
300 k steps.

SB3's VecEnv contract, as ``DummyVecEnv`` over ``gymnasium.make("swarm/Goto-v0")`` implements it:

* ``step`` returns (obs (n_envs, obs_dim) float32, rewards (n_envs,) float32, dones (n_envs,) bool, infos).
  A finished env resets at once: its row of obs is the new episode's first observation, and its info holds
  ``terminal_observation`` (the last observation of the finished episode) and ``TimeLimit.truncated`` (True when
  the episode ran out of time rather than ended: SB3 then bootstraps its value). Every info has
  ``TimeLimit.truncated`` and ``is_success`` (False until an episode ends successfully).
* Episode statistics as SB3's ``Monitor`` writes them: ``info["episode"] = {"r": return, "l": length, "t": wall
  seconds since the env was made}`` on the last step, so ``rollout/ep_rew_mean`` and ``rollout/success_rate``
  are logged without a wrapper (``env_is_wrapped(Monitor)`` is True); the task's own figures (success,
  collisions, time_to_goal_s, ...) are in ``info["metrics"]``.
* Seeding: ``seed(s)`` (SB3 calls it with the model's seed) takes effect at the next ``reset()``, once, and
  returns ``[s, s + 1, ...]``. The slots share one world and one random stream, so the world is reseeded with
  the first of those seeds and every slot's episodes follow from it: the same seed gives the same episodes. The
  first ``reset()`` without a ``seed()`` call uses ``make_vec_env``'s seed; later unseeded resets go on with the
  streams. Reset options (``set_options``) are refused: task options are fixed when the world is built.
* ``render``/``get_images``, ``env_method`` and ``set_attr`` raise ``NotImplementedError`` saying why (headless;
  no per-env Env objects: slots are episodes of one world). ``get_attr`` reads attributes of this VecEnv
  (``render_mode``, ``task_name``, ``obs_spec``, ...), the same for every index.

Multi-agent tasks (swap, formation, ...) are flattened: each agent is one SB3 env (a row), agents share the
policy, and ``n_envs`` must be a multiple of ``n_agents`` (``n_envs / n_agents`` episodes). All agents of an
episode are done together; an agent that dies earlier observes zeros and earns 0 until its episode ends (the
"black death" convention of SuperSuit's PettingZoo-to-VecEnv conversion). The centralised critic's global state
is not passed to SB3 (its algorithms have no CTDE); use ``swarm train`` (MAPPO) for that.

Task names are those of `rl_agents.registry` plus ``goto_motor`` (``goto`` with ``action_level="motor"``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np

try:
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn, VecEnvWrapper
except ImportError as exc:  # the optional extra
    raise ImportError("rl_agents.sb3 needs Stable-Baselines3: pip install 'swarm-sitl[sb3]' "
                      "(or pip install stable-baselines3 sb3-contrib)") from exc

from rl_agents.observations import OBS_BOUND

# SB3-side task names that are a registry task with option defaults (user options override them)
TASK_ALIASES: dict[str, tuple[str, dict[str, Any]]] = {"goto_motor": ("goto", {"action_level": "motor"})}


def resolve(task: str, options: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """(registry task, options) for an SB3-side task name; aliases add their option defaults."""
    key = str(task).strip().lower().replace("-", "_")
    if key in TASK_ALIASES:
        base, defaults = TASK_ALIASES[key]
        return base, {**defaults, **options}
    return str(task), dict(options)


class SwarmSB3VecEnv(VecEnv):
    """``n_envs`` SB3 envs backed by one packed world; see the module docstring for the contract."""

    render_mode: str | None = None

    def __init__(self, task: str = "goto", n_envs: int = 64, seed: int = 0, **options: Any) -> None:
        from rl_agents.registry import make_options, make_vec_env, resolve_task
        name, options = resolve(task, options)
        cls = resolve_task(name)
        n_agents = make_options(cls, **options).n_agents
        if int(n_envs) < 1 or int(n_envs) % n_agents:
            raise ValueError(f"n_envs must be a positive multiple of n_agents ({n_agents}) for task {cls.name!r}: "
                             f"each agent is one SB3 env; got n_envs={n_envs}")
        self.swarm = make_vec_env(cls, num_envs=int(n_envs) // n_agents, seed=seed, **options)
        self.task_name = cls.name
        self.task_options = self.swarm.options
        self.n_agents = n_agents
        self.n_slots = self.swarm.num_envs
        self.obs_spec = self.swarm.obs_spec
        self.action_spec = self.swarm.action_spec
        self.act_dim = self.swarm.act_dim
        obs_space = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (self.swarm.obs_dim,), np.float32)
        act_space = gym.spaces.Box(-1.0, 1.0, (self.act_dim,), np.float32)
        super().__init__(int(n_envs), obs_space, act_space)
        self._make_seed: int | None = int(seed)
        self._actions: np.ndarray | None = None
        self._ep_return = np.zeros(self.num_envs)
        self._ep_length = np.zeros(self.num_envs, dtype=np.int64)
        self._t_start = time.time()
        self._closed = False

    @property
    def core(self):
        """The episode engine (`rl_agents.envs.core.SwarmCore`), e.g. for `rl_agents.baselines.scripted_policy`."""
        return self.swarm.core

    # ---- the VecEnv protocol -----------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        if any(self._options):
            raise ValueError("reset options are not supported: the task options are fixed when the packed world "
                             "is built; pass them to rl_agents.sb3.make_vec_env(task, **options)")
        seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else self._make_seed
        self._make_seed = None
        obs, _, _ = self.swarm.reset(seed)
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{"is_success": False} for _ in range(self.num_envs)]
        return self._rows(obs)

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions, dtype=np.float64)
        if a.size != self.num_envs * self.act_dim:
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.act_dim}) for {self.num_envs} envs "
                             f"of task {self.task_name!r}, got {a.shape}")
        self._actions = a.reshape(self.n_slots, self.n_agents, self.act_dim)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async(actions)")
        actions, self._actions = self._actions, None
        obs, _, rewards, slot_done, slot_trunc, _, slot_infos = self.swarm.step(actions)
        rew = rewards.reshape(self.num_envs).astype(np.float32)
        dones = np.repeat(slot_done, self.n_agents)
        trunc = np.repeat(slot_trunc, self.n_agents)
        self._ep_return += rew
        self._ep_length += 1
        infos: list[dict[str, Any]] = [{"TimeLimit.truncated": bool(t), "is_success": False} for t in trunc]
        for e in np.flatnonzero(slot_done):
            final, metrics = slot_infos[e]["final_obs"], slot_infos[e]["episode"]
            for a in range(self.n_agents):
                row = e * self.n_agents + a
                info = infos[row]
                info["terminal_observation"] = np.asarray(final[a], dtype=np.float32).copy()
                info["is_success"] = bool(metrics["success"])
                info["episode"] = {"r": float(self._ep_return[row]), "l": int(self._ep_length[row]),
                                   "t": round(time.time() - self._t_start, 6)}
                info["metrics"] = dict(metrics)
                if self.n_agents > 1:
                    info["agent"] = a
            rows = slice(e * self.n_agents, (e + 1) * self.n_agents)
            self._ep_return[rows] = 0.0
            self._ep_length[rows] = 0
        return self._rows(obs), rew, dones, infos

    def _rows(self, obs: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(obs.reshape(self.num_envs, -1), dtype=np.float32)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.swarm.close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """``[seed, seed + 1, ...]`` for the next reset; the world is reseeded with ``seed`` (module docstring)."""
        return super().seed(seed)

    # ---- attributes and methods of "sub-envs" ----------------------------------------------------------------
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of this VecEnv (every slot has the same task, spaces and options), once per index."""
        value = getattr(self, attr_name)   # AttributeError for unknown names, as has_attr expects
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError(f"set_attr({attr_name!r}): the {self.num_envs} envs are slots of one packed "
                                  "world with no per-env objects; task options are fixed at make_vec_env(...)")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        raise NotImplementedError(f"env_method({method_name!r}): the {self.num_envs} envs are slots of one packed "
                                  "world, not gymnasium Env objects; use gymnasium.make('swarm/...') for a "
                                  "single Env")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """True only for Monitor (and its bases): every env reports Monitor's episode statistics itself."""
        wrapped = isinstance(wrapper_class, type) and issubclass(Monitor, wrapper_class)
        return [wrapped for _ in self._get_indices(indices)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        raise NotImplementedError("the packed world is headless and has no renderer; to watch a policy fly, run "
                                  "it in `swarm sim` and follow it with a ground station")

    def get_images(self) -> Sequence[np.ndarray | None]:
        raise NotImplementedError("the packed world is headless: no images (see render)")


# Tuned settings per SB3-side task: PPO's keyword arguments (``policy_kwargs`` as plain data) and the env's.
# goto: the `swarm train goto` preset's settings where SB3 has them (64 envs x 32 steps a rollout, 4 minibatches,
# 5 epochs, lr 1e-3 annealed linearly to 0, gamma 0.98, no entropy bonus, 64-64 tanh MLP, log std -0.7), physics
# at 120 Hz; measured by bench/sb3_goto.py (docs/benchmarks.md).
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "goto": {
        "ppo": {"n_steps": 32, "batch_size": 512, "n_epochs": 5, "learning_rate": 1e-3, "anneal_lr": True,
                "gamma": 0.98, "gae_lambda": 0.95, "ent_coef": 0.0, "device": "cpu",
                "policy_kwargs": {"net_arch": [64, 64], "activation_fn": "tanh", "log_std_init": -0.7}},
        "env": {"n_envs": 64, "physics_hz": 120.0},
    },
}


def _preset(task: str) -> dict[str, dict[str, Any]]:
    key = str(task).strip().lower().replace("-", "_")
    if key not in PRESETS:
        raise ValueError(f"no tuned SB3 preset for task {task!r}; presets exist for: {', '.join(sorted(PRESETS))}")
    return PRESETS[key]


def ppo_kwargs(task: str = "goto") -> dict[str, Any]:
    """Keyword arguments for ``stable_baselines3.PPO("MlpPolicy", env, **ppo_kwargs(task))``: the tuned settings.

    A fresh dict each call (edit it freely): the learning rate as SB3's schedule (annealed linearly to 0 over
    ``learn``'s steps) and ``policy_kwargs`` with the torch activation class. Use it with
    ``make_vec_env(task, **env_kwargs(task))``: ``batch_size`` assumes that env count.
    """
    import torch
    ppo = dict(_preset(task)["ppo"])
    lr, anneal = float(ppo.pop("learning_rate")), bool(ppo.pop("anneal_lr"))
    ppo["learning_rate"] = _LinearSchedule(lr) if anneal else lr
    pk = dict(ppo["policy_kwargs"])
    pk["net_arch"] = list(pk["net_arch"])
    pk["activation_fn"] = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[pk["activation_fn"]]
    ppo["policy_kwargs"] = pk
    return ppo


def env_kwargs(task: str = "goto") -> dict[str, Any]:
    """Keyword arguments for ``make_vec_env(task, seed=..., **env_kwargs(task))``: ``n_envs`` and task options."""
    return dict(_preset(task)["env"])


def task_options(task: str = "goto") -> dict[str, Any]:
    """The preset's task options alone (``env_kwargs`` without ``n_envs``), e.g. for `evaluate`."""
    return {k: v for k, v in env_kwargs(task).items() if k != "n_envs"}


class _LinearSchedule:
    """SB3 learning-rate schedule ``lr * progress_remaining`` (picklable, unlike a lambda, so models save)."""

    def __init__(self, lr: float) -> None:
        self.lr = float(lr)

    def __call__(self, progress_remaining: float) -> float:
        return self.lr * float(progress_remaining)

    def __repr__(self) -> str:
        return f"linear({self.lr:g} -> 0)"


def make_vec_env(task: str = "goto", n_envs: int = 64, seed: int = 0, **options: Any) -> SwarmSB3VecEnv:
    """An SB3 VecEnv of ``n_envs`` envs of ``task`` in one packed world; options are the task's (registry)."""
    return SwarmSB3VecEnv(task, n_envs=n_envs, seed=seed, **options)


class DiscreteHeadingActions(VecEnvWrapper):
    """Three discrete actions for `source_seek` with ``yaw_to_travel``: 0 forward, 1 turn left, 2 turn right.

    Relative to the vehicle's current heading (the ``heading_sin``/``heading_cos`` of its observation): forward
    flies ``speed_frac`` x max speed along it; a turn asks for a heading ``turn_deg`` to the left or right and
    creeps ``creep_frac`` x max speed that way (a velocity setpoint needs some speed for ``yaw_to_travel`` to
    turn the vehicle), so holding a turn yaws at the autopilot's rate limit, like a yaw-rate command. Velocities
    are world-frame 2-D setpoints, as the task expects.
    """

    def __init__(self, venv: VecEnv, turn_deg: float = 30.0, speed_frac: float = 1.0,
                 creep_frac: float = 0.2) -> None:
        base: Any = venv.unwrapped       # (a SwarmSB3VecEnv if it has an obs_spec)
        names = getattr(base, "obs_spec", None) and base.obs_spec.config.extra_names
        if venv.action_space.shape != (2,) or not names or "heading_sin" not in names:
            raise ValueError("DiscreteHeadingActions needs source_seek with yaw_to_travel=True (2-D velocity "
                             f"actions and the heading in the observation), got actions {venv.action_space}")
        super().__init__(venv, action_space=gym.spaces.Discrete(3))
        self._i_sin = base.obs_spec.slices()["extra"].start + names.index("heading_sin")
        self.turn_rad = math.radians(turn_deg)
        self.speed_frac, self.creep_frac = float(speed_frac), float(creep_frac)
        self.heading = np.zeros(self.num_envs)

    def _read_heading(self, obs: np.ndarray) -> None:
        self.heading = np.arctan2(obs[:, self._i_sin], obs[:, self._i_sin + 1])

    def reset(self) -> np.ndarray:
        obs = cast(np.ndarray, self.venv.reset())       # (a Box observation space: one array)
        self._read_heading(obs)
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions).reshape(self.num_envs).astype(np.int64)
        if np.any((a < 0) | (a > 2)):
            raise ValueError(f"discrete actions must be 0 (forward), 1 (left) or 2 (right), got {a[(a < 0) | (a > 2)]}")
        target = self.heading + self.turn_rad * ((a == 1).astype(float) - (a == 2))
        speed = np.where(a == 0, self.speed_frac, self.creep_frac)
        self.venv.step_async(np.stack([speed * np.cos(target), speed * np.sin(target)], axis=1))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rew, dones, infos = self.venv.step_wait()
        self._read_heading(cast(np.ndarray, obs))
        return obs, rew, dones, infos


def policy_fn(model: Any, deterministic: bool = True):
    """An SB3 model as a `rl_agents.baselines.evaluate` policy: obs (E, A, obs_dim) -> actions (E, A, act_dim)."""

    def act(obs: np.ndarray) -> np.ndarray:
        flat = np.asarray(obs, dtype=np.float32).reshape(-1, obs.shape[-1])
        action, _ = model.predict(flat, deterministic=deterministic)
        return np.asarray(action, dtype=np.float64).reshape(obs.shape[:-1] + (-1,))

    return act


def evaluate(model: Any, task: str, episodes: int = 500, seed: int = 1000, deterministic: bool = True,
             **options: Any) -> dict[str, Any]:
    """`rl_agents.baselines.evaluate` of an SB3 model on ``episodes`` fresh episodes from ``seed`` (64 slots)."""
    from rl_agents.baselines import evaluate as run
    name, options = resolve(task, options)
    return run(name, policy_fn(model, deterministic), episodes=episodes, seed=seed, num_envs=64, **options)
