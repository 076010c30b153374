"""What every task shares: its options, the per-slot episode interface the core drives, reward helpers.

A task is vectorised over E slots (independent episodes). The core (`rl_agents.envs.core.SwarmCore`) owns the
simulator, deaths (contact, out of bounds, flip), the safety-distance penalty, the success bonus, holds,
timeouts and episode metrics; a task supplies starts, goals, obstacles, its own reward term and when an agent
counts as "at its goal". Common reward terms (added by the core, documented once here); every "per step" term
is quoted at the 10 Hz velocity-level rate and scaled by ``dt / 0.1`` at other policy rates, so returns do not
depend on the rate:

* ``-collision_penalty`` to an agent on the step it dies (contact with anything, leaving the arena, flipping
  past 85 degrees); it is then out (alive = False) and parked until the episode ends.
* ``-proximity_penalty * clip((safe_distance_m - d) / (safe_distance_m - 0.15), 0, 1)`` per step for the distance d
  to the nearest other vehicle (multi-agent tasks only).
* ``+success_bonus`` to every live agent on the step the episode ends successfully.

Success (every task) also needs zero collisions, no agent out, and a closest approach of two vehicles, measured
at every physics tick, of at least ``min_separation_m`` (0.25 m by default, centre to centre; a Crazyflie's
collision radius is 0.065 m).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Literal, TypeVar

import numpy as np

from rl_agents.runtime.features import StartLayout, StepContext, TaskFeatures
from rl_agents.runtime.observations import OBSTACLE_COLS, ObservationConfig, obstacle_array

if TYPE_CHECKING:
    from sitl.scenario import Obstacle

__all__ = ["ACTION_LEVELS", "FieldGains", "LEVEL_POLICY_HZ", "REFERENCE_DT", "SENSOR_NOISE", "PlannedTrackingTask",
           "ReachTask", "SlotInit", "StartLayout", "StepContext", "Task", "TaskFeatures", "TaskOptions",
           "TrackingOptions", "TrackingTask", "TrainingPreset", "cylinders", "resolved_policy_hz",
           "sample_separated", "unit", "wrap_pi"]

ActionLevel = Literal["velocity", "attitude", "motor"]
SensorNoise = Literal["ideal", "realistic"]
LEVEL_POLICY_HZ: dict[str, float] = {"velocity": 10.0, "attitude": 40.0, "motor": 120.0}
ACTION_LEVELS: tuple[str, ...] = tuple(LEVEL_POLICY_HZ)
REFERENCE_DT = 0.1   # per-step reward terms are quoted at 10 Hz and scaled by dt / REFERENCE_DT
SENSOR_NOISE: tuple[str, ...] = ("ideal", "realistic")


@dataclass
class TaskOptions:
    """Options every task accepts. Tasks subclass this to add their own and to change defaults."""

    n_agents: int = 1
    action_level: ActionLevel = "velocity"  # velocity | attitude | motor (single-agent 3-D tasks only)
    physics_hz: float = 240.0             # 120 is stable for the Crazyflie and twice as fast
    policy_hz: float | None = None        # None: velocity 10, attitude 40, motor 120 (capped at physics_hz)
    episode_s: float = 10.0
    max_speed_m_s: float = 1.0            # velocity action +-1 = this, per horizontal axis (norm clipped)
    max_climb_m_s: float = 1.0            # velocity action +-1 on z = this
    sensor_noise: SensorNoise = "ideal"   # ideal | realistic (sitl.sensors presets)
    motor_noise: float = 0.0              # 1-sigma multiplicative noise on every motor command, every tick
    wind_m_s: float = 0.0                 # steady horizontal wind, random direction per world seed
    gust_m_s: float = 0.0                 # Ornstein-Uhlenbeck gust strength (1-sigma)
    domain_randomization: bool = False
    dr_mass_frac: float = 0.1             # mass and inertia x U(1 - f, 1 + f), per vehicle and episode
    dr_motor_frac: float = 0.1            # kf and km x U(1 - f, 1 + f)
    dr_motor_noise: float = 0.02          # motor noise 1-sigma ~ U(0, this)
    dr_wind_m_s: float = 0.5              # steady wind ~ U(0, this), redrawn when slot 0 resets
    model: str = "crazyflie2x"
    k_neighbors: int = 3
    neighbor_range_m: float = 3.0
    min_separation_m: float = 0.25
    safe_distance_m: float = 0.4
    collision_penalty: float = 5.0
    proximity_penalty: float = 0.1
    success_bonus: float = 5.0
    safety_guard: bool = False            # velocity level: commands pass the planner's safety guard (runtime.safety)

    def replace(self, **changes: Any) -> TaskOptions:
        return dataclasses.replace(self, **changes)


@dataclass
class TrackingOptions(TaskOptions):
    """Options of the tracking tasks (`TrackingTask`): success is judged on the error after ``warmup_s``."""

    warmup_s: float = 2.0
    error_threshold_m: float = 0.4


OptionsT = TypeVar("OptionsT", bound=TaskOptions)
TrackingOptionsT = TypeVar("TrackingOptionsT", bound=TrackingOptions)


def resolved_policy_hz(options: TaskOptions) -> float:
    """The policy rate of options the core has resolved (``policy_hz`` None means "the level's default")."""
    if options.policy_hz is None:
        raise ValueError("policy_hz is not resolved yet: build tasks through rl_agents.envs.core.SwarmCore")
    return float(options.policy_hz)


@dataclass(frozen=True)
class TrainingPreset:
    """What `swarm train` starts a task from: task option and `MAPPOConfig` overrides; ``--option`` overrides
    either (tests/test_training.py checks every preset's names)."""

    task: Mapping[str, Any] = field(default_factory=dict)
    config: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class FieldGains:
    """Gains of the task's scripted velocity-level baseline (`rl_agents.baselines.potential_field_policy`)."""

    k_goal: float = 1.5          # 1/s
    r_agent: float = 1.3         # m, neighbours closer than this push
    k_agent: float = 1.5         # m/s at contact
    r_obstacle: float = 0.6      # m
    k_obstacle: float = 1.2      # m/s at contact
    swirl: float = 0.8           # tangential share of the push
    min_d: float = 0.15          # m, where the push saturates
    brake_m_s2: float = 0.4      # obstacles: the speed toward one is capped at sqrt(2 a (d - stop_m))
    stop_m: float = 0.15


def cylinders(n: int, radius_m: float, height_m: float = 3.0) -> tuple[Obstacle, ...]:
    """n vertical cylinders standing on the ground at the origin (tasks move their centres per episode)."""
    from sitl.scenario import Obstacle  # training side only: task modules import no simulator at module level
    return tuple(Obstacle("cylinder", (0.0, 0.0, height_m / 2), radius_m=radius_m, height_m=height_m)
                 for _ in range(n))


@dataclass
class SlotInit:
    """A new episode of one slot: vehicle starts (V, 3) local ENU, yaw (V,), optional velocity and attitude."""

    pos: np.ndarray
    yaw: np.ndarray | None = None
    vel: np.ndarray | None = None
    rpy: np.ndarray | None = None
    obstacle_centres: np.ndarray | None = None
    active: np.ndarray | None = None      # (A,) bool: agents that fly this episode (None: all); the rest are parked


class Task(Generic[OptionsT]):
    """Base class: everything about one task. Subclasses set the class attributes and implement `reset_slot` and
    `reward`; the registry line in `rl_agents.tasks.catalog` makes the task known.

    Besides the episode interface the core drives, a task carries what other layers need of it: ``Options`` (its
    typed options), ``preset`` (what `swarm train` starts from), ``baseline_gains`` (its scripted baseline),
    ``Features`` (observation extras and setpoint headings from a `StepContext`, computed the same way by the
    env and by the planner over MAVLink) and `start_layout` (where a cooperative flight starts and goes).
    """

    name: ClassVar[str] = ""
    Options: ClassVar[type[TaskOptions]] = TaskOptions
    Features: ClassVar[type[TaskFeatures]] = TaskFeatures
    preset: ClassVar[TrainingPreset] = TrainingPreset()
    baseline_gains: ClassVar[FieldGains] = FieldGains()
    multi_agent: ClassVar[bool] = False
    levels: ClassVar[tuple[str, ...]] = ("velocity",)
    fixed_altitude_m: float | None = None                  # 2-D actions and observations when set (the altitude)
    terminate_on_success: ClassVar[bool] = True
    hold_s: ClassVar[float] = 0.0                          # at-goal time before an agent counts as done
    goal_radius_m: float = 0.1                             # "at its goal" within this (goal tasks)
    n_npcs: ClassVar[int] = 0
    # the task reads the range finders outside its observation (its reward or features); otherwise the env
    # casts rays only when the observation has ranges
    reads_ranges: ClassVar[bool] = False
    # the critic's input: "global" (the core's global state) or "agents" (per agent row: its observation and
    # alive flag, for the size-independent `PooledCritic`; MAPPOConfig.critic = "pooled")
    critic_state: ClassVar[str] = "global"
    # options describing the training mixture: `swarm eval` does not take them from the checkpoint but uses the
    # option's default (or the user's value)
    training_only_options: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def resolve(cls, options: OptionsT) -> OptionsT:
        """Options with task-computed defaults filled in (e.g. an episode length that grows with the arena)."""
        return options

    def __init__(self, options: OptionsT, n_slots: int) -> None:
        self.o: OptionsT = options
        self.E, self.A = n_slots, options.n_agents
        self.V = self.A + self.n_npcs
        self.features = self.Features(options, self.A)
        self.goal = np.zeros((self.E, self.A, 3))
        self.goal_vel = np.zeros((self.E, self.A, 3))
        self.obstacle_rows = np.repeat(obstacle_array(self.obstacles())[None], self.E, axis=0).reshape(
            self.E, -1, OBSTACLE_COLS)

    # ---- static description ---------------------------------------------------------------------------
    @property
    def dims(self) -> int:
        return 2 if self.fixed_altitude_m is not None else 3

    def obstacles(self) -> tuple[Obstacle, ...]:
        """The obstacle shapes of one slot (local). Their centres may move per episode (SlotInit)."""
        return ()

    def arena(self) -> tuple[np.ndarray, np.ndarray]:
        """Local box (lo, hi); an agent outside it is out."""
        return np.array([-3.0, -3.0, 0.15]), np.array([3.0, 3.0, 4.0])

    def obs_config(self) -> ObservationConfig:
        o = self.o
        return ObservationConfig(dims=self.dims, vel_scale_m_s=o.max_speed_m_s,
                                 k_neighbors=o.k_neighbors if self.multi_agent else 0,
                                 neighbor_range_m=o.neighbor_range_m)

    def state_extra_dim(self) -> int:
        return 0

    # ---- episodes -----------------------------------------------------------------------------------------
    def reset_slot(self, e: int, rng: np.random.Generator) -> SlotInit:
        raise NotImplementedError

    def advance(self, t: np.ndarray) -> None:
        """Move time-varying goals to time t (E,) since each slot's reset."""

    def npc_velocity(self, ctx: StepContext) -> np.ndarray:
        """(E, n_npcs, 3) velocity setpoints of the scripted vehicles."""
        return np.zeros((self.E, self.n_npcs, 3))

    def velocity_yaw(self, ctx: StepContext | None, vel: np.ndarray) -> np.ndarray | None:
        """Heading (E, V) rad to fly velocity setpoints `vel` (E, V, 3) with; None holds yaw 0 (`Features`)."""
        return self.features.velocity_yaw(ctx, vel)

    def reward(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        """(task reward (E, A), at-goal flags (E, A)) after a step."""
        raise NotImplementedError

    def extra_obs(self, ctx: StepContext) -> np.ndarray | None:
        """Extra observation features (E, A, X) (`Features`; tasks with episode-state extras override this)."""
        return self.features.extra_obs(ctx)

    def state_extra(self, ctx: StepContext) -> np.ndarray:
        return np.zeros((self.E, 0))

    def task_success(self, e: int, completed: bool) -> bool:
        """Task-specific success of slot e at episode end (goal tasks: all agents completed)."""
        return completed

    def episode_metrics(self, e: int) -> dict[str, float]:
        return {}

    # ---- outside training ---------------------------------------------------------------------------------
    @classmethod
    def start_layout(cls, options: OptionsT, seed: int) -> StartLayout | None:
        """Starts and goals of ``options.n_agents`` vehicles for a cooperative flight over MAVLink, laid out as
        `reset_slot` lays out an episode; None when the task has no fixed layout to fly from."""
        return None


class ReachTask(Task[OptionsT]):
    """Each agent reaches its own goal; reward = progress toward it plus a bonus inside the goal radius.

    ``reward = progress_weight * (d_prev - d) / (max_speed * 0.1 s) + near_bonus * [d < goal_radius_m] * dt / 0.1 s``,
    so flying straight at full speed earns ``progress_weight`` per 0.1 s.
    """

    progress_weight: ClassVar[float] = 0.1
    near_bonus: ClassVar[float] = 0.1

    def __init__(self, options: OptionsT, n_slots: int) -> None:
        super().__init__(options, n_slots)
        self.d_prev = np.zeros((self.E, self.A))

    def _dist(self, pos: np.ndarray) -> np.ndarray:
        diff = self.goal - pos[:, :self.A]
        if self.dims == 2:
            diff = diff[..., :2]
        return np.linalg.norm(diff, axis=-1)

    def start_distances(self, e: int, pos: np.ndarray) -> None:
        diff = self.goal[e] - pos[:self.A]
        self.d_prev[e] = np.linalg.norm(diff[..., :self.dims], axis=-1)

    def reward(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        d = self._dist(ctx.pos)
        scale = self.o.max_speed_m_s * REFERENCE_DT
        near = d < self.goal_radius_m
        r = self.progress_weight * (self.d_prev - d) / scale + self.near_bonus * near * (ctx.dt / REFERENCE_DT)
        self.d_prev = d
        return r, near


def sample_separated(rng: np.random.Generator, n: int, lo: np.ndarray, hi: np.ndarray, min_dist: float,
                     avoid: np.ndarray | None = None, avoid_dist: float = 0.0, tries: int = 200) -> np.ndarray:
    """n points uniform in the box [lo, hi], pairwise >= min_dist apart and >= avoid_dist from `avoid` points."""
    pts: list[np.ndarray] = []
    for _ in range(tries * n):
        q = rng.uniform(lo, hi)
        if all(np.linalg.norm(q - r) >= min_dist for r in pts) and (
                avoid is None or len(avoid) == 0 or np.min(np.linalg.norm(avoid - q, axis=-1)) >= avoid_dist):
            pts.append(q)
            if len(pts) == n:
                return np.array(pts)
    raise RuntimeError(f"could not place {n} points {min_dist} m apart in {lo}..{hi}")


def unit(angle: np.ndarray | float) -> np.ndarray:
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def wrap_pi(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


class TrackingTask(Task[TrackingOptionsT]):
    """Agents track moving goal points (``goal``, ``goal_vel`` written by `advance`) for the whole episode.

    Reward per agent (per 0.1 s): ``own = 0.1 (1 - min(d, 1)) + 0.1 [d < threshold]`` mixed with the team mean,
    ``(1 - team_weight) own + team_weight mean(own)``. Success: the mean distance to the goal over agents and
    steps after ``warmup_s`` is at most ``error_threshold_m`` (plus the common conditions).
    """

    multi_agent = True
    terminate_on_success = False
    team_weight: ClassVar[float] = 0.0

    def __init__(self, options: TrackingOptionsT, n_slots: int) -> None:
        super().__init__(options, n_slots)
        self.err_sum = np.zeros(self.E)
        self.err_n = np.zeros(self.E)
        self.steps_per_s = 0.0

    @property
    def threshold(self) -> float:
        return float(self.o.error_threshold_m)

    def _reset_metrics(self, e: int) -> None:
        self.err_sum[e] = self.err_n[e] = 0.0

    def _dist(self, pos: np.ndarray) -> np.ndarray:
        diff = self.goal - pos[:, :self.A]
        return np.linalg.norm(diff[..., :self.dims], axis=-1)

    def reward(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        d = self._dist(ctx.pos)
        near = d < self.threshold
        own = (0.1 * (1.0 - np.minimum(d, 1.0)) + 0.1 * near) * (ctx.dt / REFERENCE_DT)
        r = (1.0 - self.team_weight) * own + self.team_weight * own.mean(1, keepdims=True)
        counted = ctx.t >= self.o.warmup_s - 1e-9
        self.err_sum += np.where(counted, np.where(ctx.alive, d, 0.0).sum(1), 0.0)
        self.err_n += np.where(counted, ctx.alive.sum(1), 0)
        return r, near

    def tracking_error(self, e: int) -> float:
        return float(self.err_sum[e] / self.err_n[e]) if self.err_n[e] > 0 else math.inf

    def task_success(self, e: int, completed: bool) -> bool:
        return self.tracking_error(e) <= self.threshold

    def episode_metrics(self, e: int) -> dict[str, float]:
        return {"tracking_error_m": self.tracking_error(e)}


class PlannedTrackingTask(TrackingTask[TrackingOptionsT]):
    """Tracking of trajectories planned at reset: ``traj``/``traj_vel`` (E, steps + 1, A, 3) at the policy rate."""

    def __init__(self, options: TrackingOptionsT, n_slots: int) -> None:
        super().__init__(options, n_slots)
        policy_hz = resolved_policy_hz(options)
        self.dt = 1.0 / policy_hz
        self.T = int(round(options.episode_s * policy_hz))
        self.traj = np.zeros((self.E, self.T + 1, self.A, 3))
        self.traj_vel = np.zeros((self.E, self.T + 1, self.A, 3))

    def time_grid(self) -> np.ndarray:
        return np.arange(self.T + 1) * self.dt

    def set_plan(self, e: int, traj: np.ndarray, traj_vel: np.ndarray) -> None:
        self.traj[e], self.traj_vel[e] = traj, traj_vel
        self.goal[e], self.goal_vel[e] = traj[0], traj_vel[0]
        self._reset_metrics(e)

    def advance(self, t: np.ndarray) -> None:
        k = np.minimum(np.round(t / self.dt).astype(np.int64), self.T)
        idx = np.arange(self.E)
        self.goal = self.traj[idx, k].copy()
        self.goal_vel = self.traj_vel[idx, k].copy()

    def obs_config(self) -> ObservationConfig:
        return dataclasses.replace(super().obs_config(), goal_vel=True)
