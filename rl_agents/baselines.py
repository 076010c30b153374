"""Scripted baselines and the one evaluation loop that scores them and learned policies alike.

Baselines read the same observations a policy gets (parsed with the task's `ObservationSpec`), so they fly over
MAVLink just as well:

* velocity level, every task: a potential field. Attraction ``k_goal * (goal - pos)`` (saturated at the speed
  limit) plus the goal's velocity; repulsion from neighbours within ``r_agent`` and obstacles / range-finder
  hits within ``r_obstacle``, growing linearly as they get closer, with a clockwise swirl so symmetric
  encounters (swap) turn into a roundabout instead of a deadlock. With no neighbours or obstacles it is the
  P controller "PID go-to-goal" of the seeds (the autopilot's velocity loop does the rest).
* attitude level (hover, goto): a PID position controller -> desired acceleration -> roll, pitch, thrust.
* motor level (hover, goto): the same PID plus a geometric attitude controller and the nominal mixer, i.e. a
  PID autopilot written on the policy's own inputs (it sees what the policy sees, nothing of the truth).
  These two keep an integral per (env, agent): they are callables with ``reset(done_mask)``.

``evaluate(task, policy_fn, episodes, seed)`` runs episodes in a `SwarmVecEnv` (each slot runs a fixed share of
the episodes, so short episodes do not crowd out long ones) and reports success rate, collisions, closest
approach and time to goal.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from frames import RANGE_DIRECTIONS_FLU, rotate_xy, yaw_from_matrix
from rl_agents.envs.core import SwarmCore
from rl_agents.runtime.observations import ObservationSpec
from rl_agents.tasks.base import FieldGains
from sitl.vehicle_model import GRAVITY_M_S2
from sitl.world import PACKED_WORLD_VEHICLES

__all__ = ["FieldGains", "PolicyFn", "PositionPID", "actor_policy", "attitude_pid_policy", "evaluate",
           "motor_pid_policy", "potential_field_policy", "scripted_policy", "summarize"]

PolicyFn = Callable[[np.ndarray], np.ndarray]
RANGE_DIRS = RANGE_DIRECTIONS_FLU[:4, :2]   # front, back, left, right (body FLU, horizontal)


def _parse(spec: ObservationSpec, obs: np.ndarray) -> dict[str, np.ndarray]:
    sl = spec.slices()
    return {name: obs[..., s] for name, s in sl.items()}


def _goal_vector(spec: ObservationSpec, f: dict[str, np.ndarray]) -> np.ndarray:
    c, d = spec.config, spec.config.dims
    if "goal" not in f:
        return np.zeros(f["vel"].shape[:-1] + (d,))
    g = f["goal"]
    if c.goal == "polar":
        dist = g[..., 0] * c.pos_scale_m
        return np.stack([dist * g[..., 2], dist * g[..., 1]], axis=-1)
    return g * c.pos_scale_m


def _push(rel: np.ndarray, mask: np.ndarray, radius: float, gain: float, g: FieldGains) -> np.ndarray:
    """Repulsion (..., D) from points at rel (..., K, D) (mask (..., K)): linear in closeness, with swirl."""
    d = np.linalg.norm(rel, axis=-1)
    strength = gain * np.clip((radius - d) / (radius - g.min_d), 0.0, 1.0) * mask
    away = -rel / np.maximum(d, 1e-6)[..., None]
    tangent = np.zeros_like(away)
    tangent[..., 0], tangent[..., 1] = away[..., 1], -away[..., 0]      # clockwise seen from above
    return ((away + g.swirl * tangent) * strength[..., None]).sum(-2)


def _brake(v: np.ndarray, rel: np.ndarray, mask: np.ndarray, g: FieldGains) -> np.ndarray:
    """Cap the velocity component toward each masked point so the vehicle can stop `stop_m` short of it."""
    d = np.linalg.norm(rel, axis=-1)
    n = rel / np.maximum(d, 1e-6)[..., None]
    allow = np.sqrt(2.0 * g.brake_m_s2 * np.maximum(d - g.stop_m, 0.0))
    for k in range(rel.shape[-2]):
        toward = np.einsum("...d,...d->...", v, n[..., k, :])
        excess = np.maximum(toward - allow[..., k], 0.0) * mask[..., k]
        v = v - excess[..., None] * n[..., k, :]
    return v


def potential_field_policy(core: SwarmCore, gains: FieldGains | None = None) -> PolicyFn:
    """Velocity-level potential field on the observations of `core`'s task."""
    g = gains or FieldGains()
    spec, o = core.obs_spec, core.o
    c, d = spec.config, spec.config.dims
    vmax = np.array([o.max_speed_m_s, o.max_speed_m_s, o.max_climb_m_s])[:d]

    def policy(obs: np.ndarray) -> np.ndarray:
        f = _parse(spec, obs)
        v = g.k_goal * _goal_vector(spec, f)
        n = np.linalg.norm(v[..., :2], axis=-1, keepdims=True)
        v[..., :2] *= np.minimum(1.0, o.max_speed_m_s / np.maximum(n, 1e-9))
        if "goal_vel" in f:
            v = v + f["goal_vel"] * c.vel_scale_m_s
        if "neighbors" in f:
            nb = f["neighbors"].reshape(obs.shape[:-1] + (c.k_neighbors, 2 * d + 1))
            v = v + _push(nb[..., :d] * c.pos_scale_m, nb[..., -1], g.r_agent, g.k_agent, g)
        if "obstacles" in f:
            ob = f["obstacles"].reshape(obs.shape[:-1] + (c.k_obstacles, d + 1))
            rel, mask = ob[..., :d] * c.pos_scale_m, ob[..., -1]
            v = _brake(v + _push(rel, mask, g.r_obstacle, g.k_obstacle, g), rel, mask, g)
        if "ranges" in f:
            r = f["ranges"][..., :4] * c.range_max_m
            rel = np.zeros(r.shape + (d,))
            dirs = np.broadcast_to(RANGE_DIRS, r.shape + (2,))
            if "heading_sin" in c.extra_names:     # rays turn with the body: rotate them into the world frame
                k = c.extra_names.index("heading_sin")
                dirs = rotate_xy(dirs, np.arctan2(f["extra"][..., k], f["extra"][..., k + 1])[..., None])
            rel[..., :2] = dirs * r[..., None]
            mask = (r < 0.999 * c.range_max_m).astype(float)
            v = _brake(v + _push(rel, mask, g.r_obstacle, g.k_obstacle, g), rel, mask, g)
        return np.clip(v / vmax, -1.0, 1.0)

    return policy


class PositionPID:
    """Position PID on the observations: goal error -> desired world acceleration (m/s^2), per (env, agent).

    Stateful (the integral); `reset(mask)` clears the rows of finished episodes (``evaluate`` calls it).
    """

    def __init__(self, spec: ObservationSpec, dt: float, kp: float = 4.0, kd: float = 3.0, ki: float = 2.0,
                 i_max: float = 1.0) -> None:
        self.spec, self.dt, self.kp, self.kd, self.ki, self.i_max = spec, dt, kp, kd, ki, i_max
        self.integral: np.ndarray | None = None

    def reset(self, mask: np.ndarray | None = None) -> None:
        if self.integral is not None:
            if mask is None:
                self.integral[:] = 0.0
            else:
                self.integral[np.asarray(mask, dtype=bool)] = 0.0

    def __call__(self, f: dict[str, np.ndarray]) -> np.ndarray:
        err = _goal_vector(self.spec, f)
        if self.integral is None or self.integral.shape != err.shape:
            self.integral = np.zeros_like(err)
        self.integral = np.clip(self.integral + err * self.dt, -self.i_max, self.i_max)
        acc = self.kp * err + self.ki * self.integral - self.kd * f["vel"] * self.spec.config.vel_scale_m_s
        n = np.linalg.norm(acc[..., :2], axis=-1, keepdims=True)
        acc[..., :2] *= np.minimum(1.0, 4.0 / np.maximum(n, 1e-9))
        acc[..., 2] = np.clip(acc[..., 2], -4.0, 4.0)
        return acc


class _Stateful:
    """A policy function with a `reset(mask)` for its controller memory."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], pid: PositionPID) -> None:
        self.fn, self.pid = fn, pid

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.fn(obs)

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.pid.reset(mask)


def attitude_pid_policy(core: SwarmCore) -> PolicyFn:
    """Attitude-level PID position controller for hover/goto."""
    spec, cfg = core.obs_spec, core.sim.cfg
    pid = PositionPID(spec, core.dt)

    def policy(obs: np.ndarray) -> np.ndarray:
        f = _parse(spec, obs)
        rot = f["attitude"].reshape(obs.shape[:-1] + (3, 3))
        yaw = yaw_from_matrix(rot)
        acc = pid(f)
        fx, fy, fz = acc[..., 0], acc[..., 1], acc[..., 2] + GRAVITY_M_S2
        cy, sy = np.cos(yaw), np.sin(yaw)
        fwd, left = cy * fx + sy * fy, -sy * fx + cy * fy
        pitch = np.arctan2(fwd, fz)
        roll = np.arctan2(-left, np.hypot(fwd, fz))
        ratio = np.sqrt(fx * fx + fy * fy + fz * fz) / GRAVITY_M_S2
        a_thrust = np.where(ratio >= 1.0, (ratio - 1.0) / (cfg.max_thrust_ratio - 1.0), ratio - 1.0)
        yaw_rate = np.clip(-2.0 * yaw / cfg.max_yaw_rate_rad_s, -1, 1)
        out = np.stack([roll / cfg.max_tilt_rad, pitch / cfg.max_tilt_rad, yaw_rate, a_thrust], axis=-1)
        return np.clip(out, -1.0, 1.0)

    return _Stateful(policy, pid)


def motor_pid_policy(core: SwarmCore, k_att: float = 120.0, k_rate: float = 14.0) -> PolicyFn:
    """Motor-level PID position + geometric attitude controller, mixed with the nominal airframe."""
    from sitl_runner.swarm import airframe_from_model
    spec, m = core.obs_spec, core.sim.model
    af = airframe_from_model(m)
    mix_inv = np.linalg.inv(af.mixer_matrix())
    inertia = np.asarray(m.inertia_kg_m2)
    rotor_max = m.kf_n_per_rpm2 * m.max_rpm ** 2
    h = core.hover_nominal
    c = spec.config
    pid = PositionPID(spec, core.dt)

    def policy(obs: np.ndarray) -> np.ndarray:
        f = _parse(spec, obs)
        rot = f["attitude"].reshape(obs.shape[:-1] + (3, 3))
        rates = f["body_rates"] * c.rate_scale_rad_s
        acc = pid(f)
        force = m.mass_kg * (acc + np.array([0.0, 0.0, GRAVITY_M_S2]))
        b3 = force / np.linalg.norm(force, axis=-1, keepdims=True)
        c1 = np.zeros_like(b3)
        c1[..., 0] = 1.0                                      # hold yaw 0
        b2 = np.cross(b3, c1)
        b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
        b1 = np.cross(b2, b3)
        rd = np.stack([b1, b2, b3], axis=-1)
        err = np.swapaxes(rd, -1, -2) @ rot - np.swapaxes(rot, -1, -2) @ rd
        e_r = 0.5 * np.stack([err[..., 2, 1], err[..., 0, 2], err[..., 1, 0]], axis=-1)
        torque = inertia * (-k_att * e_r - k_rate * rates)
        thrust = np.einsum("...i,...i->...", force, rot[..., :, 2])
        wrench = np.concatenate([thrust[..., None], torque], axis=-1)
        rotor = np.clip(np.einsum("ij,...j->...i", mix_inv, wrench), 0.0, rotor_max)
        frac = np.sqrt(rotor / m.kf_n_per_rpm2) / m.max_rpm
        return np.clip(np.where(frac >= h, (frac - h) / (1.0 - h), frac / h - 1.0), -1.0, 1.0)

    return _Stateful(policy, pid)


def scripted_policy(core: SwarmCore) -> PolicyFn:
    """The task's scripted baseline at the env's action level (velocity: with the task's `baseline_gains`)."""
    level = core.o.action_level
    if level == "attitude":
        return attitude_pid_policy(core)
    if level == "motor":
        return motor_pid_policy(core)
    return potential_field_policy(core, core.task.baseline_gains)


def actor_policy(actor: Any, deterministic: bool = True) -> PolicyFn:
    """A policy_fn from a MAPPO `Actor` (torch imported lazily): mean action by default."""
    import torch

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return actor.act(torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)),
                             deterministic=deterministic)[0].numpy()

    return policy


# ---- evaluation ---------------------------------------------------------------------------------------------
def summarize(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate metrics over episode dicts (as in `infos[e]["episode"]`)."""
    n = len(episodes)
    if n == 0:
        return {"episodes": 0}
    seps = [e["min_separation_m"] for e in episodes if math.isfinite(e["min_separation_m"])]
    ttg = [e["time_to_goal_s"] for e in episodes if e["success"] and math.isfinite(e["time_to_goal_s"])]
    out: dict[str, Any] = {
        "episodes": n,
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "collision_episodes": int(sum(e["collisions"] > 0 for e in episodes)),
        "collisions": int(sum(e["collisions"] for e in episodes)),
        "out_of_bounds": int(sum(e["out_of_bounds"] for e in episodes)),
        "min_separation_m": float(np.min(seps)) if seps else math.inf,
        "mean_min_separation_m": float(np.mean(seps)) if seps else math.inf,
        "time_to_goal_s": float(np.mean(ttg)) if ttg else math.nan,
        "mean_return": float(np.mean([e["return"] for e in episodes])),
        "mean_length": float(np.mean([e["length"] for e in episodes])),
    }
    jerk = [e["setpoint_jerk"] for e in episodes if math.isfinite(e.get("setpoint_jerk", math.nan))]
    if jerk:   # mean |change of the velocity setpoint| per policy tick (m/s), velocity-level tasks
        out["setpoint_jerk"] = float(np.mean(jerk))
    if any(e.get("guard_steps", 0) for e in episodes):   # agent-steps whose command the safety guard changed
        out["guard_steps_per_episode"] = float(np.mean([e.get("guard_steps", 0) for e in episodes]))
    if "tracking_error_m" in episodes[0]:
        out["tracking_error_m"] = float(np.mean([e["tracking_error_m"] for e in episodes]))
    return out


def evaluate(task: str, policy_fn: PolicyFn | str | None = "baseline", episodes: int = 100, seed: int = 0,
             num_envs: int = 8, **options: Any) -> dict[str, Any]:
    """Run `episodes` episodes of `task` (options as for `make_vec_env`) and summarise them.

    `policy_fn` maps observations (E, A, obs_dim) to actions (E, A, act_dim) in [-1, 1]; "baseline" or None uses
    `scripted_policy`. If it has a ``reset(done_mask)`` method, that is called with the envs that just finished.
    The result holds the metrics of `summarize` plus "episode_list".
    """
    from rl_agents.registry import make_options, make_vec_env, resolve_task
    cls = resolve_task(task)
    per_env = make_options(cls, **options).n_agents + cls.n_npcs
    num_envs = max(1, min(num_envs, episodes, PACKED_WORLD_VEHICLES // per_env))
    env = make_vec_env(task, num_envs=num_envs, seed=seed, **options)
    try:
        policy = scripted_policy(env.core) if policy_fn in (None, "baseline") else policy_fn
        if not callable(policy):
            raise ValueError(f"policy_fn must be callable or 'baseline', got {policy_fn!r}")
        quota = [episodes // num_envs + (1 if e < episodes % num_envs else 0) for e in range(num_envs)]
        per_slot: list[list[dict[str, Any]]] = [[] for _ in range(num_envs)]
        obs, _, _ = env.reset(seed)
        while any(len(per_slot[e]) < quota[e] for e in range(num_envs)):
            obs, _, _, dones, _, _, infos = env.step(policy(obs))
            if dones.any() and hasattr(policy, "reset"):
                policy.reset(dones)
            for e in np.flatnonzero(dones):
                if len(per_slot[e]) < quota[e]:
                    per_slot[e].append(infos[e]["episode"])
    finally:
        env.close()
    eps = [ep for slot in per_slot for ep in slot]
    return {"task": env.task_name, "seed": seed, **summarize(eps), "episode_list": eps}
