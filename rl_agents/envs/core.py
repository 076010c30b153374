"""`SwarmCore`: the multi-agent episode engine over E packed slots, shared by every env wrapper.

Per policy step: actions in [-1, 1] -> setpoints (velocity / attitude / motor level) -> `ticks_per_step`
physics ticks -> deaths (contact with anything, out of the task's arena, tilt past 85 degrees) -> rewards ->
holds, success, termination, timeout -> observations (from the estimator's view: `sitl.sensors` noise) and the
global state (truth) for the centralised critic. Dead agents are parked; their observations are zeros and
alive = False (death masking). Slots never auto-reset here; wrappers decide (`SwarmVecEnv` does).

Global state (E, state_dim), truth: per agent [pos / pos_scale (3), vel / vel_scale (3), goal - pos (3, scaled and
clipped like the observation), alive (1)] (zeros for dead agents), per scripted vehicle [pos, vel] (6), the
task's extras (e.g. obstacle centres, waypoint progress), and the elapsed fraction of the episode (1).

Action levels (``act_dim``), a in [-1, 1]:

* velocity (D = 3, or 2 at fixed altitude): setpoint a * (max_speed, max_speed, max_climb) m/s ENU, horizontal
  norm clipped to max_speed by the autopilot; fixed-altitude tasks hold their altitude in z.
* attitude (4): roll, pitch = a * 30 deg (pitch > 0 accelerates forward, roll > 0 to the right), yaw rate =
  a * 90 deg/s, collective thrust / weight = 1 + a (a < 0) or 1 + a (max_thrust_ratio - 1) (a >= 0).
* motor (4): each rotor's command = h (1 + a) for a < 0, h + a (1 - h) for a >= 0, h = nominal hover fraction;
  rotor order front-left, back-left, back-right, front-right.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from rl_agents.envs.sim import PackedSim, SimConfig
from rl_agents.errors import OptionError
from rl_agents.runtime.observations import ObservationSpec, build_observations
from rl_agents.runtime.safety import guard_velocities
from rl_agents.tasks.base import LEVEL_POLICY_HZ, REFERENCE_DT, SENSOR_NOISE, StepContext, Task, TaskOptions
from sitl.world import MAX_VEHICLES

FLIP_COS = math.cos(math.radians(85.0))
STATE_PER_AGENT = 10


class SwarmCore:
    """E independent episodes of one task, stepped together."""

    def __init__(self, task_cls: type[Task[Any]], options: TaskOptions, n_slots: int = 1, seed: int = 0) -> None:
        if options.action_level not in LEVEL_POLICY_HZ:
            raise OptionError(f"action_level must be one of {', '.join(LEVEL_POLICY_HZ)}, got {options.action_level!r}")
        policy_hz = float(options.policy_hz or min(LEVEL_POLICY_HZ[options.action_level], options.physics_hz))
        self.o = o = task_cls.resolve(options.replace(policy_hz=policy_hz))
        _validate(task_cls, o, n_slots)
        self.task = task = task_cls(o, n_slots)
        self.E, self.A, self.V = n_slots, task.A, task.V
        lo, hi = task.arena()
        cfg = task.obs_config()
        spacing = float(np.max(hi - lo)) + 30.0
        self.sim = PackedSim(SimConfig(
            n_slots=n_slots, n_agents=self.A, n_npcs=task.n_npcs, physics_hz=o.physics_hz, policy_hz=policy_hz,
            level=o.action_level, model=o.model, sensor_preset=o.sensor_noise, obstacles=task.obstacles(),
            slot_spacing_m=spacing, max_speed_m_s=o.max_speed_m_s, max_climb_m_s=o.max_climb_m_s, seed=seed,
            range_finders=task.reads_ranges or cfg.n_ranges > 0))
        self.dt = 1.0 / policy_hz
        self.max_steps = int(round(o.episode_s * policy_hz))
        if o.action_level != "velocity":
            cfg = dataclasses.replace(cfg, attitude=True, body_rates=True)
        self.obs_spec = ObservationSpec.from_config(cfg)
        self.obs_dim = self.obs_spec.size
        self.act_dim = task.dims if o.action_level == "velocity" else 4
        if task.critic_state == "agents":     # per agent [obs, alive], then the episode's elapsed fraction
            self.state_dim = self.A * (self.obs_dim + 1) + 1
        else:
            self.state_dim = STATE_PER_AGENT * self.A + 6 * task.n_npcs + task.state_extra_dim() + 1
        self.rng = np.random.default_rng(seed)
        self.hover_nominal = self.sim.model.hover_rpm / self.sim.model.max_rpm
        self.arena_lo, self.arena_hi = lo, hi
        e, a = self.E, self.A
        self.alive = np.ones((e, a), dtype=bool)
        self.active = np.ones((e, a), dtype=bool)   # agents flying this episode (tasks may park some at reset)
        self.t = np.zeros(e)
        self.steps = np.zeros(e, dtype=np.int64)
        self.ep_return = np.zeros((e, a))
        self.hold = np.zeros((e, a))
        self.collisions = np.zeros(e, dtype=np.int64)
        self.out_of_bounds = np.zeros(e, dtype=np.int64)
        self.flips = np.zeros(e, dtype=np.int64)
        self.time_to_goal = np.full(e, np.nan)
        self.jerk_sum = np.zeros(e)                 # velocity level: sum over live agents and steps of |dv setpoint|
        self.jerk_n = np.zeros(e)
        self.guard_steps = np.zeros(e, dtype=np.int64)   # agent-steps whose command the safety guard changed
        self._last_setpoint = np.zeros((e, a, 3))
        self._ctx: StepContext | None = None
        self.sim.motor_noise[:] = o.motor_noise
        if o.wind_m_s > 0 or o.gust_m_s > 0:
            ang = np.random.default_rng([seed, 11]).uniform(-math.pi, math.pi)
            self.sim.set_wind(np.array([math.cos(ang), math.sin(ang), 0.0]) * o.wind_m_s, o.gust_m_s)

    def action_spec(self) -> dict[str, Any]:
        """What an action means (level, size, rate, scales): checkpoints carry it next to the observation spec."""
        c = self.sim.cfg
        spec: dict[str, Any] = {"level": self.o.action_level, "dim": self.act_dim, "policy_hz": self.o.policy_hz}
        if self.o.action_level == "velocity":
            spec.update(max_speed_m_s=self.o.max_speed_m_s, max_climb_m_s=self.o.max_climb_m_s)
        elif self.o.action_level == "attitude":
            spec.update(max_tilt_rad=c.max_tilt_rad, max_yaw_rate_rad_s=c.max_yaw_rate_rad_s,
                        max_thrust_ratio=c.max_thrust_ratio)
        else:
            spec.update(hover_fraction=self.hover_nominal)
        return spec

    def check_action_spec(self, other: dict[str, Any], what: str = "checkpoint") -> None:
        """Raise ValueError naming both when `other` (e.g. a checkpoint's action spec) differs from this env's."""
        mine = self.action_spec()
        if dict(other) != mine:
            raise ValueError(f"action spec mismatch: {what} has {dict(other)}, task has {mine}")

    # ---- resets -------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Start a new episode in every slot. A seed restarts the random streams and the world clock."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self.sim.reseed(seed)
        self.reset_slots(np.arange(self.E))
        return self.observe()

    def reset_slots(self, slots: np.ndarray) -> None:
        o, task, sim = self.o, self.task, self.sim
        for e in np.atleast_1d(slots):
            e = int(e)
            if o.domain_randomization:
                self._randomise(e)
            init = task.reset_slot(e, self.rng)
            if init.obstacle_centres is not None:
                sim.set_obstacles(e, init.obstacle_centres)
            sim.place(e, init.pos, init.yaw, init.vel, init.rpy, refresh=False)
            if task.fixed_altitude_m is not None:
                sim.alt_hold[sim.rows(e)] = init.pos[:, 2]
            self.active[e] = True if init.active is None else np.asarray(init.active, dtype=bool)
            if not self.active[e].all():
                sim.park(e, np.flatnonzero(~self.active[e]), refresh=False)
            self.alive[e] = self.active[e]
            self.t[e], self.steps[e] = 0.0, 0
            self.ep_return[e] = 0.0
            self.hold[e] = 0.0
            self.collisions[e] = self.out_of_bounds[e] = self.flips[e] = 0
            self.time_to_goal[e] = np.nan
            self.jerk_sum[e] = self.jerk_n[e] = 0.0
            self.guard_steps[e] = 0
            self._last_setpoint[e] = 0.0
        sim.refresh()
        self._ctx = self._context(np.zeros((self.E, self.A, self.act_dim)))

    def _randomise(self, e: int) -> None:
        o, sim, rng = self.o, self.sim, self.rng
        models = []
        for _ in range(self.V):
            motor = rng.uniform(1 - o.dr_motor_frac, 1 + o.dr_motor_frac)
            models.append(sim.model.scaled(rng.uniform(1 - o.dr_mass_frac, 1 + o.dr_mass_frac), motor, motor))
        sim.set_models(e, models)
        sim.motor_noise[e] = max(o.motor_noise, rng.uniform(0.0, o.dr_motor_noise))
        if e == 0:
            ang = rng.uniform(-math.pi, math.pi)
            speed = max(o.wind_m_s, rng.uniform(0.0, o.dr_wind_m_s))
            sim.set_wind(np.array([math.cos(ang), math.sin(ang), 0.0]) * speed, max(o.gust_m_s, 0.1 * speed))

    # ---- stepping -------------------------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, list[dict[str, Any]]]:
        """One policy step of every slot: (obs, state, rewards, terminated, truncated, alive, infos)."""
        o, task, sim = self.o, self.task, self.sim
        a = np.clip(np.nan_to_num(np.asarray(actions, dtype=float).reshape(self.E, self.A, self.act_dim)), -1, 1)
        a = a * self.alive[..., None]
        self._command(a)
        events = sim.run()
        self.t += self.dt
        self.steps += 1
        task.advance(self.t)
        ctx = self._context(a)
        alive_before = self.alive.copy()
        hit = np.zeros((self.E, self.V), dtype=bool)
        for ev in events:
            hit[divmod(ev.vehicle, self.V)] = True
            if ev.kind == "vehicle" and ev.other is not None:
                hit[divmod(ev.other, self.V)] = True
        hit = hit[:, :self.A] & alive_before
        p_agents = ctx.pos[:, :self.A]
        out = alive_before & ~hit & ((p_agents < self.arena_lo) | (p_agents > self.arena_hi)).any(-1)
        flip = alive_before & ~hit & ~out & (ctx.rot[:, :self.A, 2, 2] < FLIP_COS)
        dead = hit | out | flip
        self.collisions += hit.sum(1)
        self.out_of_bounds += out.sum(1)
        self.flips += flip.sum(1)
        r_task, at_goal = task.reward(ctx)
        rewards = r_task - o.collision_penalty * dead
        if self.V > 1:
            rewards -= o.proximity_penalty * self._proximity(ctx) * (self.dt / REFERENCE_DT)
        self.alive = alive_before & ~dead
        if dead.any():
            for e in np.flatnonzero(dead.any(1)):
                sim.park(int(e), np.flatnonzero(dead[e]), refresh=False)
            sim.refresh()
        self.hold = np.where(at_goal & self.alive, self.hold + self.dt, 0.0)
        idle = ~self.active                      # agents parked for the whole episode count as there
        all_there = ((at_goal & self.alive) | idle).all(1)
        first = all_there & np.isnan(self.time_to_goal)
        self.time_to_goal[first] = self.t[first]
        completed = np.asarray((self.alive | idle).all(1) & (at_goal | idle).all(1)
                               & ((self.hold >= task.hold_s - 1e-9) | idle).all(1))
        terminated = np.asarray(~self.alive.any(1))
        if task.terminate_on_success:
            terminated |= completed
        truncated = (self.steps >= self.max_steps) & ~terminated
        done = terminated | truncated
        success = np.zeros(self.E, dtype=bool)
        for e in np.flatnonzero(done):
            success[e] = self._clean(int(e)) and task.task_success(int(e), bool(completed[e]))
        rewards = rewards + o.success_bonus * (success[:, None] & self.alive)
        rewards = np.where(alive_before, rewards, 0.0).astype(np.float32)
        self.ep_return += rewards
        self._ctx = ctx
        infos: list[dict[str, Any]] = [{} for _ in range(self.E)]
        for e in np.flatnonzero(done):
            infos[e] = {"episode": self._episode(int(e), bool(success[e]))}
        obs, state, alive = self.observe()
        return obs, state, rewards, terminated, truncated, alive, infos

    def _track_jerk(self, setpoint: np.ndarray) -> None:
        """Accumulate |change of the flown velocity setpoint| (m/s, after the safety guard) per policy step of live
        agents, from the second step."""
        step = np.linalg.norm(setpoint - self._last_setpoint, axis=-1)
        self._last_setpoint = setpoint.copy()
        counted = self.alive & (self.steps > 0)[:, None]
        self.jerk_sum += np.where(counted, step, 0.0).sum(1)
        self.jerk_n += counted.sum(1)

    def _command(self, a: np.ndarray) -> None:
        o, sim, task = self.o, self.sim, self.task
        if o.action_level == "velocity":
            vel = np.zeros((self.E, self.V, 3))
            scale = np.array([o.max_speed_m_s, o.max_speed_m_s, o.max_climb_m_s])[:task.dims]
            vel[:, :self.A, :task.dims] = a * scale
            if task.n_npcs and self._ctx is not None:
                vel[:, self.A:] = task.npc_velocity(self._ctx)
            if o.safety_guard and self._ctx is not None:
                vel[:, :self.A] = self._guard(vel)
            self._track_jerk(vel[:, :self.A])
            sim.command_velocity(vel, yaw=task.velocity_yaw(self._ctx, vel))
        elif o.action_level == "attitude":
            tilt, yaw_rate, tmax = sim.cfg.max_tilt_rad, sim.cfg.max_yaw_rate_rad_s, sim.cfg.max_thrust_ratio
            thrust = np.where(a[..., 3] >= 0, 1.0 + a[..., 3] * (tmax - 1.0), 1.0 + a[..., 3])
            sim.command_attitude(a[..., 0] * tilt, a[..., 1] * tilt, a[..., 2] * yaw_rate, thrust)
        else:
            h = self.hover_nominal
            sim.command_motors(np.where(a >= 0, h + a * (1.0 - h), h * (1.0 + a)))

    def _guard(self, vel: np.ndarray) -> np.ndarray:
        """The agents' velocity commands through the safety guard the planner applies over MAVLink
        (`rl_agents.runtime.safety`), from the true state; counts the steps it changed a command."""
        ctx, o = self._ctx, self.o
        assert ctx is not None
        alive = np.concatenate([self.alive, np.ones((self.E, self.V - self.A), dtype=bool)], axis=1)
        g = guard_velocities(vel[:, :self.A], ctx.pos, ctx.vel, alive, max_speed_m_s=o.max_speed_m_s,
                             max_climb_m_s=o.max_climb_m_s, latency_s=self.dt, obstacles=self.task.obstacle_rows,
                             arena=(self.arena_lo, self.arena_hi))
        self.guard_steps += (g.separation | g.obstacle | g.fence).sum(1)
        return g.vel

    def _context(self, actions: np.ndarray) -> StepContext:
        sim = self.sim
        return StepContext(pos=sim.true_pos(), vel=sim.true_vel(), rot=sim.true_rot().copy(),
                           rates=sim.true_rates(), alive=self.alive.copy(),
                           t=self.t.copy(), dt=self.dt, actions=actions, ranges=sim.ranges().copy())

    def _proximity(self, ctx: StepContext) -> np.ndarray:
        o = self.o
        active = self.sim.active.reshape(self.E, self.V)
        diff = ctx.pos[:, :self.A, None, :] - ctx.pos[:, None, :, :]
        d = np.linalg.norm(diff, axis=-1)
        d[:, np.arange(self.A), np.arange(self.A)] = np.inf
        d = np.where(active[:, None, :], d, np.inf).min(-1)
        return np.clip((o.safe_distance_m - d) / max(o.safe_distance_m - 0.15, 1e-6), 0.0, 1.0)

    def _clean(self, e: int) -> bool:
        sep_ok = self.V < 2 or self.sim.min_sep[e] >= self.o.min_separation_m
        return bool(self.collisions[e] == 0 and self.out_of_bounds[e] == 0 and self.flips[e] == 0 and sep_ok)

    def _episode(self, e: int, success: bool) -> dict[str, Any]:
        return {
            "return": float(self.ep_return[e][self.active[e]].mean()), "length": int(self.steps[e]),
            "success": success, "agents": int(self.active[e].sum()),
            "collisions": int(self.collisions[e]), "out_of_bounds": int(self.out_of_bounds[e]),
            "flips": int(self.flips[e]), "deaths": int((self.active[e] & ~self.alive[e]).sum()),
            "min_separation_m": float(self.sim.min_sep[e]), "time_to_goal_s": float(self.time_to_goal[e]),
            "duration_s": float(self.t[e]),
            "setpoint_jerk": float(self.jerk_sum[e] / self.jerk_n[e]) if self.jerk_n[e] else math.nan,
            "guard_steps": int(self.guard_steps[e]),
            **self.task.episode_metrics(e),
        }

    # ---- observations and state ----------------------------------------------------------------------------
    def observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(obs (E, A, obs_dim) f32, state (E, state_dim) f32, alive (E, A)) of the current step."""
        sim, task, ctx = self.sim, self.task, self._ctx
        assert ctx is not None
        spec = self.obs_spec
        cfg = spec.config
        pos, vel = sim.est_pos(), sim.est_vel()
        p_npc = self.V - self.A
        goal = np.concatenate([task.goal, pos[:, self.A:]], axis=1) if p_npc else task.goal
        goal_vel = np.concatenate([task.goal_vel, vel[:, self.A:]], axis=1) if p_npc else task.goal_vel
        alive_all = np.concatenate([self.alive, np.ones((self.E, p_npc), dtype=bool)], axis=1)
        extra = task.extra_obs(ctx)
        if extra is not None and p_npc:
            extra = np.concatenate([extra, np.zeros((self.E, p_npc, extra.shape[-1]))], axis=1)
        needs_att = cfg.attitude or cfg.body_rates
        obs = build_observations(spec, pos, vel, goal=goal, goal_vel=goal_vel,
                                 rot=sim.est_rot() if needs_att else None,
                                 body_rates=sim.est_rates() if needs_att else None, alive=alive_all,
                                 ranges=sim.ranges()[..., :4] if cfg.n_ranges else None,
                                 obstacles=task.obstacle_rows if cfg.k_obstacles else None, extra=extra)[:, :self.A]
        obs *= self.alive[..., None]
        if task.critic_state == "agents":
            rows = np.concatenate([obs, self.alive[..., None].astype(np.float32)], axis=-1).reshape(self.E, -1)
            frac = (self.steps / self.max_steps)[:, None].astype(np.float32)
            return obs, np.concatenate([rows, frac], axis=1), self.alive.copy()
        return obs, self._state(ctx), self.alive.copy()

    def _state(self, ctx: StepContext) -> np.ndarray:
        cfg, task = self.obs_spec.config, self.task
        s = cfg.pos_scale_m
        pos, vel = ctx.pos, ctx.vel
        rel = (task.goal - pos[:, :self.A]) / s
        n = np.linalg.norm(rel, axis=-1, keepdims=True)
        rel = rel * np.minimum(1.0, cfg.goal_clip / np.maximum(n, 1e-12))
        live = self.alive[..., None]
        agents = np.concatenate([pos[:, :self.A] / s * live, vel[:, :self.A] / cfg.vel_scale_m_s * live, rel * live,
                                 live.astype(float)], axis=-1).reshape(self.E, -1)
        npcs = np.concatenate([pos[:, self.A:] / s, vel[:, self.A:] / cfg.vel_scale_m_s], axis=-1).reshape(self.E, -1)
        frac = (self.steps / self.max_steps)[:, None]
        return np.concatenate([agents, npcs, task.state_extra(ctx), frac], axis=1).astype(np.float32)

    def close(self) -> None:
        self.sim.close()


def _validate(task: type[Task[Any]], o: TaskOptions, n_slots: int) -> None:
    if o.action_level not in task.levels:
        raise OptionError(f"task {task.name!r}: action_level must be one of {', '.join(task.levels)}, "
                         f"got {o.action_level!r}")
    if o.sensor_noise not in SENSOR_NOISE:
        raise OptionError(f"sensor_noise must be one of {', '.join(SENSOR_NOISE)}, got {o.sensor_noise!r}")
    if not task.multi_agent and o.n_agents != 1:
        raise OptionError(f"task {task.name!r} is single-agent: n_agents must be 1, got {o.n_agents}")
    if o.n_agents < 1:
        raise OptionError(f"n_agents must be >= 1, got {o.n_agents}")
    if n_slots < 1:
        raise OptionError(f"need at least one env, got {n_slots}")
    if n_slots * (o.n_agents + task.n_npcs) > MAX_VEHICLES:
        raise OptionError(f"{n_slots} envs x {o.n_agents + task.n_npcs} vehicles exceeds the world's {MAX_VEHICLES}; "
                         "use fewer envs per world (more worlds or processes)")
    for name in ("episode_s", "max_speed_m_s", "max_climb_m_s", "physics_hz", "policy_hz"):
        if not getattr(o, name) > 0:
            raise OptionError(f"{name} must be > 0, got {getattr(o, name)}")
    for name in ("motor_noise", "wind_m_s", "gust_m_s", "dr_mass_frac", "dr_motor_frac", "dr_motor_noise",
                 "dr_wind_m_s"):
        if getattr(o, name) < 0:
            raise OptionError(f"{name} must be >= 0, got {getattr(o, name)}")
