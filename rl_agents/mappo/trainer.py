"""MAPPO trainer: shared actor, centralised critic, PPO updates, checkpoints."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from rl_agents.runtime.checkpoint import CHECKPOINT_FORMAT, CheckpointError, load_actor, load_checkpoint

from .backends import BackendKind, RolloutBackend, make_collector
from .buffer import RolloutBatch, compute_gae
from .config import MAPPOConfig
from .losses import actor_loss, value_loss
from .networks import Actor, Critic, PooledCritic
from .rollout import Collector, RolloutWorker
from .value_norm import ValueNorm
from .vec_env import VecMAEnv

__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "IterationCallback", "MAPPOTrainer", "load_actor", "load_checkpoint"]

IterationCallback = Callable[[dict[str, Any]], Any]


class MAPPOTrainer:
    """CTDE PPO on any VecMAEnv (in-process, SubprocVecMAEnv, or Ray rollout actors via a collector).

    ``train(total_agent_steps)`` runs iterations (collect ``rollout_steps`` per env, then ``epochs`` x
    ``num_minibatches`` PPO updates) until the trainer's cumulative agent-step count reaches the target,
    so a resumed trainer continues towards the same target.
    """

    def __init__(
        self,
        env: VecMAEnv | Callable[[], VecMAEnv] | Collector | None = None,
        config: MAPPOConfig | None = None,
        *,
        backend: BackendKind = "local",
        num_workers: int = 1,
        address: str | None = None,
        collector: Collector | None = None,
    ) -> None:
        """``env`` is a VecMAEnv, a zero-argument env factory, or a ready collector (e.g. a RayRolloutPool).

        With a factory, ``backend`` picks where rollouts run: ``"local"`` (default; ``num_workers`` > 1 steps
        the env copies in a SubprocVecMAEnv) or ``"ray"`` (``num_workers`` Ray actors, on the cluster at
        ``address``; see ``rl_agents.mappo.ray_backend``). The algorithm is the same for every backend.
        """
        self.config = cfg = config if config is not None else MAPPOConfig()
        torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        source = _rollout_source(env, collector, RolloutBackend(backend, num_workers, address), cfg)
        if _is_collector(source):
            self.env: VecMAEnv | None = getattr(source, "env", None)
            dims: Any = source if hasattr(source, "obs_dim") else self.env   # None when the envs live elsewhere
        else:
            self.env = dims = cast(VecMAEnv, source)
        self.num_agents, self.obs_dim = int(dims.num_agents), int(dims.obs_dim)
        self.state_dim, self.act_dim = int(dims.state_dim), int(dims.act_dim)
        self.actor = Actor(self.obs_dim, self.act_dim, cfg.hidden_sizes, cfg.layer_norm, cfg.log_std_init)
        self.critic: Critic | PooledCritic
        if cfg.critic == "pooled":
            if self.state_dim != self.num_agents * (self.obs_dim + 1) + 1:
                raise ValueError(f"critic 'pooled' needs the per-agent state (A x (obs_dim + 1) + 1 = "
                                 f"{self.num_agents * (self.obs_dim + 1) + 1}), the env's state has {self.state_dim}: "
                                 "the task must set critic_state = 'agents'")
            self.critic = PooledCritic(self.obs_dim + 1, cfg.critic_hidden, cfg.layer_norm)
        else:
            self.critic = Critic(self.state_dim, self.num_agents, cfg.critic_hidden, cfg.layer_norm)
        self.actor_opt = _adam(self.actor, cfg.lr_actor, cfg.adam_eps)
        self.critic_opt = _adam(self.critic, cfg.lr_critic, cfg.adam_eps)
        self.value_norm = ValueNorm(cfg.value_norm_beta)
        # the rollout source: a local RolloutWorker on self.env, or an injected / Ray collector
        self.worker: Collector = (cast(Collector, source) if self.env is not source
                                  else RolloutWorker(cast(VecMAEnv, source), self.actor, seed=cfg.seed))
        self.iteration = 0
        self.agent_steps = 0
        self.metrics: list[dict[str, Any]] = []
        self._rng = np.random.default_rng(cfg.seed)

    # ----------------------------------------------------------------- training
    def train(
        self, total_agent_steps: int, callback: IterationCallback | None = None
    ) -> list[dict[str, Any]]:
        """Train until ``self.agent_steps >= total_agent_steps``; returns this call's per-iteration metrics.

        ``callback(metrics)`` runs after each iteration; returning True stops training.
        """
        horizon = self.config.total_steps or total_agent_steps
        out: list[dict[str, Any]] = []
        while self.agent_steps < total_agent_steps:
            progress = min(self.agent_steps / max(horizon, 1), 1.0)
            lr_a, lr_c, ent_coef = self._schedules(progress)
            t0 = time.perf_counter()
            batch = self.worker.collect(self.actor.state_dict(), self.config.rollout_steps)
            t_collect = time.perf_counter() - t0
            stats = self.update(batch, ent_coef)
            dt = time.perf_counter() - t0
            self.iteration += 1
            self.agent_steps += batch.agent_steps
            m = {
                "iteration": self.iteration,
                "agent_steps": self.agent_steps,
                **_episode_stats(batch.episodes),
                **stats,
                "lr": lr_a,
                "lr_critic": lr_c,
                "ent_coef": ent_coef,
                "collect_time": t_collect,
                "update_time": dt - t_collect,
                "fps": batch.agent_steps / dt,
            }
            pool_stats = getattr(self.worker, "stats", None)
            if pool_stats is not None:
                m.update(pool_stats())
            self.metrics.append(m)
            out.append(m)
            if callback is not None and callback(m) is True:
                break
        return out

    def _schedules(self, progress: float) -> tuple[float, float, float]:
        cfg = self.config
        frac = 1.0 - progress if cfg.lr_schedule == "linear" else 1.0
        lr_a, lr_c = cfg.lr_actor * frac, cfg.lr_critic * frac
        for opt, lr in ((self.actor_opt, lr_a), (self.critic_opt, lr_c)):
            for group in opt.param_groups:
                group["lr"] = lr
        ent = cfg.ent_coef_start
        if cfg.ent_schedule == "linear":
            ent = cfg.ent_coef_start + (cfg.ent_coef_end - cfg.ent_coef_start) * progress
        return lr_a, lr_c, ent

    @torch.no_grad()
    def compute_advantages(self, batch: RolloutBatch) -> tuple[np.ndarray, np.ndarray]:
        """(advantages, returns) [T, E, A] in reward units, from the current critic."""
        values = self._values(batch.states)
        next_values = self._values(batch.next_states)
        return compute_gae(
            batch.rewards, values, next_values, batch.dones, batch.truncated,
            self.config.gamma, self.config.gae_lambda,
        )

    def _values(self, states: np.ndarray) -> np.ndarray:
        v = self.critic(torch.from_numpy(states))
        if self.config.value_norm:
            v = self.value_norm.denormalize(v)
        return v.numpy()

    def update(self, batch: RolloutBatch, ent_coef: float | None = None) -> dict[str, float]:
        """PPO epochs on one rollout; returns mean losses and diagnostics."""
        cfg = self.config
        if ent_coef is None:
            ent_coef = cfg.ent_coef_start
        adv, returns = self.compute_advantages(batch)
        n = batch.num_steps * batch.obs.shape[1]  # samples are env steps; all agents of a step stay together
        obs = torch.from_numpy(batch.obs.reshape(n, self.num_agents, -1))
        actions = torch.from_numpy(batch.actions.reshape(n, self.num_agents, -1))
        old_logp = torch.from_numpy(batch.log_probs.reshape(n, self.num_agents))
        alive = torch.from_numpy(batch.alive.reshape(n, self.num_agents))
        states = torch.from_numpy(batch.states.reshape(n, -1))
        adv_t = torch.from_numpy(adv.reshape(n, self.num_agents))
        ret_t = torch.from_numpy(returns.reshape(n, self.num_agents))
        if cfg.adv_norm:
            live = adv_t[alive] if bool(alive.any()) else adv_t.reshape(-1)
            adv_t = (adv_t - live.mean()) / (live.std(unbiased=False) + 1e-8)
        if cfg.value_norm:
            self.value_norm.update(ret_t)
            target = self.value_norm.normalize(ret_t)
        else:
            target = ret_t
        mb = max(n // cfg.num_minibatches, 1)
        train_actor = self.iteration >= cfg.critic_warmup_iterations
        sums: dict[str, float] = {}
        count = 0
        for _ in range(cfg.epochs):
            perm = torch.from_numpy(self._rng.permutation(n))
            for start in range(0, mb * cfg.num_minibatches, mb):
                idx = perm[start : start + mb]
                with torch.set_grad_enabled(train_actor):   # critic warm-up: the stats only, no graph
                    loss_pi, st = actor_loss(
                        self.actor, obs[idx], actions[idx], old_logp[idx], adv_t[idx], alive[idx],
                        cfg.clip, ent_coef,
                    )
                if train_actor:
                    self.actor_opt.zero_grad(set_to_none=True)
                    loss_pi.backward()
                    st["actor_grad_norm"] = float(
                        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.max_grad_norm)
                    )
                    self.actor_opt.step()
                loss_v = value_loss(self.critic(states[idx]), target[idx], cfg.huber_delta)
                self.critic_opt.zero_grad(set_to_none=True)
                loss_v.backward()
                st["critic_grad_norm"] = float(
                    torch.nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
                )
                self.critic_opt.step()
                st["value_loss"] = float(loss_v.detach())
                for k, v in st.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
            if cfg.target_kl is not None and sums["approx_kl"] / count > cfg.target_kl:
                break
        out = {k: v / count for k, v in sums.items()}
        out["alive_frac"] = float(alive.float().mean())
        out["std"] = float(self.actor.log_std.detach().exp().mean())
        out["explained_variance"] = _explained_variance(returns - adv, returns)  # pre-update critic
        return out

    # ----------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: networks, optimisers, value norm, counters, config, dims."""
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_dict(),
            "dims": self.dims(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "value_norm": self.value_norm.state_dict(),
            "iteration": self.iteration,
            "agent_steps": self.agent_steps,
            "rng": self._rng.bit_generator.state,
        }

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Restore from ``state_dict()``; the env dimensions must match."""
        if sd.get("dims") != self.dims():
            raise ValueError(f"checkpoint dims {sd.get('dims')} != env dims {self.dims()}")
        self.actor.load_state_dict(sd["actor"])
        self.critic.load_state_dict(sd["critic"])
        self.actor_opt.load_state_dict(sd["actor_opt"])
        self.critic_opt.load_state_dict(sd["critic_opt"])
        self.value_norm.load_state_dict(sd["value_norm"])
        self.iteration = int(sd["iteration"])
        self.agent_steps = int(sd["agent_steps"])
        if "rng" in sd:
            self._rng.bit_generator.state = sd["rng"]
        local_actor = getattr(self.worker, "actor", None)  # remote collectors get weights with every collect
        if local_actor is not None:
            local_actor.load_state_dict(self.actor.state_dict())

    def dims(self) -> dict[str, int]:
        return {
            "num_agents": self.num_agents, "obs_dim": self.obs_dim,
            "state_dim": self.state_dim, "act_dim": self.act_dim,
        }

    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> None:
        """torch.save the state dict plus metrics history and ``extra`` (plain Python / tensors only)."""
        ckpt = self.state_dict()
        ckpt["metrics"] = [_plain(m) for m in self.metrics]
        ckpt["extra"] = dict(extra or {})
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(ckpt, tmp)
        tmp.replace(path)

    def load(self, path: str | Path) -> dict[str, Any]:
        """Restore a ``save``d checkpoint into this trainer; returns its ``extra`` dict."""
        ckpt = load_checkpoint(path)
        self.load_state_dict(ckpt)
        self.metrics = list(ckpt.get("metrics", []))
        return dict(ckpt.get("extra", {}))

    def close(self) -> None:
        """Close the collector: the env (stops SubprocVecMAEnv workers) or the Ray rollout actors."""
        self.worker.close()


def _adam(module: torch.nn.Module, lr: float, eps: float) -> torch.optim.Adam:
    try:  # the fused CPU kernel (torch >= 2.4) is ~2x faster for these small networks
        return torch.optim.Adam(module.parameters(), lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(module.parameters(), lr=lr, eps=eps)


def _is_collector(obj: Any) -> bool:
    return not isinstance(obj, type) and hasattr(obj, "collect") and not hasattr(obj, "step")


def _rollout_source(env: Any, collector: Collector | None, backend: RolloutBackend,
                    cfg: MAPPOConfig) -> VecMAEnv | Collector:
    """What the trainer collects from: an injected collector, or `make_collector` on the env (factory)."""
    if collector is None and _is_collector(env):
        env, collector = None, env
    if collector is not None and env is not None:
        raise ValueError("pass either env or collector, not both")
    if collector is not None:
        return collector
    if env is None:
        raise ValueError("MAPPOTrainer needs an env, an env factory or a collector")
    return make_collector(backend, env, cfg)


def _episode_stats(episodes: list[dict[str, Any]]) -> dict[str, float]:
    if not episodes:
        return {"episodes": 0, "mean_return": math.nan, "mean_length": math.nan, "success_rate": math.nan}
    return {
        "episodes": len(episodes),
        "mean_return": float(np.mean([float(ep["return"]) for ep in episodes])),
        "mean_length": float(np.mean([float(ep["length"]) for ep in episodes])),
        "success_rate": float(np.mean([bool(ep.get("success", False)) for ep in episodes])),
    }


def _explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    var = float(np.var(target))
    return math.nan if var == 0.0 else 1.0 - float(np.var(target - pred)) / var


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x
