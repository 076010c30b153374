"""The safety guard between policy and autopilot (rl_agents.runtime.safety), alone and in the env."""

from __future__ import annotations

import numpy as np
import pytest
from guard_reference import guard_numpy, nearest_numpy

from rl_agents.runtime.observations import OBSTACLE_CYLINDER, nearest_obstacle_points
from rl_agents.runtime.safety import GuardConfig, approach_speed, guard_velocities

LIMITS = {"max_speed_m_s": 1.0, "max_climb_m_s": 1.0, "latency_s": 0.1}


def guard(cmd, pos, vel, alive=None, **kw):
    cmd, pos, vel = (np.asarray(x, dtype=float)[None] for x in (cmd, pos, vel))
    alive = np.ones(pos.shape[:2], dtype=bool) if alive is None else np.asarray(alive)[None]
    return guard_velocities(cmd, pos, vel, alive, **{**LIMITS, **kw})


def test_vehicles_closing_head_on_stop_closing_and_far_ones_fly_on() -> None:
    pos = [[0.0, 0.0, 1.0], [1.2, 0.0, 1.0]]
    vel = [[0.8, 0.0, 0.0], [-0.8, 0.0, 0.0]]
    g = guard([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], pos, vel)
    assert g.vel[0, 0, 0] < 0.0 and g.vel[0, 1, 0] > 0.0          # both stop closing, and ease apart
    assert g.separation.all()
    far = guard([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0], [6.0, 0.0, 1.0]], vel)
    assert np.allclose(far.vel[0], [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]) and not far.separation.any()


def test_vehicles_passing_wide_of_each_other_are_left_alone() -> None:
    pos = [[0.0, 0.0, 1.0], [1.2, 1.0, 1.0]]                        # miss by 1 m
    vel = [[0.8, 0.0, 0.0], [-0.8, 0.0, 0.0]]
    g = guard([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], pos, vel)
    assert np.allclose(g.vel[0, :, 0], [1.0, -1.0]) and not g.separation.any()


def test_a_dead_vehicle_is_not_guarded_against() -> None:
    pos = [[0.0, 0.0, 1.0], [0.2, 0.0, 1.0]]
    g = guard([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], pos, np.zeros((2, 3)), alive=[True, False])
    assert g.vel[0, 0, 0] == 1.0 and not g.separation.any()


def test_a_vehicle_that_does_not_give_way_is_avoided_sideways() -> None:
    """Vehicle 1 is seen but not flown (a leader on its own mission): the flown one moves off its path."""
    pos = np.array([[[0.0, 0.1, 1.5], [-0.8, 0.0, 1.5]]])       # 0.1 m off its track, 0.8 m ahead
    vel = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    g = guard_velocities(np.array([[[-0.5, 0.0, 0.0]]]), pos, vel, np.ones((1, 2), dtype=bool), **LIMITS)
    assert g.vel[0, 0, 0] >= 0.0 and g.vel[0, 0, 1] > 0.5 and g.separation[0, 0]


def test_approach_speed_stops_exactly_at_the_surface() -> None:
    gap, delay, brake = np.array([0.0, 0.1, 0.4, 2.0]), 0.4, 2.0
    v = approach_speed(gap, delay, brake)
    assert v[0] == 0.0 and np.all(np.diff(v) > 0)
    assert np.allclose(v * delay + v * v / (2 * brake), gap)


def test_obstacle_ahead_slows_the_approach_and_keeps_the_sliding_part() -> None:
    rows = np.array([[[OBSTACLE_CYLINDER, 0.0, 0.0, 2.0, 0.4, 0.4, 2.0]]])
    cfg = GuardConfig()
    delay = LIMITS["latency_s"] + cfg.response_s
    for x in (-2.0, -1.0, -0.8):
        g = guard([[0.6, 0.6, 0.0]], [[x, 0.0, 1.5]], [[0.5, 0.0, 0.0]], obstacles=rows)
        gap = -x - 0.4 - cfg.obstacle_guard_m
        assert g.vel[0, 0, 0] == pytest.approx(min(0.6, float(approach_speed(np.array(gap), delay, 2.0))))
        assert g.vel[0, 0, 1] == pytest.approx(0.6)                 # along the surface: untouched
        assert g.obstacle[0, 0] == (g.vel[0, 0, 0] < 0.6)
    inside = guard([[0.6, 0.0, 0.0]], [[-0.55, 0.0, 1.5]], [[0.0, 0.0, 0.0]], obstacles=rows)
    assert inside.vel[0, 0, 0] == pytest.approx(-cfg.ease_m_s)      # within the guard: eases away


def test_a_goal_straight_behind_a_pillar_is_reached_round_it() -> None:
    """A command pointing straight through a pillar: the speed the pillar takes off goes round it, so a vehicle
    tracking its guarded command (first-order lag) gets past, never nearer the surface than the guard; without the
    slide it stays pressed against the pillar."""
    rows = np.array([[[OBSTACLE_CYLINDER, 0.0, 0.0, 2.0, 0.4, 0.4, 2.0]]])
    goal = np.array([2.0, 0.0, 1.5])
    for slide in (True, False):
        pos, vel = np.array([-2.0, 0.0, 1.5]), np.zeros(3)
        closest = np.inf
        for _ in range(150):                                          # 15 s at 10 Hz
            to_goal = goal - pos
            cmd = to_goal / max(np.linalg.norm(to_goal), 1e-9) * min(1.0, np.linalg.norm(to_goal))
            g = guard([cmd], [pos], [vel], obstacles=rows, config=GuardConfig(slide_around=slide))
            for _ in range(10):                                       # 0.1 s: velocity lag of 0.3 s
                vel = vel + (g.vel[0, 0] - vel) * (0.01 / 0.3)
                pos = pos + vel * 0.01
                closest = min(closest, np.hypot(pos[0], pos[1]) - 0.4)
        if slide:
            assert np.linalg.norm(goal - pos) < 0.2
            assert closest > 0.15
        else:
            assert pos[0] < -0.4                                      # still in front of the pillar


def test_no_sideways_speed_is_added_while_braking_toward_an_obstacle() -> None:
    rows = np.array([[[OBSTACLE_CYLINDER, 0.0, 0.0, 2.0, 0.4, 0.4, 2.0]]])
    fast = guard([[1.0, 0.0, 0.0]], [[-0.9, 0.0, 1.5]], [[1.0, 0.0, 0.0]], obstacles=rows)
    assert fast.obstacle[0, 0] and fast.vel[0, 0, 1] == pytest.approx(0.0)
    slow = guard([[1.0, 0.0, 0.0]], [[-0.9, 0.0, 1.5]], [[0.0, 0.0, 0.0]], obstacles=rows)
    assert slow.vel[0, 0, 1] > 0.3                                    # braked: the cut speed goes round (left)


def test_fence_limits_motion_toward_the_arena_walls_and_brings_vehicles_back_in() -> None:
    arena = (np.array([-3.0, -3.0, 0.2]), np.array([3.0, 3.0, 4.0]))
    cfg = GuardConfig()
    delay = LIMITS["latency_s"] + cfg.response_s
    near = guard([[1.0, 0.0, -1.0]], [[2.7, 0.0, 0.6]], [[0.0, 0.0, 0.0]], arena=arena)
    assert near.vel[0, 0, 0] == pytest.approx(float(approach_speed(np.array(0.15), delay, cfg.brake_accel_m_s2)))
    floor_gap = 0.6 - (0.2 + cfg.fence_margin_m + cfg.floor_extra_m)
    assert near.vel[0, 0, 2] == pytest.approx(-float(approach_speed(np.array(floor_gap), delay, cfg.climb_brake_m_s2)))
    assert near.fence[0, 0]
    beyond = guard([[1.0, -1.0, -1.0]], [[2.9, 0.0, 0.3]], [[0.0, 0.0, 0.0]], arena=arena)   # past the margin
    assert beyond.vel[0, 0, 0] == pytest.approx(-cfg.ease_m_s) and beyond.vel[0, 0, 2] == pytest.approx(cfg.ease_m_s)
    # the horizontal norm clip of what the arena left in the passes, (-0.3, -1)
    assert beyond.vel[0, 0, 1] == pytest.approx(-1.0 / np.hypot(1.0, cfg.ease_m_s))
    free = guard([[-0.5, 0.0, 0.5]], [[2.0, 0.0, 1.0]], [[0.0, 0.0, 0.0]], arena=arena)
    assert np.allclose(free.vel[0, 0], [-0.5, 0.0, 0.5]) and not free.fence.any()


@pytest.mark.parametrize("guarded", [False, True])
def test_the_env_flies_its_commands_through_the_guard(guarded: bool) -> None:
    """Eight vehicles in the obstacle course all told to fly east at full speed: without the guard some hit
    a pillar or leave the arena; with it none does."""
    from rl_agents.registry import make_vec_env
    env = make_vec_env("swarm_goto", num_envs=2, seed=3, n_agents=8, scenario="obstacle_course", episode_s=9.0,
                       physics_hz=120.0, safety_guard=guarded)
    try:
        obs, _, _ = env.reset(3)
        east = np.zeros(obs.shape[:-1] + (3,))
        east[..., 0] = 1.0
        episodes = []
        while len(episodes) < 2:
            obs, _, _, dones, _, _, infos = env.step(east)
            episodes += [infos[e]["episode"] for e in np.flatnonzero(dones)]
    finally:
        env.close()
    lost = sum(ep["collisions"] + ep["out_of_bounds"] for ep in episodes)
    if guarded:
        assert lost == 0 and all(ep["guard_steps"] > 0 for ep in episodes)
    else:
        assert lost > 0 and all(ep["guard_steps"] == 0 for ep in episodes)


def test_a_fast_collision_course_is_caught_beyond_the_closing_limit_range() -> None:
    """Head on at 1 m/s each, 1.4 m apart (beyond guard + 1 m): the pair must start braking now (the planner's
    lossy-link swap came within 0.11 m when this was missed)."""
    pos = [[-0.07, 0.70, 1.0], [0.07, -0.69, 1.0]]
    vel = [[0.09, -1.0, 0.0], [-0.09, 1.0, 0.0]]
    g = guard([[0.1, -1.0, 0.0], [-0.1, 1.0, 0.0]], pos, vel, latency_s=0.2)
    assert g.separation.all()
    assert g.vel[0, 0, 1] > 0.0 and g.vel[0, 1, 1] < 0.0           # both ease apart


def _random_scene(rng: np.random.Generator) -> tuple[tuple, dict, GuardConfig]:
    """A batch of crowded vehicles (some not flown, some dead), obstacles of every kind, an arena, position ages."""
    e_n, a_n = int(rng.integers(1, 5)), int(rng.integers(1, 12))
    v_n, m_n = a_n + int(rng.integers(0, 3)), int(rng.integers(0, 5))
    spread = rng.uniform(0.3, 4.0)
    pos = rng.uniform(-spread, spread, (e_n, v_n, 3))
    pos[..., 2] = rng.uniform(-0.2, 3.5, (e_n, v_n))
    vel = rng.normal(0.0, rng.uniform(0.05, 1.5), (e_n, v_n, 3))
    cmd = rng.normal(0.0, 1.0, (e_n, a_n, 3))
    alive = rng.random((e_n, v_n)) > 0.1
    rows = None
    if m_n:
        rows = np.zeros((e_n, m_n, 7))
        rows[..., 0] = rng.integers(0, 3, (e_n, m_n))
        rows[..., 1:4] = rng.uniform(-spread, spread, (e_n, m_n, 3))
        rows[..., 4:7] = rng.uniform(0.05, 1.0, (e_n, m_n, 3))
        rows = rows if rng.random() < 0.5 else rows[0]
    lo, hi = np.array([-spread, -spread, 0.0]), np.array([spread, spread, 3.0])
    age = rng.uniform(0.0, 0.2, (e_n, v_n)) if rng.random() < 0.5 else None
    kw = {"max_speed_m_s": rng.uniform(0.5, 2.0), "max_climb_m_s": rng.uniform(0.3, 1.5),
          "latency_s": rng.uniform(0.02, 0.2), "age_s": age,
          "obstacles": rows, "arena": (lo, hi) if rng.random() < 0.8 else None}
    cfg = GuardConfig(slide_around=bool(rng.random() < 0.8), fence_margin_m=float(rng.choice([0.0, 0.15])),
                      floor_extra_m=0.0, fence_in_passes=False, passes=3)          # the NumPy form's rules
    return (cmd, pos, vel, alive), kw, cfg


def test_the_compiled_guard_is_the_numpy_guard_bit_for_bit() -> None:
    """The kernels replaced a vectorised NumPy form (tests/guard_reference.py); every command, flag, obstacle
    point and distance must come out identical, so trajectories and evaluation figures do not move."""
    rng = np.random.default_rng(11)
    fired = {"separation": 0, "obstacle": 0, "fence": 0, "not flown": 0}
    for _ in range(300):
        args, kw, cfg = _random_scene(rng)
        new, ref = guard_velocities(*args, config=cfg, **kw), guard_numpy(*args, config=cfg, **kw)
        assert np.array_equal(new.vel, ref.vel)
        for flag in ("separation", "obstacle", "fence"):
            assert np.array_equal(getattr(new, flag), getattr(ref, flag)), flag
            fired[flag] += int(getattr(new, flag).any())
        cmd, pos = args[0], args[1]
        if pos.shape[1] > cmd.shape[1]:
            fired["not flown"] += int(new.separation.any())
        if kw["obstacles"] is not None:
            probe = rng.uniform(-3.0, 3.0, cmd.shape)
            for got, want in zip(nearest_obstacle_points(probe, kw["obstacles"]), nearest_numpy(probe, kw["obstacles"]),
                                 strict=True):
                assert got.shape == want.shape and np.array_equal(got, want)
    assert min(fired.values()) >= 20, fired          # every rule was exercised


def test_a_vehicle_at_the_floor_is_kept_from_a_neighbour_above_it() -> None:
    """At the floor, the way apart from a neighbour above and ahead is partly down: with the arena only after the
    passes, the floor took the vertical part out and left the vehicle still closing on it (how 32-vehicle crowds
    that dived to let others pass met at the floor); with the arena in every pass (the default) it eases away."""
    arena = (np.array([-3.0, -3.0, 0.2]), np.array([3.0, 3.0, 4.0]))
    floor_z = 0.2 + GuardConfig().fence_margin_m + GuardConfig().floor_extra_m
    pos = [[0.0, 0.0, floor_z], [0.25, 0.0, floor_z + 0.15]]          # 0.29 m apart, inside the guard distance
    u = np.subtract(pos[1], pos[0]) / np.linalg.norm(np.subtract(pos[1], pos[0]))
    closing = {}
    for label, cfg in (("arena last", GuardConfig(fence_in_passes=False, passes=3)), ("default", GuardConfig())):
        g = guard([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], pos, np.zeros((2, 3)), arena=arena, config=cfg)
        assert g.vel[0, 0, 2] >= 0.0                                  # never into the floor
        closing[label] = float(g.vel[0, 0] @ u)
    assert closing["arena last"] > 0.0 > -0.2 > closing["default"], closing
