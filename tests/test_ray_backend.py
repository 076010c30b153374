"""MAPPO on the Ray backend: learning, equivalence with the local backend, worker replacement, checkpoints.

Needs the optional extra (pip install '.[ray]'); one local Ray instance (2 CPUs) serves the whole module.
"""

from __future__ import annotations

import functools
import os
import signal
import sys
import threading
import time

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray", reason="Ray is an optional extra (pip install '.[ray]'); Ray backend not tested")

from rl_agents.mappo import MAPPOConfig, MAPPOTrainer, PointNavVecEnv, load_actor  # noqa: E402
from rl_agents.mappo.bench import SlowPointNavVecEnv  # noqa: E402
from rl_agents.mappo.ray_backend import LocalRolloutPool, RayRolloutPool, worker_seed  # noqa: E402

torch.set_num_threads(1)


class HangingPointNavVecEnv(PointNavVecEnv):
    """PointNavVecEnv that sleeps for an hour at its ``hang_at_step``-th step after a reset with ``hang_seed``: a
    rollout worker hung in env code (a deadlocked simulator, a blocking read), for real."""

    def __init__(self, num_envs: int, num_agents: int, hang_seed: int, hang_at_step: int) -> None:
        super().__init__(num_envs, num_agents)
        self.hang_seed, self.hang_at_step = hang_seed, hang_at_step
        self.reset_seed: int | None = None
        self.steps = 0

    def reset(self, seed: int | None = None) -> tuple:
        self.reset_seed = seed
        return super().reset(seed)

    def step(self, actions: np.ndarray) -> tuple:
        self.steps += 1
        if self.reset_seed == self.hang_seed and self.steps == self.hang_at_step:
            time.sleep(3600.0)
        return super().step(actions)


ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module


@pytest.fixture(scope="module", autouse=True)
def ray_instance():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _params(trainer: MAPPOTrainer) -> list[torch.Tensor]:
    return [p.detach().clone() for p in (*trainer.actor.parameters(), *trainer.critic.parameters())]


def _identical(a: MAPPOTrainer, b: MAPPOTrainer) -> bool:
    return all(torch.equal(x, y) for x, y in zip(_params(a), _params(b), strict=True))


def test_ray_backend_learns_like_the_local_backend() -> None:
    """2 workers x 8 envs x 2 agents, 20 iterations (81,920 agent steps), against SubprocVecMAEnv(2).

    Measured here: first-iteration return -0.05 (ray) / -0.13 (local); last-3 return 5.55 / 5.80, success
    0.91 / 0.97 (seeds 1-2: 5.85 / 5.89 and 5.57 / 5.83). The Ray run is deterministic (bit-identical to
    LocalRolloutPool); the two backends differ only in the action-noise stream.
    """
    cfg = MAPPOConfig(seed=0, total_steps=81_920)
    factory = functools.partial(PointNavVecEnv, 8, 2)
    ends = {}
    for backend in ("ray", "local"):
        trainer = MAPPOTrainer(factory, cfg, backend=backend, num_workers=2)
        try:
            metrics = trainer.train(cfg.total_steps)
        finally:
            trainer.close()
        assert len(metrics) == 20 and metrics[-1]["agent_steps"] == 81_920
        first = metrics[0]
        ret_end = float(np.mean([m["mean_return"] for m in metrics[-3:]]))
        success_end = float(np.mean([m["success_rate"] for m in metrics[-3:]]))
        assert first["mean_return"] < 1.0 and first["success_rate"] < 0.1, (backend, first)
        assert ret_end > first["mean_return"] + 4.0, (backend, first["mean_return"], ret_end)
        assert success_end > 0.7, (backend, success_end)
        ends[backend] = ret_end
    assert abs(ends["ray"] - ends["local"]) < 1.0, ends  # same seed and worker count: same result within noise


def test_same_seed_and_workers_is_bit_identical_to_the_in_process_reference() -> None:
    cfg = MAPPOConfig(seed=5, rollout_steps=16)
    factory = functools.partial(PointNavVecEnv, 4, 2)
    steps = 3 * 16 * 4 * 2
    local = MAPPOTrainer(factory, cfg)  # the default local backend, one env copy
    ray1 = MAPPOTrainer(factory, cfg, backend="ray", num_workers=1)
    local.train(steps), ray1.train(steps)
    assert _identical(local, ray1)
    assert [m["mean_return"] for m in local.metrics] == [m["mean_return"] for m in ray1.metrics]
    ray1.close()
    reference = MAPPOTrainer(LocalRolloutPool(factory, 2, config=cfg), cfg)  # K > 1: the in-process sharding
    ray2 = MAPPOTrainer(RayRolloutPool(factory, 2, config=cfg), cfg)
    reference.train(2 * steps), ray2.train(2 * steps)
    assert _identical(reference, ray2) and ray2.metrics[-1]["workers"] == 2
    ray2.close()


def test_killed_worker_is_replaced_and_its_batch_dropped() -> None:
    """SIGKILL a worker process between iterations, then ray.kill the other one in the middle of a collect."""
    cfg = MAPPOConfig(seed=0, rollout_steps=16)
    pool = RayRolloutPool(functools.partial(SlowPointNavVecEnv, 4, 2, 0, 2000.0), 2, config=cfg)  # ~0.25 s collects
    trainer = MAPPOTrainer(pool, cfg)
    per_iter = 16 * 8 * 2
    pids = pool.worker_pids()
    assert len(set(pids)) == 2 and os.getpid() not in pids

    def chaos(m: dict) -> None:
        if m["iteration"] == 2:
            os.kill(pids[0], signal.SIGKILL)  # dead before the next collect
        if m["iteration"] == 4:
            threading.Timer(0.1, ray.kill, args=(pool.actors[1],)).start()  # lands during iteration 5's collect

    metrics = trainer.train(7 * per_iter, callback=chaos)
    steps = [m["agent_steps"] for m in metrics]
    deltas = np.diff([0, *steps])
    assert list(deltas[:2]) == [per_iter] * 2 and deltas[2] == per_iter // 2 and deltas[4] == per_iter // 2
    assert all(d == per_iter for i, d in enumerate(deltas) if i not in (2, 4)), deltas
    assert trainer.agent_steps >= 7 * per_iter and all(np.isfinite(m["policy_loss"]) for m in metrics)
    assert pool.restarts == 2 and pool.dropped_batches == 2 and pool.generations == [1, 1]
    assert [(e["worker"], e["generation"], e["new_generation"]) for e in pool.events] == [(0, 0, 1), (1, 0, 1)]
    assert metrics[-1]["worker_restarts"] == 2 and metrics[-1]["dropped_batches"] == 2
    new_pids = pool.worker_pids()
    assert not set(new_pids) & set(pids)
    assert worker_seed(0, 1, 1) == 1_000_001
    trainer.close()
    assert pool.closed


def test_hung_worker_is_replaced_after_the_worker_timeout_and_its_batch_dropped() -> None:
    """Worker 0 (seed 0) hangs in its env's 33rd step, in iteration 3's collect; worker_timeout_s comes from the
    config, where `swarm train --option worker_timeout_s=2` puts it."""
    from rl_agents.training import parse_options, split_options

    task_opts, cfg_opts = split_options("swap", parse_options(["worker_timeout_s=2"]))
    assert task_opts == {} and cfg_opts == {"worker_timeout_s": 2}
    cfg = MAPPOConfig.from_dict({**MAPPOConfig(seed=0, rollout_steps=16).to_dict(), **cfg_opts})
    assert cfg.worker_timeout_s == 2.0 and MAPPOConfig().worker_timeout_s == 60.0
    _, forever = split_options("swap", parse_options(["worker_timeout_s=none"]))   # typed: "none" is None here
    assert forever == {"worker_timeout_s": None} and MAPPOConfig(**forever).worker_timeout_s is None
    with pytest.raises(ValueError, match="worker_timeout_s must be a number of seconds > 0"):
        MAPPOConfig(worker_timeout_s=0)
    pool = RayRolloutPool(functools.partial(HangingPointNavVecEnv, 4, 2, worker_seed(0, 0), 2 * 16 + 1), 2,
                          config=cfg)
    assert pool.worker_timeout_s == 2.0
    trainer = MAPPOTrainer(pool, cfg)
    per_iter = 16 * 8 * 2
    hung_pid = pool.worker_pids()[0]
    t0 = time.monotonic()
    metrics = trainer.train(5 * per_iter)
    wall_s = time.monotonic() - t0
    deltas = np.diff([0, *(m["agent_steps"] for m in metrics)])
    assert list(deltas) == [per_iter, per_iter, per_iter // 2, per_iter, per_iter, per_iter], deltas
    assert wall_s < 120.0                             # one timeout and a replacement's start-up, not the hour
    assert pool.restarts == 1 and pool.dropped_batches == 1 and pool.generations == [1, 0]
    assert [(e["worker"], e["generation"], e["error"], e["new_generation"]) for e in pool.events] == \
        [(0, 0, "GetTimeoutError", 1)]
    assert metrics[-1]["worker_restarts"] == 1 and metrics[-1]["dropped_batches"] == 1
    assert hung_pid not in pool.worker_pids()
    deadline = time.monotonic() + 10.0                # the hung process itself is gone, not just forgotten
    while os.path.exists(f"/proc/{hung_pid}") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not os.path.exists(f"/proc/{hung_pid}")
    trainer.close()


def test_checkpoints_are_the_same_on_both_backends(tmp_path) -> None:
    cfg = MAPPOConfig(seed=2, rollout_steps=16, layer_norm=True)
    factory = functools.partial(PointNavVecEnv, 4, 2)
    per_iter = 16 * 8 * 2
    ray_trainer = MAPPOTrainer(factory, cfg, backend="ray", num_workers=2)
    ray_trainer.train(2 * per_iter)
    path = tmp_path / "ray.pt"
    ray_trainer.save(path, extra={"backend": "ray"})
    ray_trainer.close()
    local_path = tmp_path / "local.pt"
    local = MAPPOTrainer(LocalRolloutPool(factory, 2, config=cfg), cfg)
    local.train(2 * per_iter)
    local.save(local_path)
    ck_ray, ck_local = torch.load(path, weights_only=True), torch.load(local_path, weights_only=True)
    assert ck_ray.keys() == ck_local.keys() and ck_ray["format"] == ck_local["format"]
    for key in ("actor", "critic"):  # same seed and worker count: the same weights
        assert all(torch.equal(ck_ray[key][k], ck_local[key][k]) for k in ck_ray[key])

    # a Ray checkpoint resumes on the default local backend (one in-process env) ...
    plain = MAPPOTrainer(PointNavVecEnv(8, 2, seed=9), MAPPOConfig.from_dict(cfg.to_dict()))
    assert plain.load(path) == {"backend": "ray"} and plain.agent_steps == 2 * per_iter
    obs = torch.randn(5, 2, 6)
    torch.testing.assert_close(plain.actor.act(obs, True)[0], load_actor(path).act(obs, True)[0])
    plain.train(3 * per_iter)
    assert plain.iteration == 3
    # ... and resumes the same on Ray as on its in-process reference
    resumed_ray = MAPPOTrainer(factory, cfg, backend="ray", num_workers=2)
    resumed_ref = MAPPOTrainer(LocalRolloutPool(factory, 2, config=cfg), cfg)
    for t in (resumed_ray, resumed_ref):
        t.load(path)
        t.train(3 * per_iter)
        assert t.iteration == 3 and len(t.metrics) == 3
    assert _identical(resumed_ray, resumed_ref)
    resumed_ray.close()
