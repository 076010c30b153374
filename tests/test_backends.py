"""Rollout backend selection (--backend/--address/--workers -> RolloutBackend -> make_collector) and the collector
hook of MAPPOTrainer; no Ray needed."""

from __future__ import annotations

import argparse
import functools
import sys

import pytest
import torch

from rl_agents.mappo import MAPPOConfig, MAPPOTrainer, PointNavVecEnv, SubprocVecMAEnv
from rl_agents.mappo.backends import RayUnavailableError, RolloutBackend, add_backend_arguments, make_collector
from rl_agents.mappo.ray_backend import LocalRolloutPool, batch_nbytes, state_dict_nbytes, worker_seed

FACTORY = functools.partial(PointNavVecEnv, 2, 2)


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_backend_arguments(parser)
    return parser.parse_args(argv)


def _backend(*argv: str) -> RolloutBackend:
    return RolloutBackend.from_args(_parse(*argv))


def test_backend_arguments_and_local_collectors() -> None:
    args = _parse()
    assert (args.backend, args.address, args.workers) == ("local", None, 1)
    args = _parse("--backend", "ray", "--address", "10.0.0.1:6379", "--workers", "3")
    assert (args.backend, args.address, args.workers) == ("ray", "10.0.0.1:6379", 3)
    with pytest.raises(SystemExit):
        _parse("--backend", "mpi")
    cfg = MAPPOConfig(rollout_steps=4)
    env = make_collector(_backend(), FACTORY, cfg)
    assert isinstance(env, PointNavVecEnv)
    assert make_collector(RolloutBackend(), env, cfg) is env          # one local worker: an env is used as it is
    with pytest.raises(ValueError, match="--address only applies"):
        _backend("--address", "auto")
    with pytest.raises(ValueError, match="--workers"):
        _backend("--workers", "0")
    with pytest.raises(ValueError, match="backend must be one of local, ray"):
        RolloutBackend("mpi")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="needs a picklable env factory"):
        make_collector(RolloutBackend(workers=2), env, cfg)
    sub = make_collector(_backend("--workers", "2"), FACTORY, cfg)
    assert isinstance(sub, SubprocVecMAEnv) and sub.num_envs == 4
    trainer = MAPPOTrainer(sub, cfg)
    assert trainer.train(1)[-1]["agent_steps"] == 4 * 4 * 2
    trainer.close()
    assert sub.closed


def test_ray_backend_without_ray_says_how_to_install(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if it were not installed
    with pytest.raises(RayUnavailableError, match=r"pip install '\.\[ray\]'"):
        make_collector(_backend("--backend", "ray"), FACTORY, MAPPOConfig())
    with pytest.raises(RayUnavailableError, match="install the extra"):
        MAPPOTrainer(FACTORY, MAPPOConfig(), backend="ray")
    with pytest.raises(ValueError, match="backend must be"):
        MAPPOTrainer(FACTORY, MAPPOConfig(), backend="mpi")


def test_trainer_takes_an_injected_collector() -> None:
    cfg = MAPPOConfig(rollout_steps=8, seed=4)
    pool = LocalRolloutPool(FACTORY, 2, config=cfg)
    assert (pool.num_envs, pool.num_agents, pool.obs_dim) == (4, 2, 6) and pool.env_counts == [2, 2]
    for trainer in (MAPPOTrainer(pool, cfg), MAPPOTrainer(collector=pool, config=cfg)):
        assert trainer.env is None and trainer.worker is pool
        m = trainer.train(2 * 8 * 4 * 2)[-1]
        assert m["agent_steps"] == 128 and m["workers"] == 2 and m["worker_restarts"] == 0
    with pytest.raises(ValueError, match="either env or collector"):
        MAPPOTrainer(FACTORY(), cfg, collector=pool)
    assert [w.worker.seed for w in pool.workers] == [worker_seed(4, 0), worker_seed(4, 1)] == [4, 5]
    sd = MAPPOTrainer(PointNavVecEnv(1, 2), MAPPOConfig()).actor.state_dict()
    assert state_dict_nbytes(sd) == 4 * (6 * 64 + 64 + 64 * 64 + 64 + 64 * 2 + 2 + 2) == 18_960
    batch = pool.collect(None, 8)
    arrays = (batch.obs, batch.states, batch.actions, batch.log_probs, batch.rewards, batch.dones, batch.truncated,
              batch.alive, batch.next_states)
    assert sum(a.nbytes for a in arrays) == batch_nbytes(8, 4, 2, 6, 15, 2)
    assert all(a.flags.writeable for a in arrays) and torch.from_numpy(batch.obs).shape == (8, 4, 2, 6)
