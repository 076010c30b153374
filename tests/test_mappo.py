"""MAPPO core: GAE, value normalisation, death masking, checkpoints, learning, subprocess envs."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from rl_agents.mappo import (
    Actor,
    MAPPOConfig,
    MAPPOTrainer,
    PointNavVecEnv,
    RolloutWorker,
    SubprocVecMAEnv,
    ValueNorm,
    VecMAEnv,
    actor_loss,
    compute_gae,
    load_actor,
)

torch.set_num_threads(1)


# --------------------------------------------------------------------------- GAE
def test_gae_hand_computed_done_and_truncation_bootstrap() -> None:
    gamma, lam = 0.9, 0.8
    rewards = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])  # [T=3, E=2]
    values = np.array([[0.5, 0.5], [0.4, 0.4], [0.3, 0.3]])
    # env 0 terminates at t=1 (its next value must be ignored); env 1 is truncated at t=1 and bootstraps
    # from V(final_state) = 2.0; both are cut at t=2 mid-episode and bootstrap V(s_3) = 0.9.
    next_values = np.array([[0.4, 0.4], [123.0, 2.0], [0.9, 0.9]])
    dones = np.array([[False, False], [True, True], [False, False]])
    truncated = np.array([[False, False], [False, True], [False, False]])
    adv, ret = compute_gae(rewards, values, next_values, dones, truncated, gamma, lam)
    # t=2: 3 + .9*.9 - .3 = 3.51 (both envs)
    # env 0: t=1: 2 - .4 = 1.6 ; t=0: 1 + .9*.4 - .5 + .72*1.6 = 2.012
    # env 1: t=1: 2 + .9*2 - .4 = 3.4 ; t=0: .86 + .72*3.4 = 3.308
    expected = np.array([[2.012, 3.308], [1.6, 3.4], [3.51, 3.51]])
    np.testing.assert_allclose(adv, expected, rtol=1e-6)
    np.testing.assert_allclose(ret, expected + values, rtol=1e-6)
    # per-agent arrays broadcast the [T, E] done flags over the agent axis
    adv3, _ = compute_gae(
        np.repeat(rewards[..., None], 3, -1), np.repeat(values[..., None], 3, -1),
        np.repeat(next_values[..., None], 3, -1), dones, truncated, gamma, lam,
    )
    np.testing.assert_allclose(adv3, np.repeat(expected[..., None], 3, -1), rtol=1e-6)


def test_rollout_next_states_hold_final_state_on_episode_end() -> None:
    env = PointNavVecEnv(num_envs=3, num_agents=2, seed=1, episode_length=5)
    worker = RolloutWorker(env, Actor(env.obs_dim, env.act_dim), seed=1)
    b = worker.collect(None, 12)
    assert b.obs.shape == (12, 3, 2, env.obs_dim) and b.states.shape == (12, 3, env.state_dim)
    cont = ~b.dones[:-1]
    np.testing.assert_array_equal(b.next_states[:-1][cont], b.states[1:][cont])
    assert b.truncated[4].all() and b.dones[4].all()  # every env truncated after 5 steps
    np.testing.assert_allclose(b.next_states[4][:, -1], 1.0)  # final state: t / episode_length == 1
    np.testing.assert_allclose(b.states[5][:, -1], 0.0)  # first state of the new episode
    assert len(b.episodes) == 6 and all(ep["length"] == 5 for ep in b.episodes)


# --------------------------------------------------------------------------- value normalisation
def test_value_norm_round_trip_and_statistics() -> None:
    vn = ValueNorm()
    x = torch.from_numpy(np.random.default_rng(0).normal(50.0, 10.0, size=(256, 3))).float()
    vn.update(x)
    z = vn.normalize(x)
    assert abs(float(z.mean())) < 1e-3 and abs(float(z.std(unbiased=False)) - 1.0) < 1e-3
    torch.testing.assert_close(vn.denormalize(z), x, rtol=1e-5, atol=1e-4)
    vn.update(x + 10.0)
    assert 54.0 < vn.mean < 56.0
    restored = ValueNorm()
    restored.load_state_dict(vn.state_dict())
    torch.testing.assert_close(restored.normalize(x), vn.normalize(x))


# --------------------------------------------------------------------------- death masking
def test_death_mask_excludes_dead_agents_from_actor_loss() -> None:
    torch.manual_seed(0)
    actor = Actor(6, 2)
    obs, act = torch.randn(32, 3, 6), torch.randn(32, 3, 2)
    old_logp, adv = torch.randn(32, 3), torch.randn(32, 3)
    dead = torch.zeros(32, 3, dtype=torch.bool)
    loss, _ = actor_loss(actor, obs, act, old_logp, adv, dead, clip=0.2, ent_coef=0.01)
    loss.backward()
    assert float(loss.detach()) == 0.0
    assert all(p.grad is not None and float(p.grad.abs().max()) == 0.0 for p in actor.parameters())
    # with agent 2 dead, whatever its data is does not change the loss
    alive = torch.ones(32, 3, dtype=torch.bool)
    alive[:, 2] = False
    base, _ = actor_loss(actor, obs, act, old_logp, adv, alive, 0.2, 0.01)
    obs2, adv2 = obs.clone(), adv.clone()
    obs2[:, 2] += 5.0
    adv2[:, 2] *= -100.0
    other, _ = actor_loss(actor, obs2, act, old_logp, adv2, alive, 0.2, 0.01)
    assert float(base.detach()) == pytest.approx(float(other.detach()), abs=1e-7)


def test_all_dead_batch_leaves_actor_unchanged_but_trains_critic() -> None:
    trainer = MAPPOTrainer(PointNavVecEnv(4, 2, seed=0), MAPPOConfig(rollout_steps=16, seed=0))
    batch = trainer.worker.collect(trainer.actor.state_dict(), 16)
    batch.alive[:] = False
    actor_before = [p.detach().clone() for p in trainer.actor.parameters()]
    critic_before = [p.detach().clone() for p in trainer.critic.parameters()]
    trainer.update(batch)
    assert all(torch.equal(a, p) for a, p in zip(actor_before, trainer.actor.parameters(), strict=True))
    assert any(not torch.equal(c, p) for c, p in zip(critic_before, trainer.critic.parameters(), strict=True))


def test_critic_warmup_iterations_train_only_the_critic() -> None:
    trainer = MAPPOTrainer(PointNavVecEnv(4, 2, seed=0), MAPPOConfig(rollout_steps=16, seed=0,
                                                                     critic_warmup_iterations=2))
    actor_before = [p.detach().clone() for p in trainer.actor.parameters()]
    critic_before = [p.detach().clone() for p in trainer.critic.parameters()]
    trainer.train(2 * 16 * 4 * 2)                        # two iterations: the warm-up
    assert trainer.iteration == 2
    assert all(torch.equal(a, p) for a, p in zip(actor_before, trainer.actor.parameters(), strict=True))
    assert any(not torch.equal(c, p) for c, p in zip(critic_before, trainer.critic.parameters(), strict=True))
    trainer.train(3 * 16 * 4 * 2)                        # the third one moves the actor
    assert any(not torch.equal(a, p) for a, p in zip(actor_before, trainer.actor.parameters(), strict=True))
    with pytest.raises(ValueError, match="imitation"):
        MAPPOConfig(imitation_rounds=0)


def test_trainer_takes_a_factory_and_callback_can_stop() -> None:
    cfg = MAPPOConfig(rollout_steps=8, value_norm=False, adv_norm=False, ent_schedule="constant")
    trainer = MAPPOTrainer(lambda: PointNavVecEnv(2, 3, seed=0), cfg)
    assert trainer.env.num_envs == 2 and trainer.critic(torch.zeros(1, trainer.state_dim)).shape == (1, 3)
    seen: list[int] = []
    metrics = trainer.train(10**6, callback=lambda m: seen.append(m["iteration"]) or m["iteration"] >= 3)
    assert seen == [1, 2, 3] and len(metrics) == 3 and trainer.agent_steps == 3 * 8 * 2 * 3
    assert metrics[-1]["ent_coef"] == cfg.ent_coef_start


# --------------------------------------------------------------------------- config and checkpoints
def test_config_round_trip_and_validation() -> None:
    cfg = MAPPOConfig(hidden_sizes=(32, 16), lr_schedule="constant", extra={"task": "hover"})
    assert MAPPOConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError):
        MAPPOConfig(ent_schedule="cosine")
    with pytest.raises(ValueError):
        MAPPOConfig.from_dict({"no_such_key": 1})


def test_save_load_round_trip_gives_identical_actions(tmp_path) -> None:
    cfg = MAPPOConfig(rollout_steps=32, seed=3, layer_norm=True)
    trainer = MAPPOTrainer(PointNavVecEnv(4, 2, seed=3), cfg)
    trainer.train(2 * 32 * 4 * 2)
    path = tmp_path / "ckpt" / "mappo.pt"
    trainer.save(path, extra={"task": "point_nav", "note": [1, 2.5]})

    other = MAPPOTrainer(PointNavVecEnv(4, 2, seed=99), MAPPOConfig.from_dict(cfg.to_dict()))
    extra = other.load(path)
    assert extra == {"task": "point_nav", "note": [1, 2.5]}
    assert other.iteration == trainer.iteration == 2 and other.agent_steps == trainer.agent_steps
    assert len(other.metrics) == 2 and other.metrics[-1]["agent_steps"] == trainer.agent_steps
    obs = torch.randn(10, 2, 6)
    for net in (other.actor, load_actor(path)):
        torch.testing.assert_close(net.act(obs, deterministic=True)[0], trainer.actor.act(obs, True)[0])
        g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
        torch.testing.assert_close(net.act(obs, generator=g1), trainer.actor.act(obs, generator=g2))
    state = torch.randn(7, trainer.state_dim)
    torch.testing.assert_close(other.critic(state), trainer.critic(state))
    torch.testing.assert_close(other.value_norm.state_dict(), trainer.value_norm.state_dict())
    a, b = other.actor_opt.state_dict()["state"], trainer.actor_opt.state_dict()["state"]
    assert a.keys() == b.keys() and all(torch.equal(a[k]["exp_avg"], b[k]["exp_avg"]) for k in a)
    wrong = MAPPOTrainer(PointNavVecEnv(4, 3, seed=0), cfg)  # 3 agents: other dims
    with pytest.raises(ValueError):
        wrong.load(path)


# --------------------------------------------------------------------------- learning
def test_mappo_learns_point_navigation() -> None:
    """16 envs x 2 agents, 30 iterations (122,880 agent steps, ~4 s here).

    Measured here with seeds 0-4: first-iteration return -0.06..-0.13, success 0; last-3-iteration return
    5.96-6.01 (optimum ~6: ~1 m of progress + 5 bonus), success rate 1.00. Asserts keep a wide margin.
    """
    cfg = MAPPOConfig(seed=0, total_steps=122_880)
    trainer = MAPPOTrainer(PointNavVecEnv(16, 2, seed=0), cfg)
    metrics = trainer.train(cfg.total_steps)
    assert len(metrics) == 30 and metrics[-1]["agent_steps"] == 122_880
    first, last = metrics[0], metrics[-3:]
    ret_end = np.mean([m["mean_return"] for m in last])
    success_end = np.mean([m["success_rate"] for m in last])
    assert first["mean_return"] < 1.0 and first["success_rate"] < 0.1
    assert ret_end > first["mean_return"] + 4.0, (first["mean_return"], ret_end)
    assert success_end > 0.8, success_end
    assert metrics[-1]["lr"] < 0.1 * metrics[0]["lr"]  # linear annealing
    assert all(np.isfinite(m[k]) for m in metrics for k in ("policy_loss", "value_loss", "approx_kl", "fps"))


# --------------------------------------------------------------------------- subprocess envs
def test_subproc_env_matches_in_process_envs() -> None:
    factory = functools.partial(PointNavVecEnv, 4, 2, 0, 20)  # 4 envs, 2 agents, seed 0, 20-step episodes
    local = [factory(), factory()]
    rng = np.random.default_rng(0)
    with SubprocVecMAEnv(factory, num_workers=2) as sub:
        assert isinstance(sub, VecMAEnv) and isinstance(local[0], VecMAEnv)
        assert (sub.num_envs, sub.num_agents, sub.obs_dim, sub.state_dim) == (8, 2, 6, 15)
        got = sub.reset(seed=7)
        want = [np.concatenate(x) for x in zip(local[0].reset(seed=7), local[1].reset(seed=8), strict=True)]
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
        episodes = 0
        for _ in range(45):  # crosses two episode ends (auto-reset, final_obs/final_state)
            actions = rng.uniform(-1.5, 1.5, size=(8, 2, 2)).astype(np.float32)
            got = sub.step(actions)
            parts = [env.step(a) for env, a in zip(local, np.split(actions, 2), strict=True)]
            for i in range(6):
                np.testing.assert_array_equal(got[i], np.concatenate([p[i] for p in parts]))
            want_infos = parts[0][6] + parts[1][6]
            for gi, wi in zip(got[6], want_infos, strict=True):
                assert gi.keys() == wi.keys()
                if "episode" in gi:
                    episodes += 1
                    assert gi["episode"] == wi["episode"]
                    np.testing.assert_array_equal(gi["final_state"], wi["final_state"])
                    np.testing.assert_array_equal(gi["final_obs"], wi["final_obs"])
        assert episodes >= 16
        # the trainer drives it like any VecMAEnv
        trainer = MAPPOTrainer(sub, MAPPOConfig(rollout_steps=25, seed=0))
        m = trainer.train(25 * 8 * 2)[-1]
        assert m["agent_steps"] == 400 and m["episodes"] >= 8
    assert sub.closed
