"""rl_agents.sb3: the packed-world VecEnv under Stable-Baselines3's contract, and real SB3 algorithms on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the [sb3] extra (the dev extra includes it)")

from stable_baselines3 import DQN, PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecNormalize  # noqa: E402

from rl_agents.registry import make_gym_env  # noqa: E402
from rl_agents.sb3 import DiscreteHeadingActions, make_vec_env  # noqa: E402

FAST = {"physics_hz": 120.0}


def _actions(rng: np.random.Generator, n: int, dim: int, t: int) -> np.ndarray:
    """Small random velocities, and every other 20-step block a full-speed dive: episodes end both by timeout
    and by a crash (the floor of the arena)."""
    a = rng.uniform(-0.2, 0.2, (n, dim))
    if (t // 20) % 2 == 1:
        a[:, 2] = -1.0
    return a.astype(np.float32)


def _same(a: dict, b: dict) -> bool:
    """Equal metric dicts, NaN equal to NaN (time_to_goal_s of an episode that never arrived)."""
    return a.keys() == b.keys() and all(
        a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])) for k in a)


def test_gym_env_passes_sb3_check_env_with_the_vec_env_spaces():
    gym_env = make_gym_env("goto", seed=0, **FAST)
    vec = make_vec_env("goto", n_envs=2, seed=0, **FAST)
    try:
        check_env(gym_env, warn=True)
        assert vec.observation_space == gym_env.observation_space
        assert vec.action_space == gym_env.action_space
    finally:
        gym_env.close()
        vec.close()


def test_one_slot_steps_exactly_like_dummy_vec_env_over_the_gym_env():
    """Same seed, same actions: identical obs, rewards, dones and auto-reset infos over several episodes."""
    opts = {**FAST, "episode_s": 2.0}
    ours = make_vec_env("goto", n_envs=1, seed=3, **opts)
    ref = DummyVecEnv([lambda: make_gym_env("goto", seed=3, **opts)])
    rng = np.random.default_rng(0)
    try:
        np.testing.assert_array_equal(ours.reset(), ref.reset())
        ends = {"truncated": 0, "terminated": 0}
        for t in range(120):
            a = _actions(rng, 1, 3, t)
            o1, r1, d1, i1 = ours.step(a)
            o2, r2, d2, i2 = ref.step(a)
            np.testing.assert_array_equal(o1, o2)
            np.testing.assert_array_equal(r1, r2)
            np.testing.assert_array_equal(d1, d2)
            assert r1.dtype == np.float32 and o1.dtype == np.float32 and d1.dtype == bool
            assert i1[0]["TimeLimit.truncated"] == i2[0]["TimeLimit.truncated"]
            assert i1[0]["is_success"] == i2[0]["is_success"]
            if d1[0]:
                np.testing.assert_array_equal(i1[0]["terminal_observation"], i2[0]["terminal_observation"])
                assert _same(i1[0]["metrics"], i2[0]["metrics"])
                ends["truncated" if i1[0]["TimeLimit.truncated"] else "terminated"] += 1
        assert ends["truncated"] >= 2 and ends["terminated"] >= 1, ends
    finally:
        ours.close()
        ref.close()


def test_auto_reset_infos_carry_terminal_observation_episode_and_truncation():
    env = make_vec_env("goto", n_envs=8, seed=1, episode_s=1.5, **FAST)
    rng = np.random.default_rng(1)
    try:
        obs = env.reset()
        ret, length = np.zeros(8), np.zeros(8, dtype=int)
        seen = {"truncated": 0, "terminated": 0}
        prev = obs
        for t in range(60):
            obs, rew, dones, infos = env.step(_actions(rng, 8, 3, t))
            ret += rew
            length += 1
            assert len(infos) == 8 and all("TimeLimit.truncated" in i for i in infos)
            for k in range(8):
                info = infos[k]
                if not dones[k]:
                    assert "terminal_observation" not in info and "episode" not in info
                    assert info["TimeLimit.truncated"] is False
                    continue
                term = info["terminal_observation"]
                assert term.shape == (6,) and term.dtype == np.float32
                assert not np.array_equal(term, obs[k])             # obs[k] is the new episode's first
                assert info["episode"]["l"] == length[k] == info["metrics"]["length"]
                assert math.isclose(info["episode"]["r"], ret[k], rel_tol=1e-5, abs_tol=1e-5)
                truncated = length[k] == 15                         # 1.5 s at 10 Hz
                assert info["TimeLimit.truncated"] is bool(truncated)
                seen["truncated" if truncated else "terminated"] += 1
                ret[k], length[k] = 0.0, 0
            prev = obs
        assert prev.shape == (8, 6)
        assert seen["truncated"] > 0 and seen["terminated"] > 0, seen
    finally:
        env.close()


def test_seed_applies_at_the_next_reset_once_and_fixes_the_episodes():
    env = make_vec_env("goto", n_envs=4, seed=0, **FAST)
    try:
        first = env.reset()
        assert env.seed(42) == [42, 43, 44, 45]
        a = env.reset()
        env.seed(42)
        b = env.reset()
        c = env.reset()                      # unseeded: the streams go on
        env.seed(7)
        d = env.reset()
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c) and not np.array_equal(a, d) and not np.array_equal(first, a)
        again = make_vec_env("goto", n_envs=4, seed=0, **FAST)
        try:
            np.testing.assert_array_equal(again.reset(), first)   # make_vec_env's seed fixes the first reset
        finally:
            again.close()
    finally:
        env.close()


def test_unsupported_calls_raise_clearly_and_attributes_read_through():
    env = make_vec_env("hover", n_envs=2, seed=0, **FAST)
    try:
        assert env.get_attr("render_mode") == [None, None]
        assert env.get_attr("task_name", indices=[1]) == ["hover"]
        assert env.has_attr("obs_spec") and not env.has_attr("no_such_thing")
        assert env.env_is_wrapped(Monitor) == [True, True]
        with pytest.raises(NotImplementedError, match="headless"):
            env.render()
        with pytest.raises(NotImplementedError, match="packed world"):
            env.env_method("reset")
        with pytest.raises(NotImplementedError, match="packed world"):
            env.set_attr("x", 1)
        env.set_options({"foo": 1})
        with pytest.raises(ValueError, match="reset options"):
            env.reset()
        env.set_options(None)
        env.reset()
        with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
            env.step(np.zeros((3, 3)))
    finally:
        env.close()


def test_bad_task_options_and_env_counts_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="valid tasks"):
        make_vec_env("no_such_task", n_envs=2)
    with pytest.raises(ValueError, match="unknown option 'speed'"):
        make_vec_env("goto", n_envs=2, speed=3)
    with pytest.raises(ValueError, match="multiple of n_agents"):
        make_vec_env("swap", n_envs=6)        # 4 agents per episode


def test_multi_agent_task_is_flattened_into_agent_rows():
    env = make_vec_env("swap", n_envs=8, seed=0, episode_s=0.5, **FAST)
    try:
        assert env.num_envs == 8 and env.n_slots == 2 and env.n_agents == 4
        obs = env.reset()
        assert obs.shape == (8, env.observation_space.shape[0])
        for _ in range(5):
            obs, rew, dones, infos = env.step(np.zeros((8, 3), dtype=np.float32))
        assert dones.all()                                     # 0.5 s at 10 Hz, every episode times out
        assert [i["agent"] for i in infos] == [0, 1, 2, 3, 0, 1, 2, 3]
        assert all(i["TimeLimit.truncated"] and i["episode"]["l"] == 5 for i in infos)
        # each row's return is its own agent's, and the episode metrics are shared by the agents of a slot
        assert _same(infos[0]["metrics"], infos[3]["metrics"]) and not _same(infos[0]["metrics"], infos[4]["metrics"])
    finally:
        env.close()


def test_goto_motor_alias_is_goto_at_the_motor_level():
    env = make_vec_env("goto_motor", n_envs=2, seed=0, **FAST)
    try:
        assert env.task_name == "goto" and env.action_spec["level"] == "motor" and env.action_space.shape == (4,)
    finally:
        env.close()


def test_ppo_learns_through_it_with_sb3_wrappers_and_logs_episodes():
    env = VecNormalize(VecCheckNan(make_vec_env("goto", n_envs=16, seed=0, episode_s=1.0, **FAST)), norm_reward=False)
    try:
        model = PPO("MlpPolicy", env, n_steps=16, batch_size=128, n_epochs=2, seed=0, device="cpu")
        model.learn(16 * 16 * 3)
        assert model.num_timesteps == 768
        assert len(model.ep_info_buffer) >= 16 and all(set(e) >= {"r", "l", "t"} for e in model.ep_info_buffer)
        assert len(model.ep_success_buffer) >= 16
        act, _ = model.predict(env.reset(), deterministic=True)
        assert act.shape == (16, 3)
    finally:
        env.close()


def test_discrete_heading_actions_turn_the_vehicle_and_dqn_runs():
    env = DiscreteHeadingActions(make_vec_env("source_seek", n_envs=2, seed=0, yaw_to_travel=True, **FAST))
    try:
        env.reset()
        sim = env.venv.core.sim
        p0 = sim.true_pos()[:, 0, :2].copy()
        for _ in range(15):
            env.step(np.zeros(2, dtype=np.int64))             # forward along the start heading (east)
        d_east = sim.true_pos()[:, 0, :2] - p0
        for _ in range(40):                                    # hold "left" until the vehicle faces north
            if np.all(env.heading > math.radians(85)):
                break
            env.step(np.ones(2, dtype=np.int64))
        assert np.all(np.abs(env.heading - math.pi / 2) < math.radians(25)), np.degrees(env.heading)
        p1 = sim.true_pos()[:, 0, :2].copy()
        for _ in range(15):
            env.step(np.zeros(2, dtype=np.int64))
        d_north = sim.true_pos()[:, 0, :2] - p1
        assert np.all(d_east[:, 0] > 0.5) and np.all(np.abs(d_east[:, 1]) < 0.2), d_east
        assert np.all(d_north[:, 1] > 0.5) and np.all(np.abs(d_north[:, 0]) < 0.3), d_north
        plain = make_vec_env("goto", n_envs=1, **FAST)
        with pytest.raises(ValueError, match="yaw_to_travel"):
            DiscreteHeadingActions(plain)
        plain.close()
        with pytest.raises(ValueError, match="discrete actions"):
            env.step(np.array([0, 3]))
        model = DQN("MlpPolicy", env, learning_starts=32, buffer_size=1000, batch_size=32, seed=0, device="cpu")
        model.learn(128)
        assert model.num_timesteps == 128
    finally:
        env.close()


# ---- issue 33.12: the tuned preset, and the README's snippet that uses it ----------------------------------------
def test_ppo_kwargs_is_the_tuned_goto_preset_and_fresh_each_call():
    import torch

    from rl_agents.sb3 import env_kwargs, ppo_kwargs, task_options
    kw = ppo_kwargs("goto")
    assert kw["gamma"] == 0.98 and kw["n_steps"] == 32 and kw["n_epochs"] == 5 and kw["ent_coef"] == 0.0
    pk = kw["policy_kwargs"]
    assert pk["net_arch"] == [64, 64] and pk["activation_fn"] is torch.nn.Tanh and pk["log_std_init"] == -0.7
    assert kw["learning_rate"](1.0) == pytest.approx(1e-3) and kw["learning_rate"](0.0) == 0.0   # annealed
    env = env_kwargs("goto")
    assert env == {"n_envs": 64, "physics_hz": 120.0} and task_options("goto") == {"physics_hz": 120.0}
    assert (kw["n_steps"] * env["n_envs"]) % kw["batch_size"] == 0                   # whole minibatches
    kw["policy_kwargs"]["net_arch"].append(8)
    env["n_envs"] = 1
    assert ppo_kwargs("goto")["policy_kwargs"]["net_arch"] == [64, 64] and env_kwargs("goto")["n_envs"] == 64
    with pytest.raises(ValueError, match="no tuned SB3 preset for task 'swap'.*goto"):
        ppo_kwargs("swap")


def test_bench_sb3_goto_uses_the_same_preset():
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "bench" / "sb3_goto.py").read_text()
    assert 'ppo_kwargs("goto")' in text and 'env_kwargs("goto")' in text and "gamma=" not in text


def test_readme_sb3_snippet_runs_as_written_with_fewer_steps(capsys: pytest.CaptureFixture[str]):
    import re
    from pathlib import Path

    import torch
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme[readme.index("Stable-Baselines3 (`pip"):]
    block = re.search(r"```python\n(.*?)```", section, re.S)
    assert block, "README: no ```python block after 'Stable-Baselines3 (`pip'"
    code = block.group(1)
    assert "ppo_kwargs(\"goto\")" in code and "env_kwargs(\"goto\")" in code and ".learn(300_000)" in code
    code = code.replace(".learn(300_000)", ".learn(2_048)").replace("episodes=100", "episodes=4")
    threads = torch.get_num_threads()
    try:
        exec(compile(code, "README.md (SB3 snippet)", "exec"), {})
    finally:
        torch.set_num_threads(threads)
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    assert 0.0 <= float(printed) <= 1.0, printed
