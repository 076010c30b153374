"""The cooperative planner: trained decentralised policies flying vehicles over MAVLink.

At every control tick (the policy's rate, on the vehicles' sim clock) it reads each vehicle's latest
`VehicleState`, builds every agent's observation with the same function the training environment uses
(`rl_agents.observations.build_observations`), runs the actor, and streams velocity setpoints. Between
policy and link sits a safety layer: stale telemetry makes that vehicle hold; the safety guard the training env
flies (`rl_agents.runtime.safety`: separation, the map's obstacles, the geofence) changes commands (counted and
logged), and NaN or out-of-range actions never reach the wire.

Policies that see range finders get them from DISTANCE_SENSOR (asked for at 20 Hz; a vehicle without fresh
readings holds), and task-specific features and setpoint headings (source_seek's ``yaw_to_travel``) come from
the task's own `TaskFeatures` (the code the env runs), fed a `StepContext` built from telemetry (attitude from
ATTITUDE). Everything about the policy comes from the policy runtime (`rl_agents.runtime`): this process loads
no simulator.
"""

from __future__ import annotations

import gc
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from pymavlink import mavutil

from frames import euler_to_quat, quat_to_matrix
from ground_station.goals import GoalSource, StaticGoals
from ground_station.link import LinkError
from ground_station.station import STREAM_RATES_HZ, GroundStation
from ground_station.vehicle import CommandError, Vehicle
from rl_agents.runtime.features import StepContext, TaskFeatures
from rl_agents.runtime.meta import PolicyError
from rl_agents.runtime.observations import OBSTACLE_COLS, build_observations, obstacle_array
from rl_agents.runtime.policy import Policy
from rl_agents.runtime.safety import GuardConfig, guard_velocities, warm_guard
from rl_agents.runtime.tasks import task_features

RANGE_RATE_HZ = 20.0     # DISTANCE_SENSOR rate asked for when the policy sees range finders (the sim's rate)

log = logging.getLogger("swarm.planner")
ActFn = Callable[[np.ndarray], np.ndarray]


MAX_SHARE_DEGRADED = 0.01    # stale holds (of vehicle-ticks) and late ticks (of ticks) a SUCCESS may have
POSITION_RATE_PER_TICK = 2.0    # LOCAL_POSITION_NED asked for at this many times the policy rate (at most 50 Hz)


@dataclass
class SafetyConfig:
    stale_after_s: float | None = None  # sim seconds a position may be old and flown on (None: the guard's budget,
    #                                     latency_s); an older one brakes that vehicle (a zero velocity)
    lost_after_s: float = 3.0           # sim seconds without a position sample: that vehicle has failed ...
    lost_after_wall_s: float = 1.0      # ... if none arrived in this many wall seconds either
    latency_s: float = 0.2              # the tick budget: a tick this much sim time after the previous one is late
    #                                     (counted; more than 1 % of ticks late is not a SUCCESS)
    # the guard's command-to-vehicle delay, as the env's one policy period: a command holds until the next tick
    # replaces it, one period later, plus this much for the tick's jitter and the link (each position's measured
    # age is added by the guard itself). After a tick that came later than that, the guard assumes the longer
    # gap, and eases back as ticks are on time again. (It was the whole 0.2 s budget, with the positions' age
    # on top: the demo's swap_4 took 1.13x as long over MAVLink as in process.)
    guard_jitter_s: float = 0.05
    # separation, obstacle and geofence guard: the one the training env flies (`rl_agents.runtime.safety`);
    # the geofence is the user's, so no margin inside it
    guard: GuardConfig = field(default_factory=lambda: GuardConfig(fence_margin_m=0.0))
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
    late_ticks: int = 0                 # ticks more than SafetyConfig.latency_s (the budget) after the last
    max_tick_gap_s: float = 0.0         # the longest sim time between two ticks
    status: str = "FAILED"              # SUCCESS, DEGRADED (goals reached, but `degraded` says what was not met)
    degraded: list[str] = field(default_factory=list)   # or FAILED
    stale_holds: int = 0
    vehicle_ticks: int = 0              # ticks x vehicles flown in them
    contacts: int = 0                   # collision reports (STATUSTEXT "Collision: ...") during the run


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
        self._clocked = self.vehicles + self.others
        # the station's own clock (one attribute) when it carries every one of these vehicles, as `swarm fly`'s does
        carried = {id(w) for w in getattr(gs, "vehicles", None) or ()}
        self._station_clock = bool(self._clocked) and all(id(v) in carried for v in self._clocked)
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
        self.overrides: dict[str, int] = {"stale_hold": 0, "separation": 0, "obstacle": 0, "fence": 0,
                                          "bad_action": 0}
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
        # the guard's delay (see SafetyConfig.guard_jitter_s): grows after a tick later than it, eases back after
        self._guard_base_s = 1.0 / policy.policy_hz + self.safety.guard_jitter_s
        self._guard_latency_s = self._guard_base_s
        self._tick_now: float | None = None
        self.vehicle_ticks = 0
        warm_guard()                  # the guard's kernel compiled / loaded now, not at the first tick of a flight

    # ---- one tick -------------------------------------------------------------------------------
    def sim_now(self) -> float:
        """The newest sim time any of the vehicles' telemetry has carried (call `gs.drain()` first for the
        freshest)."""
        if self._station_clock:
            return self.gs.sim_now()
        return max(v.state.sim_time_s for v in self._clocked)

    @property
    def stale_after_s(self) -> float:
        s = self.safety
        return s.latency_s if s.stale_after_s is None else s.stale_after_s

    def _now(self) -> float:
        """This tick's sim time (taken once per tick, after the drain), or the newest sim time between ticks."""
        return self.sim_now() if self._tick_now is None else self._tick_now

    def _count(self, kind: str, sysid: int, detail: dict) -> None:
        self.overrides[kind] += 1
        self.gs.event("planner/override", {"kind": kind, "sysid": sysid, **detail}, sim_time_s=self._tick_now)

    def observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(obs (A, D), pos, vel, fresh) of the flown vehicles from the latest telemetry; the others (not flown)
        are in every observation as neighbours."""
        now = self._now()
        n = len(self.vehicles)
        seen = self.vehicles + self.others
        pos = np.array([v.state.pos_enu_m for v in seen])
        vel = np.array([v.state.vel_enu_m_s for v in seen])
        fresh = np.array([v.sysid not in self.failed and now - v.state.position_sim_s <= self.stale_after_s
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
                               and now - v.state.ranges_sim_s <= self.stale_after_s for v in self.vehicles])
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
                           alive=alive[None], t=np.array([self._now()]), dt=1.0 / self.policy.policy_hz,
                           actions=np.zeros((1, n, self.policy.act_dim)),
                           ranges=np.zeros((1, n, 6)) if ranges is None else ranges[None])

    def safe_velocities(self, cmd: np.ndarray, flying: np.ndarray) -> np.ndarray:
        """The flown vehicles' commands (n, 3) through the safety guard (`rl_agents.runtime.safety`): separation
        from every live vehicle (the others do not give way), the map's obstacles, the geofence; each change is
        counted and logged. `flying` (n,) bool: the vehicles commanded this tick (the rest hold)."""
        s = self.safety
        g = guard_velocities(cmd[None], self._pos_all[None], self._vel_all[None], self._alive_all[None],
                             max_speed_m_s=self.meta.max_speed_m_s, max_climb_m_s=self.meta.max_climb_m_s,
                             latency_s=self._guard_latency_s, age_s=self._age_all[None],
                             obstacles=self.obstacle_rows[None],
                             arena=(np.asarray(s.fence_lo_m), np.asarray(s.fence_hi_m)), config=s.guard)
        seen = self.vehicles + self.others
        for i in np.flatnonzero(flying):
            sysid = self.vehicles[i].sysid
            if g.separation[0, i]:          # logged with the nearest live vehicle
                d = np.linalg.norm(self._pos_all - self._pos_all[i], axis=-1)
                d = np.where(self._alive_all & (np.arange(len(seen)) != i), d, np.inf)
                j = int(np.argmin(d))
                self._count("separation", sysid, {"other": seen[j].sysid, "distance_m": float(d[j])})
            if g.obstacle[0, i]:
                self._count("obstacle", sysid, {})
            if g.fence[0, i]:
                self._count("fence", sysid, {})
        return g.vel[0]

    def update_goals(self) -> None:
        """This tick's goals and goal velocities from the goal source (logged at 2 Hz when they move)."""
        now = self._now()
        goals, goal_vel = self.source.update(now)
        self.goals, self.goal_vel = np.asarray(goals, dtype=float), np.asarray(goal_vel, dtype=float)
        if self.source.moving and now >= self._next_goal_event:
            self._next_goal_event = now + 0.5
            self.gs.event("planner/goals", {"goals": self.goals.round(3).tolist(),
                                            "goal_vel": self.goal_vel.round(3).tolist(), **self.source.log_fields()})

    def tick(self) -> None:
        self.update_goals()
        obs, pos, _, fresh = self.observe()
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
        flying = np.zeros(len(self.vehicles), dtype=bool)
        i: int | np.integer         # (an int here, a numpy index in the loop over np.flatnonzero below)
        for i, v in enumerate(self.vehicles):
            if v.sysid in self.failed:
                continue
            if bad[i]:
                self._count("bad_action", v.sysid, {"action": [float(a) for a in actions[i]]})
            self.vehicle_ticks += 1
            if not fresh[i]:            # too old to fly on: brake (ArduCopter's GUIDED brakes on a zero velocity)
                self._count("stale_hold", v.sysid, {"age_s": self._now() - v.state.position_sim_s,
                                                    "budget_s": self.stale_after_s})
                v.send_velocity([0.0, 0.0, 0.0])
                continue
            flying[i] = True
        safe = self.safe_velocities(cmd, flying)
        yaw = self.features.velocity_yaw(self._ctx, safe[None])
        for i in np.flatnonzero(flying):
            v = self.vehicles[i]
            heading = None if yaw is None else float(yaw[0, i])
            if heading is None:
                v.send_velocity(safe[i])
            else:
                v.send_velocity(safe[i], heading)
            self.gs.event("planner/setpoint", {"sysid": v.sysid, "vx": float(safe[i, 0]), "vy": float(safe[i, 1]),
                                               "vz": float(safe[i, 2]), **({} if heading is None else
                                                                           {"yaw": heading})},
                          sim_time_s=self._tick_now)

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

    def _lost(self, v: Vehicle, now: float) -> str | None:
        """Why `v` is lost (its link failed, or no position for lost_after_s of sim time and none received for
        lost_after_wall_s either: a vehicle whose positions keep arriving, only late, is behind in this process's
        queue, and holds, stale), or None."""
        try:
            v.check_alive()
        except LinkError as exc:
            return str(exc)
        if (now - v.state.position_sim_s > self.safety.lost_after_s
                and time.monotonic() - v.state.position_wall_s > self.safety.lost_after_wall_s):
            return f"vehicle {v.sysid} at {v.link.url}: no position for {now - v.state.position_sim_s:.1f} s"
        return None

    def _leader_lost(self) -> tuple[int, str] | None:
        """(sysid, why) when the leader the goals follow is lost, or None (no leader, or it is heard). Followers of
        a leader nobody hears would chase where it was last seen: ArduCopter's FOLLOW stops following a target it
        has not heard from for FOLL_TIMEOUT; the planner ends the flight, and its vehicles hold."""
        leader = getattr(self.source, "leader", None)
        if leader is None:
            return None
        reason = self._lost(leader, self._now())
        return None if reason is None else (leader.sysid, f"the leader is lost: {reason}")

    def _check_links(self) -> None:
        now = self._now()
        for v in self.vehicles:
            if v.sysid in self.failed:
                continue
            reason = self._lost(v, now)
            if reason is None and (not v.state.armed or v.state.mode != "GUIDED"):
                reason = f"vehicle {v.sysid}: left GUIDED/armed (mode {v.state.mode}, armed {v.state.armed})"
            if reason is not None:
                self.failed[v.sysid] = reason
                self.gs.event("planner/failure", {"sysid": v.sysid, "reason": reason}, level="error")
                log.warning(reason)

    def run(self, duration_sim_s: float = 60.0, until_success: bool = True) -> PlannerResult:
        """Fly until every vehicle has held its goal for the task's hold time (`until_success`) or for
        `duration_sim_s` of sim time. The actor runs on one torch thread meanwhile: a small network on a few
        hundred rows gains nothing from more, and torch's default of a thread per core took CPU from the receive
        thread (11 ms a tick for 4 vehicles on a busy 2-core machine)."""
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        # Every object alive now (the imports, torch, the policy: some 300,000 in `swarm fly`) leaves the garbage
        # collector's view for the flight: a full collection over them held the GIL for 0.3-1.5 s every ~9 s at
        # 128 vehicles, a late tick and a burst of stale holds each time. Objects made during the flight are
        # collected as usual; all are handed back after it.
        gc.freeze()
        try:
            return self._run(duration_sim_s, until_success)
        finally:
            gc.unfreeze()
            torch.set_num_threads(threads)

    def _run(self, duration_sim_s: float, until_success: bool) -> PlannerResult:
        period = 1.0 / self.policy.policy_hz
        self._raise_streams()
        start = self.sim_now()
        contacts_before = self._contacts()
        next_tick, ticks = start, 0
        last_tick: float | None = None        # sim time of the previous tick
        late, max_gap = 0, 0.0
        goal_since: float | None = None       # since when every vehicle has been at its goal, without a break
        first_there: float | None = None      # the first time every vehicle was at its goal (the time to goal)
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
            self.gs.drain()                 # act on what is already in the sockets, not on what was read last
            now = self._tick_now = self.sim_now()
            next_tick = max(next_tick + period, now - period)
            if last_tick is not None:
                gap = now - last_tick
                max_gap = max(max_gap, gap)
                base = self.safety.latency_s
                if gap > base:
                    late += 1
                    if late == 1:
                        log.warning("planner tick %.3f s of sim time after the previous one, more than the %.3f s "
                                    "budget: this process is falling behind the sim (counted; the guard assumes "
                                    "the longer latency until ticks are on time again)", gap, base)
                    self.gs.event("planner/late", {"gap_s": gap, "latency_s": base}, level="warning",
                                  sim_time_s=now)
                if gap > self._guard_base_s:    # the guard assumed each command replaced sooner: assume the gap now
                    self._guard_latency_s = max(self._guard_latency_s, gap)
                else:
                    self._guard_latency_s = max(self._guard_base_s, 0.8 * self._guard_latency_s)
            last_tick = now
            self._check_links()
            if self.failed and (self.on_failure == "land_all" or len(self.failed) == len(self.vehicles)):
                reason = "vehicle failure"
                break
            lost = self._leader_lost()
            if lost is not None:
                reason = lost[1]
                self.gs.event("planner/failure", {"sysid": lost[0], "reason": reason}, level="error")
                log.warning(reason)
                break
            self.tick()
            ticks += 1
            if self.at_goal() and self.source.finished(now):
                goal_since = now if goal_since is None else goal_since
                first_there = now if first_there is None else first_there
                if until_success and now - goal_since >= hold:
                    reason = "success"
                    break
            else:
                goal_since = None
            if now - start >= duration_sim_s:
                break
        self.source.stop()
        self._tick_now = None
        for v in self.vehicles:
            if v.sysid not in self.failed and v.state.has_position:
                v.send_position(v.state.pos_enu_m)          # hold where it is
        self._restore_streams()
        contacts = self._contacts() - contacts_before
        degraded = self._degraded(contacts, ticks, late)
        if reason == "success" and degraded:
            reason = "goals reached, but " + "; ".join(degraded)
        success = reason == "success" and not self.failed
        status = "SUCCESS" if success else "DEGRADED" if reason.startswith("goals reached") and not self.failed \
            else "FAILED"
        # as `swarm eval` counts it (rl_agents.envs.core): to the first tick every vehicle was at its goal, even if
        # one drifted out and back before the hold was done (counting to the start of the last, unbroken hold
        # compared another quantity with swarm eval's)
        ttg = (first_there - start) if reason.startswith(("success", "goals reached")) and first_there is not None \
            else None
        result = PlannerResult(success, reason, self.sim_now() - start, ttg, float(self.min_sep), ticks,
                               dict(self.overrides), dict(self.failed), late, max_gap, status, degraded,
                               self.overrides["stale_hold"], self.vehicle_ticks, contacts)
        self.gs.event("planner/result", {"success": success, "status": status, "reason": reason, "ticks": ticks,
                                         "degraded": degraded, "stale_holds": result.stale_holds,
                                         "vehicle_ticks": result.vehicle_ticks, "contacts": contacts,
                                         "late_ticks": late, "max_tick_gap_s": max_gap,
                                         "time_to_goal_s": ttg, "min_separation_m": result.min_separation_m,
                                         "overrides": result.overrides,
                                         "failed": {str(k): v for k, v in self.failed.items()}},
                      level="info" if success else "error")
        return result

    def _contacts(self) -> int:
        return sum(v.state.collisions for v in self.vehicles + self.others)

    def _degraded(self, contacts: int, ticks: int, late: int) -> list[str]:
        """What keeps goals reached from being a SUCCESS: contacts, a closest approach under the policy's minimum,
        more than MAX_SHARE_DEGRADED of vehicle-ticks stale or of ticks late."""
        out = []
        if contacts:
            out.append(f"{contacts} collision report(s)")
        if self.min_sep < self.meta.min_separation_m:
            out.append(f"the closest approach {self.min_sep:.2f} m was below the policy's minimum separation "
                       f"{self.meta.min_separation_m:g} m")
        stale = self.overrides["stale_hold"]
        if stale > MAX_SHARE_DEGRADED * max(1, self.vehicle_ticks):
            out.append(f"{stale} stale holds in {self.vehicle_ticks} vehicle-ticks (at most "
                       f"{MAX_SHARE_DEGRADED:.0%}): positions older than {self.stale_after_s:g} s")
        if late > MAX_SHARE_DEGRADED * max(1, ticks):
            out.append(f"{late} late ticks of {ticks} (at most {MAX_SHARE_DEGRADED:.0%})")
        return out

    def _stream_rates(self) -> dict[int, float]:
        hz = self.policy.policy_hz
        return {mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: min(50.0, max(10.0, POSITION_RATE_PER_TICK * hz)),
                mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE: min(50.0, max(4.0, hz))}

    def _raise_streams(self) -> None:
        """Position and attitude at the planner's rate while it flies (as MAVProxy's `set streamrate`)."""
        if self.gs.request_streams:
            try:
                self.gs.set_stream_rates(self._stream_rates(), self.vehicles + self.others)
            except (CommandError, LinkError) as exc:     # that vehicle's link check fails it at the first tick
                log.warning("raising stream rates: %s", exc)

    def _restore_streams(self) -> None:
        if self.gs.request_streams:
            base = {mid: STREAM_RATES_HZ[mid] for mid in self._stream_rates()}
            try:
                self.gs.set_stream_rates(base, [v for v in self.vehicles + self.others if v.sysid not in self.failed])
            except Exception as exc:          # a vehicle that stopped answering: its failure is reported elsewhere
                log.debug("restoring stream rates: %s", exc)

