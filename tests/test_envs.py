"""Environments and tasks: API conformance (gymnasium, PettingZoo, VecMAEnv), the observation function,
death masking, scripted baselines, option errors."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import rl_agents
from rl_agents import MULTI_AGENT_TASKS, SINGLE_AGENT_TASKS
from rl_agents.baselines import evaluate
from rl_agents.mappo.vec_env import VecMAEnv
from rl_agents.observations import (
    ObservationConfig,
    ObservationSpec,
    build_observations,
    nearest_obstacle_points,
    obstacle_array,
)
from rl_agents.registry import (
    UnknownTaskError,
    make_options,
    make_parallel_env,
    make_vec_env,
    option_names,
    resolve_task,
)
from sitl.scenario import Obstacle


# --------------------------------------------------------------------------- API conformance
@pytest.mark.parametrize("task", SINGLE_AGENT_TASKS)
def test_single_agent_envs_pass_gymnasium_check_env(task: str) -> None:
    env = gym.make(rl_agents.env_id(task)).unwrapped
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("level", ["attitude", "motor"])
def test_lower_action_levels_pass_check_env(level: str) -> None:
    env = gym.make("swarm/Goto-v0", action_level=level, sensor_noise="realistic", motor_noise=0.02,
                   wind_m_s=0.5).unwrapped
    try:
        check_env(env, skip_render_check=True)
        assert env.action_space.shape == (4,)
        assert "attitude" in env.obs_spec.names and "body_rates" in env.obs_spec.names
    finally:
        env.close()


@pytest.mark.parametrize("task", MULTI_AGENT_TASKS)
def test_multi_agent_envs_pass_pettingzoo_api_and_seed_tests(task: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # PettingZoo reports API slips as warnings
        env = make_parallel_env(task, n_agents=2)
        parallel_api_test(env, num_cycles=60)
        env.close()
        parallel_seed_test(lambda: make_parallel_env(task, n_agents=2), num_cycles=20)


def test_vec_env_follows_the_mappo_protocol_and_auto_resets() -> None:
    env = make_vec_env("swap", num_envs=3, seed=1, n_agents=3, episode_s=1.0)
    try:
        assert isinstance(env, VecMAEnv)
        obs, state, alive = env.reset(seed=1)
        assert obs.shape == (3, 3, env.obs_dim) and obs.dtype == np.float32
        assert state.shape == (3, env.state_dim) and state.dtype == np.float32
        assert alive.shape == (3, 3) and alive.all()
        for _ in range(10):                      # 1 s episodes at 10 Hz: the tenth step truncates
            obs, state, rewards, dones, truncated, alive, infos = env.step(np.zeros((3, 3, env.act_dim)))
        assert dones.all() and truncated.all()
        for info in infos:
            assert info["final_obs"].shape == (3, env.obs_dim) and info["final_state"].shape == (env.state_dim,)
            ep = info["episode"]
            assert {"return", "length", "success", "collisions", "min_separation_m", "time_to_goal_s"} <= set(ep)
            assert ep["length"] == 10 and not ep["success"]
        assert alive.all() and not np.array_equal(info["final_state"], state[-1])   # reset to a new episode
    finally:
        env.close()


def test_same_seed_same_trajectory() -> None:
    runs = []
    for _ in range(2):
        env = make_vec_env("obstacle_pair", num_envs=2, seed=5)
        obs, _, _ = env.reset(seed=5)
        rng = np.random.default_rng(0)
        for _ in range(15):
            obs, state, *_ = env.step(rng.uniform(-1, 1, (2, 2, env.act_dim)))
        runs.append((obs, state))
        env.close()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


# --------------------------------------------------------------------------- observations
def test_observation_size_does_not_depend_on_swarm_size() -> None:
    spec = ObservationSpec.from_config(ObservationConfig(k_neighbors=3, neighbor_range_m=3.0))
    rng = np.random.default_rng(0)
    sizes = set()
    for n in (2, 8):
        pos, vel, goal = rng.uniform(-2, 2, (n, 3)), rng.uniform(-1, 1, (n, 3)), rng.uniform(-2, 2, (n, 3))
        obs = build_observations(spec, pos, vel, goal=goal)
        assert obs.shape == (n, spec.size)
        sizes.add(obs.shape[-1])
    assert sizes == {spec.size}
    # with 2 vehicles, 1 real neighbour and 2 padded slots (mask 0, zeros)
    obs_two = build_observations(spec, np.array([[0, 0, 1.0], [1, 0, 1.0]]), np.zeros((2, 3)),
                                 goal=np.zeros((2, 3)))
    nb = obs_two[:, spec.slices()["neighbors"]].reshape(2, 3, 7)
    np.testing.assert_allclose(nb[0, 0], [1, 0, 0, 0, 0, 0, 1])
    assert (nb[:, 1:] == 0).all()
    # same through the envs: one policy input size for 2 and 8 vehicles
    dims = {make_vec_env("swap", num_envs=1, n_agents=n).obs_dim for n in (2, 8)}
    assert len(dims) == 1


def test_observation_batches_neighbours_dead_agents_and_spec_round_trip() -> None:
    spec = ObservationSpec.from_config(ObservationConfig(k_neighbors=1, neighbor_range_m=2.0))
    pos = np.array([[[0, 0, 1.0], [0.5, 0, 1.0], [5, 0, 1.0]]] * 2)        # (E=2, A=3, 3)
    alive = np.array([[True, True, True], [True, False, True]])
    obs = build_observations(spec, pos, np.zeros_like(pos), goal=np.zeros_like(pos), alive=alive)
    nb = obs[..., spec.slices()["neighbors"]]
    np.testing.assert_allclose(nb[0, 0], [0.5, 0, 0, 0, 0, 0, 1])          # nearest live neighbour
    np.testing.assert_allclose(nb[1, 0], np.zeros(7))       # the near one is dead, the far one out of range
    again = ObservationSpec.from_dict(spec.to_dict())
    again.check_compatible(spec)
    other = ObservationSpec.from_config(ObservationConfig(k_neighbors=2))
    with pytest.raises(ValueError, match="checkpoint has .*neighbors:14.* task has .*neighbors:7"):
        spec.check_compatible(other.to_dict())


def test_nearest_obstacle_points() -> None:
    rows = obstacle_array([Obstacle("box", (0, 0, 1), size_m=(2, 2, 2)),
                           Obstacle("cylinder", (5, 0, 1.5), radius_m=0.5, height_m=3.0),
                           Obstacle("sphere", (0, 5, 1), radius_m=1.0)])
    points, dist = nearest_obstacle_points(np.array([[3.0, 0.0, 1.0]]), rows)
    r = math.hypot(3, 5)
    np.testing.assert_allclose(points[0], [[1, 0, 1], [4.5, 0, 1], [3 / r, 5 - 5 / r, 1]], atol=1e-9)
    np.testing.assert_allclose(dist[0], [2.0, 1.5, r - 1], atol=1e-9)


# --------------------------------------------------------------------------- death masking
def test_death_masking_parks_the_crashed_agents_and_the_others_fly_on() -> None:
    env = make_vec_env("swap", num_envs=1, seed=0, n_agents=3)
    core = env.core
    obs, state, alive = env.reset(seed=0)
    core.sim.place(0, np.array([[0.0, 0.0, 1.5], [0.3, 0.0, 1.5], [-1.0, 1.0, 1.5]]))
    core.task.goal[0] = [[3.0, 0, 1.5], [-3.0, 0, 1.5], [-1.0, 1.0, 1.5]]   # 0 and 1 swap goals: head on
    act = np.zeros((1, 3, 3))
    act[0, 0, 0], act[0, 1, 0] = 1.0, -1.0
    dead_at = None
    for k in range(15):
        obs, state, rewards, dones, _, alive, infos = env.step(act)
        if not alive[0, :2].all():
            dead_at = k
            break
    assert dead_at is not None, "the head-on pair never collided"
    assert not alive[0, 0] and not alive[0, 1] and alive[0, 2]
    assert rewards[0, 0] < -4 and rewards[0, 1] < -4                   # collision penalty on the step of death
    assert (obs[0, :2] == 0).all() and not dones[0]
    obs, state, rewards, dones, _, alive, _ = env.step(act)
    assert rewards[0, 0] == 0 and rewards[0, 1] == 0 and (obs[0, :2] == 0).all()
    assert core.sim.true_pos()[0, :2, 2].min() > 30                     # parked out of the way
    assert core.collisions[0] == 2
    assert core.sim.fc.suspended.tolist() == [True, True, False]   # the parked ones' mode logic stands still
    env.reset(seed=1)
    assert not core.sim.fc.suspended.any()                 # placed again: every vehicle's mode logic runs
    env.close()


def test_pettingzoo_removes_dead_agents() -> None:
    env = make_parallel_env("swap", n_agents=2, seed=0)
    env.reset(seed=0)
    env.core.sim.place(0, np.array([[0.0, 0.0, 1.5], [0.3, 0.0, 1.5]]))
    for _ in range(15):
        _, rew, term, trunc, info = env.step({"drone_0": np.array([1.0, 0, 0]), "drone_1": np.array([-1.0, 0, 0])})
        if not env.agents:
            break
    assert env.agents == [] and term == {"drone_0": True, "drone_1": True}
    assert info["drone_0"]["metrics"]["collisions"] == 2 and not info["drone_0"]["metrics"]["success"]
    env.close()


# --------------------------------------------------------------------------- baselines
def test_goto_pid_baseline_reaches_the_goal() -> None:
    r = evaluate("goto", "baseline", episodes=48, seed=11, num_envs=16)
    assert r["episodes"] == 48 and r["success_rate"] >= 0.95          # measured 1.0 (100 episodes, seeds 100, 11)
    assert 0.5 < r["time_to_goal_s"] < 4.0


def test_swap_potential_field_baseline_swaps_without_collisions() -> None:
    r = evaluate("swap", "baseline", episodes=32, seed=11, num_envs=8, n_agents=4)
    assert r["success_rate"] >= 0.9 and r["collision_episodes"] == 0   # measured 1.0 (100 episodes, seed 100)
    assert r["min_separation_m"] >= 0.25
    r8 = evaluate("swap", "baseline", episodes=8, seed=11, num_envs=8, n_agents=8, physics_hz=120.0)
    assert r8["success_rate"] >= 0.75                                  # measured 0.99 (100 episodes, 240 Hz)


# --------------------------------------------------------------------------- names and options
def test_bad_task_name_lists_the_valid_ones() -> None:
    valid = "unknown task 'swpa' \\(did you mean 'swap'\\?\\); valid tasks: hover .*goto .*swap \\(swarm/Swap-v0\\)"
    with pytest.raises(UnknownTaskError, match=valid):
        resolve_task("swpa")
    assert resolve_task("swarm/SourceSeek-v0").name == "source_seek" and resolve_task("Swap").name == "swap"


def test_bad_option_lists_the_valid_ones() -> None:
    valid = "unknown option 'radius' \\(did you mean 'radius_m'\\?\\) for task 'swap'; valid options: .*radius_m"
    with pytest.raises(ValueError, match=valid):
        make_options("swap", radius=2.0)
    assert "radius_m" in option_names("swap") and "action_level" in option_names("swap")
    with pytest.raises(ValueError, match="action_level must be one of velocity"):
        make_vec_env("swap", num_envs=1, action_level="motor")
    with pytest.raises(ValueError, match="action_level must be one of velocity, attitude, motor"):
        make_vec_env("goto", num_envs=1, action_level="rpm")
    with pytest.raises(ValueError, match="sensor_noise must be one of ideal, realistic"):
        make_vec_env("goto", num_envs=1, sensor_noise="noisy")
    with pytest.raises(ValueError, match="physics_hz / policy_hz must be a whole number"):
        make_vec_env("goto", num_envs=1, policy_hz=7.0)
    with pytest.raises(ValueError, match="single-agent"):
        make_vec_env("goto", num_envs=1, n_agents=2)


def test_options_are_typed() -> None:
    o = make_options("swap", n_agents="3", radius_m="none", physics_hz=120, domain_randomization="yes")
    assert (o.n_agents, o.radius_m, o.physics_hz, o.domain_randomization) == (3, None, 120.0, True)
    assert isinstance(o.physics_hz, float) and make_options("swap", radius_m="2.5").radius_m == 2.5
    for bad, message in ((dict(n_agents=2.5), "option n_agents must be an integer, got 2.5"),
                         (dict(n_agents="four"), "option n_agents must be an integer"),
                         (dict(radius_m="big"), "option radius_m must be a number or none, got 'big'"),
                         (dict(domain_randomization=1), "option domain_randomization must be true or false"),
                         (dict(model=3), "option model must be text")):
        with pytest.raises(ValueError, match=message):
            make_options("swap", **bad)
    with pytest.raises(ValueError, match="option shape must be one of polygon, line, wedge, got 'circle'"):
        make_options("formation", shape="circle")


def test_domain_randomisation_changes_the_vehicles() -> None:
    env = make_vec_env("goto", num_envs=4, seed=2, domain_randomization=True)
    env.reset(seed=2)
    masses = {m.mass_kg for m in env.core.sim.world.models}
    assert len(masses) == 4 and all(0.027 * 0.89 < m < 0.027 * 1.11 for m in masses)
    assert (env.core.sim.motor_noise > 0).all()
    env.close()


def test_action_spec_mismatch_names_both() -> None:
    env = make_vec_env("goto", num_envs=1)
    env.core.check_action_spec(env.action_spec)
    with pytest.raises(ValueError, match="checkpoint has .*'attitude'.* task has .*'velocity'"):
        env.core.check_action_spec({**env.action_spec, "level": "attitude"})
    env.close()


def test_source_seek_yaw_to_travel_turns_the_front_ray_where_it_flies() -> None:
    env = make_vec_env("source_seek", num_envs=1, seed=1, yaw_to_travel=True, physics_hz=120.0)
    plain = make_vec_env("source_seek", num_envs=1, seed=1, physics_hz=120.0)
    try:
        assert env.obs_dim == plain.obs_dim + 10                     # heading (sin, cos), world-frame rays (4 x 2)
        h = plain.obs_dim                                            # extras: sin, cos, then front x, y, ...
        obs, _, _ = env.reset()
        assert abs(math.degrees(math.atan2(obs[0, 0, h], obs[0, 0, h + 1]))) < 2.0
        for _ in range(15):                                          # 1.5 s of "north" at 10 Hz
            obs, *_ = env.step(np.array([[[0.0, 0.6]]]))
        heading_deg = math.degrees(math.atan2(obs[0, 0, h], obs[0, 0, h + 1]))
        assert abs(heading_deg - 90.0) < 10.0, heading_deg
        front_x, front_y = obs[0, 0, h + 2], obs[0, 0, h + 3]       # the front ray's hit point, world frame
        assert front_y > 0 and abs(front_x) < 0.2 * front_y
        assert math.hypot(front_x, front_y) == pytest.approx(obs[0, 0, 5], abs=1e-5)   # = front range / 4 m
    finally:
        env.close()
        plain.close()


def test_source_seek_baseline_reads_turning_rays_in_the_world_frame() -> None:
    r = evaluate("source_seek", "baseline", episodes=32, seed=77, num_envs=32, physics_hz=120.0,
                 max_speed_m_s=0.5, yaw_to_travel=True)
    assert r["success_rate"] >= 0.9, r      # 99.6 % over 500 episodes (rl_agents/policies/README.md)


def test_range_finders_are_cast_only_for_tasks_that_read_them() -> None:
    """goto never reads its range finders: its env skips the ray casts (13 % of a step) and reads max range;
    source_seek observes them and keeps them, seeing its room's walls."""
    goto = make_vec_env("goto", num_envs=2, seed=0)
    seek = make_vec_env("source_seek", num_envs=1, seed=0)
    try:
        goto.reset()
        seek.reset()
        for _ in range(3):
            goto.step(np.zeros((2, goto.num_agents, goto.act_dim)))
            seek.step(np.zeros((1, seek.num_agents, seek.act_dim)))
        w = goto.core.sim.world
        assert not w.range_finders and seek.core.sim.world.range_finders
        assert np.allclose(w.sensor_sample.ranges_m, w.range_max[:, None])      # the down ray does not see the floor
        assert (seek.core.sim.world.sensor_sample.ranges_m < seek.core.sim.world.range_max[:, None]).any()
    finally:
        goto.close()
        seek.close()
