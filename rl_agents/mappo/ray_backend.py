"""MAPPO rollouts on Ray: rollout workers as Ray actors, the MAPPOTrainer as the learner.

Each worker (`ShardWorker`) builds its own env with ``env_factory()`` and holds an actor network; per iteration
the learner ``ray.put``s the actor weights once, every worker loads them and plays ``steps`` steps, and the
learner pulls the RolloutBatches and concatenates them along the env axis (worker order). `RayRolloutPool` has
the collect interface of the local `RolloutWorker`, so the trainer code is the same for both backends::

    pool = RayRolloutPool(functools.partial(PointNavVecEnv, 8, 2), num_workers=2, seed=0, config=cfg)
    trainer = MAPPOTrainer(pool, cfg)          # or MAPPOTrainer(factory, cfg, backend="ray", num_workers=2)

Seeds: worker k resets its env and seeds its action noise with ``seed + k`` (the env seeds of
``SubprocVecMAEnv``); a replacement of worker k in generation g uses ``seed + k + GENERATION_STRIDE * g``.
A worker that dies (process killed, segfault, node lost) or hangs (no batch within ``worker_timeout_s``,
`MAPPOConfig.worker_timeout_s`, 60 s by default; ``swarm train --option worker_timeout_s=N``) is killed,
replaced and its batch of that iteration dropped: the trainer updates on the other workers' envs and the
replacement joins from the next iteration (its start-up, up to ``startup_timeout_s``, does not count against
its first timeout). An exception raised by the env code is a bug and propagates.

Reproducibility (same seed, same worker count): ``RayRolloutPool(f, K)`` gives bit-identical batches, and so
identical training, to the in-process ``LocalRolloutPool(f, K)`` on the same machine; with K = 1 also to the
default local trainer on ``f()``. For K > 1 the default local backend (one RolloutWorker over
``SubprocVecMAEnv(f, K)``) resets the same env seeds but draws the action noise from one generator, so runs agree
in distribution, not bit for bit. Workers on other machines may differ in the last float bits (other CPU kernels).
A dropped batch changes the run from that iteration on.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from .buffer import RolloutBatch
from .config import MAPPOConfig
from .networks import Actor
from .ray_support import require_ray
from .rollout import RolloutWorker
from .vec_env import VecMAEnv

__all__ = [
    "GENERATION_STRIDE", "LocalRolloutPool", "RayRolloutPool", "ShardWorker", "batch_nbytes", "merge_batches",
    "state_dict_nbytes", "worker_seed",
]

log = logging.getLogger(__name__)
EnvFactory = Callable[[], VecMAEnv]
GENERATION_STRIDE = 1_000_000
_DIMS = ("num_envs", "num_agents", "obs_dim", "state_dim", "act_dim")
_ARRAYS = ("obs", "states", "actions", "log_probs", "rewards", "dones", "truncated", "alive", "next_states")


def _death_errors(ray: Any) -> tuple[type[BaseException], ...]:
    """Errors that mean the worker process (or its node) is gone, as opposed to a bug in the env code."""
    e = ray.exceptions
    return (e.RayActorError, e.WorkerCrashedError, e.NodeDiedError)  # RayActorError: ActorDied/Unavailable


def worker_seed(seed: int, worker: int, generation: int = 0) -> int:
    """Env-reset and action-noise seed of worker ``worker`` in its ``generation`` (0: first start)."""
    return int(seed) + int(worker) + GENERATION_STRIDE * int(generation)


class ShardWorker:
    """One rollout worker: ``env_factory()`` and an actor copy driven by a RolloutWorker.

    Runs in-process (`LocalRolloutPool`) or as a Ray actor (`RayRolloutPool`); only numpy and plain Python leave it.
    """

    def __init__(self, env_factory: EnvFactory, seed: int, config: MAPPOConfig | None = None) -> None:
        cfg = config if config is not None else MAPPOConfig()
        torch.set_num_threads(cfg.torch_threads)
        env = env_factory()
        actor = Actor(env.obs_dim, env.act_dim, cfg.hidden_sizes, cfg.layer_norm, cfg.log_std_init)
        self.worker = RolloutWorker(env, actor, seed=seed)

    def dims(self) -> dict[str, int]:
        return {k: int(getattr(self.worker.env, k)) for k in _DIMS}

    def collect(self, actor_state_dict: Mapping[str, Any] | None, steps: int) -> RolloutBatch:
        return self.worker.collect(actor_state_dict, steps)

    def pid(self) -> int:
        return os.getpid()

    def close(self) -> None:
        self.worker.close()


def merge_batches(batches: Sequence[RolloutBatch]) -> RolloutBatch:
    """Concatenate worker batches along the env axis (always copies, so the result is writable)."""
    if not batches:
        raise ValueError("no batches to merge")
    arrays = {k: np.concatenate([getattr(b, k) for b in batches], axis=1) for k in _ARRAYS}
    return RolloutBatch(**arrays, episodes=[ep for b in batches for ep in b.episodes])


def state_dict_nbytes(state_dict: Mapping[str, Any]) -> int:
    """Bytes of tensor data in a state dict (what a weight push carries, before pickling overhead)."""
    return int(sum(v.numel() * v.element_size() for v in state_dict.values() if isinstance(v, torch.Tensor)))


def batch_nbytes(steps: int, num_envs: int, num_agents: int, obs_dim: int, state_dim: int, act_dim: int) -> int:
    """Bytes of array data in one RolloutBatch: f32 obs, actions, log-probs, rewards, 2 x state; bool flags."""
    per_agent = 4 * (obs_dim + act_dim + 2) + 1  # obs, actions, log_prob, reward (f32); alive (bool)
    per_env = num_agents * per_agent + 4 * 2 * state_dim + 2  # states, next_states (f32); done, truncated (bool)
    return int(steps * num_envs * per_env)


def _dims_of(dims: Sequence[dict[str, int]]) -> dict[str, int]:
    first = dims[0]
    for d in dims[1:]:
        for k in _DIMS[1:]:
            if d[k] != first[k]:
                raise ValueError(f"rollout workers' envs disagree on {k}: {d[k]} != {first[k]}")
    return {**first, "num_envs": int(sum(d["num_envs"] for d in dims))}


class _PoolBase:
    """Shared dims and stats of the pools."""

    num_envs: int
    num_agents: int
    obs_dim: int
    state_dim: int
    act_dim: int
    env = None  # the envs live in the workers

    def _set_dims(self, dims: Sequence[dict[str, int]]) -> None:
        self.env_counts = [int(d["num_envs"]) for d in dims]
        for k, v in _dims_of(dims).items():
            setattr(self, k, v)

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError


class LocalRolloutPool(_PoolBase):
    """``num_workers`` ShardWorkers in this process, collected one after the other.

    The in-process reference of `RayRolloutPool`: same seeds, same batches (bit for bit on one machine).
    """

    def __init__(
        self, env_factory: EnvFactory, num_workers: int = 2, seed: int | None = None, config: MAPPOConfig | None = None
    ) -> None:
        if num_workers < 1:
            raise ValueError("num_workers must be >= 1")
        seed = (config.seed if config is not None else 0) if seed is None else seed
        self.num_workers, self.seed = int(num_workers), int(seed)
        self.workers = [ShardWorker(env_factory, worker_seed(seed, k), config) for k in range(num_workers)]
        self._set_dims([w.dims() for w in self.workers])

    def collect(self, actor_state_dict: Mapping[str, Any] | None, steps: int) -> RolloutBatch:
        return merge_batches([w.collect(actor_state_dict, steps) for w in self.workers])

    def stats(self) -> dict[str, int]:
        return {"workers": self.num_workers, "worker_restarts": 0, "dropped_batches": 0}

    def close(self) -> None:
        for w in self.workers:
            w.close()


class RayRolloutPool(_PoolBase):
    """``num_workers`` ShardWorker Ray actors; ``collect(actor_state_dict, steps)`` like RolloutWorker.

    ``address``: the cluster to join when Ray is not initialised yet (None: ``$RAY_ADDRESS``, else a new local
    instance; the pool then owns it and shuts it down on close). ``config`` gives the actor architecture and
    torch threads (use the trainer's). Each actor reserves ``num_cpus_per_worker`` CPUs. A worker whose batch
    takes longer than ``worker_timeout_s`` (default: ``config.worker_timeout_s``; None there waits for ever) is
    killed and replaced; a slot failing ``max_consecutive_failures`` times in a row raises. ``events`` logs the
    replacements.
    """

    def __init__(
        self,
        env_factory: EnvFactory,
        num_workers: int = 2,
        address: str | None = None,
        seed: int | None = None,
        config: MAPPOConfig | None = None,
        *,
        num_cpus_per_worker: float = 1.0,
        worker_timeout_s: float | None = None,
        max_consecutive_failures: int = 3,
        startup_timeout_s: float = 300.0,
        runtime_env: dict[str, Any] | None = None,
    ) -> None:
        ray = self._ray = require_ray()
        if num_workers < 1:
            raise ValueError("num_workers must be >= 1")
        self.env_factory = env_factory
        self.config = config if config is not None else MAPPOConfig()
        self.seed = int(self.config.seed if seed is None else seed)
        self.num_workers = int(num_workers)
        self.worker_timeout_s = self.config.worker_timeout_s if worker_timeout_s is None else float(worker_timeout_s)
        self.startup_timeout_s = float(startup_timeout_s)
        self.max_consecutive_failures = int(max_consecutive_failures)
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            ray.init(address=address, runtime_env=runtime_env, include_dashboard=False)
        self._remote = ray.remote(num_cpus=num_cpus_per_worker, max_restarts=0)(ShardWorker)
        self.generations = [0] * self.num_workers
        self._starting = [False] * self.num_workers  # a replacement that has not delivered a batch yet
        self._failures = [0] * self.num_workers
        self.restarts = 0
        self.dropped_batches = 0
        self.last_dropped: list[int] = []
        self.events: list[dict[str, Any]] = []
        self._weights: Any = None  # ObjectRef of the last pushed weights (replacements get them too)
        self.closed = False
        self.actors = [self._spawn(k) for k in range(self.num_workers)]
        try:
            dims = ray.get([a.dims.remote() for a in self.actors], timeout=startup_timeout_s)
        except ray.exceptions.GetTimeoutError:
            cpus = ray.cluster_resources().get("CPU", 0)
            self.close()
            raise RuntimeError(
                f"{self.num_workers} Ray rollout workers did not start within {startup_timeout_s:.0f} s; the cluster "
                f"has {cpus:g} CPUs for {self.num_workers} x {num_cpus_per_worker:g}"
            ) from None
        except ray.exceptions.RayError as exc:
            self.close()
            raise RuntimeError(f"a Ray rollout worker failed to build its env: {exc}") from exc
        self._set_dims(dims)

    # ----------------------------------------------------------------- collect
    def collect(self, actor_state_dict: Mapping[str, Any] | None, steps: int) -> RolloutBatch:
        """Push the weights (one ray.put; None: the last pushed ones, or each worker's initial random ones before
        any push), play ``steps`` in every worker, merge.

        Batches of workers that died meanwhile are dropped (the worker is replaced); if every batch of a round
        is lost, the round is repeated with the replacements.
        """
        ray = self._ray
        if self.closed:
            raise RuntimeError("RayRolloutPool is closed")
        if actor_state_dict is not None:
            self._weights = ray.put({k: v.detach().cpu() for k, v in actor_state_dict.items()})
        while True:
            start = time.monotonic()
            refs = [a.collect.remote(self._weights, steps) for a in self.actors]
            batches: list[RolloutBatch] = []
            self.last_dropped = []
            for k, ref in enumerate(refs):
                timeout = self._remaining_s(k, start)
                try:
                    batches.append(ray.get(ref, timeout=timeout))
                    self._failures[k] = 0
                    self._starting[k] = False
                except ray.exceptions.GetTimeoutError as exc:
                    self._drop(k, exc, replace=True)
                except _death_errors(ray) as exc:
                    self._drop(k, exc, replace=True)
                except ray.exceptions.ObjectLostError as exc:  # result lost in transit; the actor may live
                    self._drop(k, exc, replace=False)
            if batches:
                return merge_batches(batches)

    def _remaining_s(self, k: int, start: float) -> float | None:
        """Seconds left for worker k's batch of the round started at ``start`` (None: no limit)."""
        if self.worker_timeout_s is None:
            return None
        allowance = self.worker_timeout_s + (self.startup_timeout_s if self._starting[k] else 0.0)
        return max(start + allowance - time.monotonic(), 0.0)

    def _drop(self, k: int, exc: BaseException, replace: bool) -> None:
        self.dropped_batches += 1
        self.last_dropped.append(k)
        self._failures[k] += 1
        event = {"worker": k, "generation": self.generations[k], "error": type(exc).__name__, "replaced": replace}
        timed_out = isinstance(exc, self._ray.exceptions.GetTimeoutError)
        reason = (f"no batch within worker_timeout_s = {self.worker_timeout_s:g} s (hung, or its rollouts are slower "
                  "than that: then raise worker_timeout_s)") if timed_out else f"{type(exc).__name__}: {exc}"
        if self._failures[k] > self.max_consecutive_failures:
            raise RuntimeError(
                f"Ray rollout worker {k} failed {self._failures[k]} times in a row; last: {reason}"
            ) from exc
        if replace:
            self._kill(self.actors[k])
            self.generations[k] += 1
            self.restarts += 1
            self.actors[k] = self._spawn(k)
            self._starting[k] = True
            event["new_generation"] = self.generations[k]
        self.events.append(event)
        log.warning(
            "Ray rollout worker %d (generation %d) lost: %s; its batch is dropped%s", k, event["generation"],
            reason if timed_out else type(exc).__name__,
            f", replaced by generation {self.generations[k]}" if replace else "",
        )

    def _spawn(self, k: int) -> Any:
        seed = worker_seed(self.seed, k, self.generations[k])
        return self._remote.remote(self.env_factory, seed, self.config)

    def _kill(self, actor: Any) -> None:
        try:
            self._ray.kill(actor, no_restart=True)
        except Exception:  # already gone
            pass

    # ----------------------------------------------------------------- introspection
    def worker_pids(self) -> list[int]:
        """OS process ids of the current workers (all on this machine for a local Ray instance)."""
        return [int(p) for p in self._ray.get([a.pid.remote() for a in self.actors])]

    def stats(self) -> dict[str, int]:
        """Counters merged into the trainer's metrics: workers, replacements so far, batches dropped so far."""
        return {"workers": self.num_workers, "worker_restarts": self.restarts, "dropped_batches": self.dropped_batches}

    def close(self) -> None:
        """Stop the worker actors (and the Ray instance the pool started); idempotent."""
        if self.closed:
            return
        self.closed = True
        ray = self._ray
        try:
            ray.get([a.close.remote() for a in self.actors], timeout=10.0)
        except Exception:
            pass
        for a in self.actors:
            self._kill(a)
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()

    def __del__(self) -> None:
        try:
            if not self.closed and self._ray.is_initialized():
                for a in self.actors:
                    self._kill(a)
        except Exception:
            pass
