"""The cooperative planner: trained decentralised policies flying vehicles over MAVLink.

At every control tick (the policy's rate, on the vehicles' sim clock) it reads each vehicle's latest
`VehicleState`, builds every agent's observation with the same function the training environment uses
(`rl_agents.observations.build_observations`), runs the actor, and streams velocity setpoints. Between
policy and link sits a safety layer: stale telemetry makes that vehicle hold, a separation guard and a
geofence clamp override actions (counted and logged), and NaN or out-of-range actions never reach the wire.

Policies that see range finders get them from DISTANCE_SENSOR (asked for at 20 Hz; a vehicle without fresh
readings holds), and task-specific features and setpoint headings (source_seek's ``yaw_to_travel``) come from
the task's own `TaskFeatures` (the code the env runs), fed a `StepContext` built from telemetry (attitude from
ATTITUDE). Everything about the policy comes from the policy runtime (`rl_agents.runtime`): this process loads
no simulator.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil

from frames import euler_to_quat, quat_to_matrix
from ground_station.goals import GoalSource, StaticGoals
from ground_station.link import LinkError
from ground_station.station import GroundStation
from ground_station.vehicle import Vehicle
from rl_agents.runtime.features import StepContext, TaskFeatures
from rl_agents.runtime.meta import PolicyError
from rl_agents.runtime.observations import OBSTACLE_COLS, build_observations, obstacle_array
from rl_agents.runtime.policy import Policy
from rl_agents.runtime.tasks import task_features

RANGE_RATE_HZ = 20.0     # DISTANCE_SENSOR rate asked for when the policy sees range finders (the sim's rate)

log = logging.getLogger("swarm.planner")
ActFn = Callable[[np.ndarray], np.ndarray]


@dataclass
class SafetyConfig:
    stale_after_s: float = 0.5          # sim seconds without a position sample: that vehicle holds
    lost_after_s: float = 3.0           # sim seconds without a position sample: that vehicle has failed ...
    lost_after_wall_s: float = 1.0      # ... if none arrived in this many wall seconds either
    guard_distance_m: float = 0.3       # closer than this (plus braking distance) to another vehicle: no closing
    brake_accel_m_s2: float = 2.0       # the vehicles' horizontal braking (WPNAV_ACCEL)
    latency_s: float = 0.2              # telemetry age + one planner tick (the measured age is added to it)
    response_s: float = 0.3             # a stop command to the vehicle braking: measured, a vehicle at 1 m/s told
    #                                     to stop covers 0.55 m (0.3 s at speed, then 2 m/s^2)
    fence_lo_m: tuple[float, float, float] = (-20.0, -20.0, 0.3)
    fence_hi_m: tuple[float, float, float] = (20.0, 20.0, 6.0)
    altitude_gain: float = 1.0          # fixed-altitude tasks: vz = gain * (altitude - z)


@dataclass
class PlannerResult:
    success: bool
    reason: str
    duration_sim_s: float
    time_to_goal_s: float | None
    min_separation_m: float
    ticks: int
    overrides: dict[str, int] = field(default_factory=dict)
    failed: dict[int, str] = field(default_factory=dict)


class Planner:
    """Flies `vehicles` toward `goals` (A, 3 ENU) with `policy` (or any `act_fn` on observations)."""

    def __init__(self, gs: GroundStation, vehicles: list[Vehicle], policy: Policy, goals: np.ndarray | GoalSource,
                 obstacles: list | None = None, safety: SafetyConfig | None = None, on_failure: str = "continue",
                 act_fn: ActFn | None = None, others: list[Vehicle] | None = None) -> None:
        """`goals`: (A, 3) fixed ENU goals, or a `GoalSource` whose goals move (updated every tick). `obstacles`:
        the scenario's static obstacles (`obstacle_array` rows, or objects / dicts it reads). `others`: vehicles
        the policy sees as neighbours (and the separation guard keeps clear of) but does not fly, e.g. a leader."""
        if on_failure not in ("continue", "land_all"):
            raise ValueError(f"on_failure must be continue or land_all, got {on_failure!r}")
        self.gs, self.vehicles, self.policy = gs, vehicles, policy
        self.others = [v for v in (others or []) if v not in vehicles]
        if isinstance(goals, np.ndarray) or isinstance(goals, (list, tuple)):
            goals = StaticGoals(np.asarray(goals, dtype=float))
        self.source: GoalSource = goals
        # the goals before the start (a moving source's leader is not commanded until `run` starts it)
        self.goals, self.goal_vel = (np.asarray(g, dtype=float) for g in self.source.update(0.0))
        if self.goals.shape != (len(vehicles), 3):
            raise ValueError(f"goals must be shape ({len(vehicles)}, 3), got {self.goals.shape}")
        if obstacles is None or len(obstacles) == 0:
            self.obstacle_rows = np.zeros((0, OBSTACLE_COLS))     # no obstacles: every obstacle slot masked
        elif isinstance(obstacles, np.ndarray):
            self.obstacle_rows = np.asarray(obstacles, dtype=float)
        else:
            self.obstacle_rows = obstacle_array(obstacles)
        self.safety = safety or SafetyConfig()
        self.on_failure = on_failure
        self.act = act_fn or policy.act
        self.meta = policy.meta
        self.overrides: dict[str, int] = {"stale_hold": 0, "separation": 0, "fence": 0, "bad_action": 0}
        self.failed: dict[int, str] = {}
        self.min_sep = np.inf
        fields = {name for name, _ in policy.spec.fields}
        self.uses_ranges = "ranges" in fields
        self.uses_extra = "extra" in fields
        self.uses_goal_vel = "goal_vel" in fields
        if self.source.moving and not self.uses_goal_vel:
            log.warning("%s: the policy does not observe goal velocities; it will chase moving goals", policy.path)
        # the task's features compute its observation extras and setpoint headings from telemetry exactly as the
        # env does from the simulator (source_seek's yaw_to_travel)
        self.features: TaskFeatures = task_features(policy.meta, len(vehicles))
        if self.uses_extra and self.features.names() != policy.spec.config.extra_names:
            raise PolicyError(f"{policy.path}: the policy observes task extras {policy.spec.config.extra_names} "
                              f"that task {policy.task!r} does not compute from telemetry "
                              f"({self.features.names() or 'none'}): the planner cannot fly it")
        self._ctx: StepContext | None = None
        self._pos_all = np.zeros((len(vehicles) + len(self.others), 3))
        self._vel_all = np.zeros_like(self._pos_all)
        self._alive_all = np.ones(len(self._pos_all), dtype=bool)
        self._age_all = np.zeros(len(self._pos_all))    # sim seconds since each vehicle's position sample
        self._next_goal_event = -np.inf

    # ---- one tick -------------------------------------------------------------------------------
    def sim_now(self) -> float:
        return max(v.state.sim_time_s for v in self.vehicles + self.others)

    def _count(self, kind: str, sysid: int, detail: dict) -> None:
        self.overrides[kind] += 1
        self.gs.event("planner/override", {"kind": kind, "sysid": sysid, **detail})

    def observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(obs (A, D), pos, vel, fresh) of the flown vehicles from the latest telemetry; the others (not flown)
        are in every observation as neighbours."""
        now = self.sim_now()
        n = len(self.vehicles)
        seen = self.vehicles + self.others
        pos = np.array([v.state.pos_enu_m for v in seen])
        vel = np.array([v.state.vel_enu_m_s for v in seen])
        fresh = np.array([v.sysid not in self.failed and now - v.state.position_sim_s <= self.safety.stale_after_s
                          and np.all(np.isfinite(v.state.pos_enu_m)) for v in self.vehicles])
        alive = np.array([v.sysid not in self.failed for v in self.vehicles]
                         + [v.state.has_position and v.state.armed for v in self.others], dtype=bool)
        pos_clean = np.where(np.isfinite(pos), pos, 0.0)
        vel_clean = np.where(np.isfinite(vel), vel, 0.0)
        self._pos_all, self._vel_all, self._alive_all = pos_clean, vel_clean, alive
        self._age_all = np.array([now - v.state.position_sim_s for v in seen])
        ranges = extra = None
        if self.uses_ranges:
            raw = np.array([v.state.ranges_m for v in self.vehicles])
            fresh &= np.array([np.all(np.isfinite(v.state.ranges_m))
                               and now - v.state.ranges_sim_s <= self.safety.stale_after_s for v in self.vehicles])
            ranges = np.where(np.isfinite(raw), raw, self.policy.spec.config.range_max_m)
            ranges = np.concatenate([ranges, np.full((len(self.others), ranges.shape[1]),
                                                     self.policy.spec.config.range_max_m)])
        self._ctx = self._context(pos_clean[:n], vel_clean[:n], alive[:n],
                                  None if ranges is None else ranges[:n])
        if self.uses_extra:
            extra = self.features.extra_obs(self._ctx)
            if extra is not None and self.others:
                extra = np.concatenate([extra, np.zeros((1, len(self.others), extra.shape[-1]))], axis=1)
        goals = np.concatenate([self.goals, pos_clean[n:]])          # the others' goals are never used
        goal_vel = np.concatenate([self.goal_vel, vel_clean[n:]])
        obs = build_observations(self.policy.spec, pos_clean[None], vel_clean[None], goal=goals[None],
                                 goal_vel=goal_vel[None], alive=alive[None],
                                 ranges=None if ranges is None else ranges[None], extra=extra,
                                 obstacles=self.obstacle_rows[None])[0]
        return obs[:n], pos_clean[:n], vel_clean[:n], fresh

    def _context(self, pos: np.ndarray, vel: np.ndarray, alive: np.ndarray, ranges: np.ndarray | None) -> StepContext:
        """The task's view of one step (one env slot) from telemetry: attitude from ATTITUDE, ranges from
        DISTANCE_SENSOR."""
        n = len(self.vehicles)
        rpy = np.array([v.state.rpy_rad for v in self.vehicles])
        rpy = np.where(np.isfinite(rpy), rpy, 0.0)
        rot = quat_to_matrix(euler_to_quat(rpy[:, 0], rpy[:, 1], rpy[:, 2]))
        return StepContext(pos=pos[None], vel=vel[None], rot=rot[None], rates=np.zeros((1, n, 3)),
                           alive=alive[None], t=np.array([self.sim_now()]), dt=1.0 / self.policy.policy_hz,
                           actions=np.zeros((1, n, self.policy.act_dim)),
                           ranges=np.zeros((1, n, 6)) if ranges is None else ranges[None])

    def _on_collision_course(self, rel: np.ndarray, rel_vel: np.ndarray, age_s: float, both_brake: bool) -> bool:
        """Closest approach (constant velocities) nearer than the guard distance, and close enough in distance
        that the pair must start braking now to stop short of it: the distance they close while this tick's
        command reaches them (latency + `age_s` of the older position + the vehicles' response) and while braking
        (both, or only this one when the other is not flown), plus the guard distance."""
        s = self.safety
        w2 = float(rel_vel @ rel_vel)
        if w2 < 1e-6:
            return False
        t_cpa = -float(rel @ rel_vel) / w2
        if t_cpa <= 0.0 or float(np.linalg.norm(rel + rel_vel * t_cpa)) >= s.guard_distance_m:
            return False
        w = float(np.sqrt(w2))
        delay_s = s.latency_s + max(age_s, 0.0) + s.response_s
        braking_m = w2 / ((4.0 if both_brake else 2.0) * s.brake_accel_m_s2)
        return t_cpa * w < w * delay_s + braking_m + s.guard_distance_m

    def safe_velocity(self, i: int, v_cmd: np.ndarray, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Separation guard and geofence clamp on vehicle i's velocity command."""
        s, sysid = self.safety, self.vehicles[i].sysid
        out = v_cmd.copy()
        n = len(self.vehicles)
        pos_all = np.concatenate([pos, self._pos_all[n:]]) if self.others else pos
        vel_all = np.concatenate([vel, self._vel_all[n:]]) if self.others else vel
        seen = self.vehicles + self.others
        for j in range(len(seen)):
            if j == i or seen[j].sysid in self.failed or not self._alive_all[j]:
                continue
            rel = pos_all[j] - pos[i]
            d = float(np.linalg.norm(rel))
            if d < 1e-6:
                continue
            u = rel / d
            age_s = float(max(self._age_all[i], self._age_all[j]))
            if d < s.guard_distance_m or self._on_collision_course(rel, vel_all[j] - vel[i], age_s, j < n):
                closing = float(out @ u)
                if closing > 0:
                    out = out - closing * u - 0.3 * u         # stop closing, and ease apart
                    self._count("separation", sysid, {"other": seen[j].sysid, "distance_m": d})
                if j >= n:
                    out = self._off_the_path(out, pos[i] - pos_all[j], vel_all[j], sysid, seen[j].sysid, d)
        vmax, vz_max = self.meta.max_speed_m_s, self.meta.max_climb_m_s
        h = float(np.linalg.norm(out[:2]))
        if h > vmax:                                        # the same limits the autopilot applies in training
            out[:2] *= vmax / h
        out[2] = float(np.clip(out[2], -vz_max, vz_max))
        lo, hi = np.asarray(s.fence_lo_m), np.asarray(s.fence_hi_m)
        # where the vehicle would stop if it braked after the latency: the fence stops motion that would end
        # beyond it (1 s of travel, as before, kept the policies' dives to pass each other 0.5 m too high)
        ahead = pos[i] + out * s.latency_s + np.sign(out) * out * out / (2 * s.brake_accel_m_s2)
        outside = ((ahead < lo) & (out < 0)) | ((ahead > hi) & (out > 0))
        if outside.any():
            out[outside] = 0.0
            self._count("fence", sysid, {"axes": np.flatnonzero(outside).tolist()})
        return out

    def _off_the_path(self, out: np.ndarray, away: np.ndarray, other_vel: np.ndarray, sysid: int, other: int,
                      d: float) -> np.ndarray:
        """A vehicle the planner does not fly (a leader on its own mission) will not give way: move off its
        path, sideways to its horizontal velocity at full speed (a follower on a leader's track only eased
        apart at 0.3 m/s and came within 0.19 m)."""
        v = np.array([other_vel[0], other_vel[1], 0.0])
        speed = float(np.linalg.norm(v))
        if speed < 0.2:
            return out
        side = np.array([away[0], away[1], 0.0])
        side -= (side @ v) / (speed * speed) * v
        norm = float(np.linalg.norm(side))
        side = side / norm if norm > 1e-3 else np.array([-v[1], v[0], 0.0]) / speed
        along = float(out @ side)
        vmax = self.meta.max_speed_m_s
        if along < vmax:
            out = out + (vmax - along) * side
            self._count("separation", sysid, {"other": other, "distance_m": d, "off_path": True})
        return out

    def update_goals(self) -> None:
        """This tick's goals and goal velocities from the goal source (logged at 2 Hz when they move)."""
        now = self.sim_now()
        goals, goal_vel = self.source.update(now)
        self.goals, self.goal_vel = np.asarray(goals, dtype=float), np.asarray(goal_vel, dtype=float)
        if self.source.moving and now >= self._next_goal_event:
            self._next_goal_event = now + 0.5
            self.gs.event("planner/goals", {"goals": self.goals.round(3).tolist(),
                                            "goal_vel": self.goal_vel.round(3).tolist(), **self.source.log_fields()})

    def tick(self) -> None:
        self.update_goals()
        obs, pos, vel, fresh = self.observe()
        actions = np.asarray(self.act(obs), dtype=float)
        if actions.shape != (len(self.vehicles), self.policy.act_dim):
            raise ValueError(f"policy returned actions of shape {actions.shape}")
        bad = ~np.all(np.isfinite(actions), axis=1) | np.any(np.abs(actions) > 1.0 + 1e-6, axis=1)
        cmd = self.policy.velocity_enu(np.where(bad[:, None], 0.0, np.nan_to_num(actions)))
        alt = self.meta.fixed_altitude_m
        if alt is not None:
            cmd[:, 2] = self.safety.altitude_gain * (alt - pos[:, 2])
        seen = self.vehicles + self.others
        idx = [k for k, v in enumerate(seen) if v.sysid not in self.failed and self._alive_all[k]]
        if len(idx) > 1:
            p = self._pos_all[idx]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(idx)) * 1e9
            self.min_sep = min(self.min_sep, float(d.min()))
        safe = np.zeros_like(cmd)
        flying = []
        for i, v in enumerate(self.vehicles):
            if v.sysid in self.failed:
                continue
            if bad[i]:
                self._count("bad_action", v.sysid, {"action": [float(a) for a in actions[i]]})
            if not fresh[i]:
                self._count("stale_hold", v.sysid, {"age_s": self.sim_now() - v.state.position_sim_s})
                v.send_velocity([0.0, 0.0, 0.0])
                continue
            safe[i] = self.safe_velocity(i, cmd[i], pos, vel)
            flying.append(i)
        yaw = self.features.velocity_yaw(self._ctx, safe[None])
        for i in flying:
            v = self.vehicles[i]
            heading = None if yaw is None else float(yaw[0, i])
            if heading is None:
                v.send_velocity(safe[i])
            else:
                v.send_velocity(safe[i], heading)
            self.gs.event("planner/setpoint", {"sysid": v.sysid, "vx": float(safe[i, 0]), "vy": float(safe[i, 1]),
                                               "vz": float(safe[i, 2]), **({} if heading is None else
                                                                           {"yaw": heading})})

    # ---- the loop -------------------------------------------------------------------------------
    def at_goal(self) -> bool:
        dims = self.meta.dims
        radius = self.meta.goal_radius_m
        for i, v in enumerate(self.vehicles):
            if v.sysid in self.failed:
                continue
            if np.linalg.norm(v.state.pos_enu_m[:dims] - self.goals[i, :dims]) > radius:
                return False
        return True

    def _check_links(self) -> None:
        now = self.sim_now()
        for v in self.vehicles:
            if v.sysid in self.failed:
                continue
            reason = None
            try:
                v.check_alive()
            except LinkError as exc:
                reason = str(exc)
            # lost: no position for lost_after_s of sim time, and none received for lost_after_wall_s either (a
            # vehicle whose positions keep arriving, only late, is behind in this process's queue: it holds, stale)
            if (reason is None and now - v.state.position_sim_s > self.safety.lost_after_s
                    and time.monotonic() - v.state.position_wall_s > self.safety.lost_after_wall_s):
                reason = f"vehicle {v.sysid} at {v.link.url}: no position for {now - v.state.position_sim_s:.1f} s"
            if reason is None and (not v.state.armed or v.state.mode != "GUIDED"):
                reason = f"vehicle {v.sysid}: left GUIDED/armed (mode {v.state.mode}, armed {v.state.armed})"
            if reason is not None:
                self.failed[v.sysid] = reason
                self.gs.event("planner/failure", {"sysid": v.sysid, "reason": reason}, level="error")
                log.warning(reason)

    def run(self, duration_sim_s: float = 60.0, until_success: bool = True) -> PlannerResult:
        period = 1.0 / self.policy.policy_hz
        start = self.sim_now()
        next_tick, ticks = start, 0
        goal_since: float | None = None
        hold = self.meta.hold_s
        self.source.start(start)
        self.gs.event("planner/start", {"task": self.policy.task, "checkpoint": str(self.policy.path),
                                        "vehicles": [v.sysid for v in self.vehicles],
                                        "others": [v.sysid for v in self.others], "goals": self.goals.tolist(),
                                        "moving_goals": self.source.moving, "policy_hz": self.policy.policy_hz},
                      level="info")
        if self.uses_ranges:
            for v in self.vehicles:
                v.request_interval(mavutil.mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR, RANGE_RATE_HZ)
        reason = "duration elapsed"
        while True:
            now = self.sim_now()
            if now < next_tick:
                time.sleep(0.002)
                wall_guard = [v for v in self.vehicles if v.sysid not in self.failed]
                if wall_guard and all(time.monotonic() - v.state.last_message_wall_s > 3.0 for v in wall_guard):
                    self._check_links()
                continue
            next_tick = max(next_tick + period, now - period)
            self._check_links()
            if self.failed and (self.on_failure == "land_all" or len(self.failed) == len(self.vehicles)):
                reason = "vehicle failure"
                break
            self.tick()
            ticks += 1
            if self.at_goal() and self.source.finished(now):
                goal_since = now if goal_since is None else goal_since
                if until_success and now - goal_since >= hold:
                    reason = "success"
                    break
            else:
                goal_since = None
            if now - start >= duration_sim_s:
                break
        self.source.stop()
        for v in self.vehicles:
            if v.sysid not in self.failed and v.state.has_position:
                v.send_position(v.state.pos_enu_m)          # hold where it is
        if reason == "success" and self.min_sep < self.meta.min_separation_m:
            reason = (f"goals reached, but the closest approach {self.min_sep:.2f} m was below the policy's minimum "
                      f"separation {self.meta.min_separation_m:g} m")
        success = reason == "success" and not self.failed
        ttg = (goal_since - start) if reason.startswith(("success", "goals reached")) and goal_since is not None \
            else None
        result = PlannerResult(success, reason, self.sim_now() - start, ttg, float(self.min_sep), ticks,
                               dict(self.overrides), dict(self.failed))
        self.gs.event("planner/result", {"success": success, "reason": reason, "ticks": ticks,
                                         "time_to_goal_s": ttg, "min_separation_m": result.min_separation_m,
                                         "overrides": result.overrides,
                                         "failed": {str(k): v for k, v in self.failed.items()}},
                      level="info" if success else "error")
        return result

